"""graspnet_planar.kdtree: scipy's cKDTree without importing all of scipy.spatial."""

from __future__ import annotations

import subprocess
import sys


def test_ckdtree_loads_alone_and_is_scipys_class():
    code = (
        "import sys, numpy as np\n"
        "from graspnet_planar.kdtree import ckdtree\n"
        "cls = ckdtree()\n"
        "alone = 'scipy.spatial' not in sys.modules\n"
        "tree = cls(np.array([[0.0, 0, 0], [1, 0, 0], [0, 2, 0]]))\n"
        "d, i = tree.query(np.array([[0.9, 0, 0]]), k=2)\n"
        "import scipy.spatial\n"
        "print(alone, cls is scipy.spatial.cKDTree, i.tolist(), len(tree.query_pairs(1.5)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "True", "[[1,", "0]]", "1"], out.stdout + out.stderr


def test_ckdtree_after_scipy_spatial_is_the_same_class():
    code = (
        "import scipy.spatial\nfrom graspnet_planar.kdtree import ckdtree\nprint(ckdtree() is scipy.spatial.cKDTree)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True"], out.stdout + out.stderr


def test_ckdtree_falls_back_to_the_ordinary_import():
    """A scipy without the compiled module where we look: the ordinary import, same class."""
    code = (
        "import importlib.machinery, sys\n"
        "importlib.machinery.EXTENSION_SUFFIXES[:] = ['.not-there']\n"
        "from graspnet_planar.kdtree import ckdtree\n"
        "cls = ckdtree()\n"
        "print('scipy.spatial' in sys.modules, cls.__name__)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "cKDTree"], out.stdout + out.stderr
