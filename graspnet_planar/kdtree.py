"""scipy's ``cKDTree`` without the rest of ``scipy.spatial`` (the one place it is imported).

``import scipy.spatial`` costs ~0.4 s of CPU (scipy 1.17: ``Rotation``, qhull, the distance
functions, and ``scipy._lib``'s array-API layer, which imports numpy's lazy submodules, f2py
included); scoring a submission needs only the KD-tree, which is ~0.15 s of it. :func:`ckdtree`
loads the compiled ``scipy.spatial._ckdtree`` module by itself, under its own name, so a later
``import scipy.spatial`` (by any other code) finds it in ``sys.modules`` and uses the same class.
If that does not work (another scipy layout), it falls back to ``from scipy.spatial import
cKDTree``: the class is the same either way, only the start-up differs.
"""

from __future__ import annotations

import functools
import importlib.machinery
import importlib.util
import logging
import sys
from pathlib import Path
from typing import Any

__all__ = ["ckdtree"]

_log = logging.getLogger(__name__)
_MODULE = "scipy.spatial._ckdtree"


@functools.cache
def ckdtree() -> Any:
    """The ``scipy.spatial.cKDTree`` class, importing as little of scipy as possible."""
    if "scipy.spatial" not in sys.modules and _MODULE not in sys.modules:
        try:
            import scipy

            folder = Path(scipy.__file__).parent / "spatial"
            for suffix in importlib.machinery.EXTENSION_SUFFIXES:
                path = folder / f"_ckdtree{suffix}"
                if path.is_file():
                    loader = importlib.machinery.ExtensionFileLoader(_MODULE, str(path))
                    spec = importlib.util.spec_from_file_location(_MODULE, path, loader=loader)
                    if spec is None:
                        break
                    module = importlib.util.module_from_spec(spec)
                    sys.modules[_MODULE] = module
                    try:
                        loader.exec_module(module)
                    except BaseException:
                        del sys.modules[_MODULE]
                        raise
                    return module.cKDTree
        except Exception as exc:  # any layout we do not know: the ordinary import below
            _log.debug("loading %s alone failed (%s); importing scipy.spatial", _MODULE, exc)
    if _MODULE in sys.modules and "scipy.spatial" not in sys.modules:
        return sys.modules[_MODULE].cKDTree
    from scipy.spatial import cKDTree

    return cKDTree
