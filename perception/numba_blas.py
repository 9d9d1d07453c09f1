"""Numba's BLAS check without importing all of SciPy's linear algebra.

The first compiled kernel a process loads (from numba's cache or not) makes numba import
``numba.np.arraymath``, which checks once whether BLAS is there (``_HAVE_BLAS``) with
``import scipy.linalg.cython_blas``. Importing that extension module first runs
``scipy/linalg/__init__``: all of ``scipy.linalg``, and through ``scipy._lib._array_api``
a clone of NumPy's namespace that loads ``numpy.f2py``, ``numpy.testing`` and
``unittest``. That is about 0.14 s of CPU (loaded 2-core host, min of 8) in every
mission's start-up, for a module whose only use there is the check.

`install` loads ``scipy.linalg.cython_blas`` on its own (from SciPy's file, through the
normal path finder, 2 ms) and puts it in ``sys.modules``: numba's import then finds it,
its check passes as before, and ``scipy.linalg`` loads when something really imports it.
The module is SciPy's own, so a ``cimport`` of it (``scipy.linalg._decomp_update``) and
numba's function-address look-ups get the same functions. One difference remains: the
``scipy.linalg`` package, imported after it, does not have ``cython_blas`` as an
attribute; ``from scipy.linalg import cython_blas`` and ``importlib.import_module`` work.
Call it before the first kernel (``ariadne run`` does); with numba's math or ``scipy.linalg``
loaded already it does nothing.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
from pathlib import Path

_NAME = "scipy.linalg.cython_blas"


def install() -> bool:
    """Load ``scipy.linalg.cython_blas`` without its package; True if this call loaded it.

    Does nothing (False) when it is too late to matter or SciPy is laid out otherwise.
    """
    if any(m in sys.modules for m in (_NAME, "scipy.linalg", "numba.np.arraymath")):
        return False
    scipy = importlib.util.find_spec("scipy")  # found, not imported: ``ariadne --help``
    if scipy is None or not scipy.submodule_search_locations:  # pragma: no cover - no SciPy
        return False
    linalg = [str(Path(p) / "linalg") for p in scipy.submodule_search_locations]
    spec = importlib.machinery.PathFinder.find_spec(_NAME, linalg)
    if spec is None or spec.loader is None:  # pragma: no cover - another SciPy layout
        return False
    module = importlib.util.module_from_spec(spec)
    sys.modules[_NAME] = module
    try:
        spec.loader.exec_module(module)
    except Exception:  # pragma: no cover - then numba's own import runs as before
        del sys.modules[_NAME]
        return False
    return True
