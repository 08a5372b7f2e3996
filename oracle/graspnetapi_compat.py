"""Compatibility shims that let graspnetAPI 1.2.11 run on numpy 2.x / Python 3.11.

Import this module (inside the oracle venv) BEFORE anything from ``graspnetAPI``::

    import graspnetapi_compat  # noqa: F401  (adds missing names only)
    from graspnetAPI import GraspNetEval

It only ADDS names that are missing; it never overwrites an existing attribute.
(Overwriting e.g. ``numpy.bool``, which numpy 2 defines again as ``numpy.bool_``,
breaks ``numpy.ma``.)

Shims, with the graspnetAPI 1.2.11 lines that need them (paths relative to the
installed ``graspnetAPI`` package; found by grepping the whole package for the
aliases numpy 1.24 / 2.0 removed -- ``np.int/float/bool/object/str/long/complex``,
``np.float_``, ``np.asscalar``, ``np.maximum_sctype``, ... -- and for ``time.clock``):

* ``numpy.int`` -> ``int`` (removed in numpy 1.24):
    - utils/dexnet/grasping/meshpy/sdf.py:239  ``Sdf3D.__init__``:
      ``np.zeros([Sdf3D.num_interpolants, 3], dtype=np.int)``. Reached by
      ``eval_utils.load_dexnet_model`` (i.e. every ``GraspNetEval`` run that reads
      ``models/XXX/textured.sdf`` instead of pre-pickled ``dex_models/XXX.pkl``).
    - utils/dexnet/grasping/meshpy/sdf.py:402  ``Sdf3D.__getitem__`` integer-index path.
    - utils/dexnet/grasping/meshpy/mesh.py:488 ``Mesh3D.remove_unreferenced_vertices``.
* ``time.clock`` -> ``time.perf_counter`` (removed in Python 3.8):
    - utils/dexnet/grasping/meshpy/sdf.py:616, 629, 639, 662  ``Sdf3D.transform``.

No other removed alias is used by graspnetAPI 1.2.11 itself (no ``np.float``,
``np.bool``, ``np.object``, ``np.float_``, ...).  The ``np.maximum_sctype(np.float)``
crash of transforms3d 0.3.1 is avoided by installing transforms3d 0.4.2 instead, so
it needs no shim here.
"""

from __future__ import annotations

import time

import numpy

#: name -> value for each shim; applied only where the attribute is missing.
_NUMPY_ALIASES = {
    "int": int,  # sdf.py:239, sdf.py:402, mesh.py:488
}
_TIME_ALIASES = {
    "clock": time.perf_counter,  # sdf.py:616/629/639/662
}

#: the names this module actually added on this interpreter (for diagnostics).
APPLIED: list[str] = []


def _numpy_has(name: str) -> bool:
    # numpy 1.20-1.23 raise a FutureWarning/DeprecationWarning on access of the
    # deprecated aliases and numpy >= 1.24 raises AttributeError via __getattr__;
    # look in the module dict first so that no warning is triggered.
    if name in vars(numpy):
        return True
    try:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            getattr(numpy, name)
        return True
    except AttributeError:
        return False


def apply() -> list[str]:
    """Add the missing aliases (idempotent). Returns the list of names added now."""
    added = []
    for name, value in _NUMPY_ALIASES.items():
        if not _numpy_has(name):
            setattr(numpy, name, value)
            added.append(f"numpy.{name}")
    for name, value in _TIME_ALIASES.items():
        if not hasattr(time, name):
            setattr(time, name, value)
            added.append(f"time.{name}")
    APPLIED.extend(added)
    return added


apply()
