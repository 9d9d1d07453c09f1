"""`perception.numba_blas`: numba's BLAS check passes without importing scipy.linalg, and
scipy.linalg imported afterwards works with the module loaded on its own."""

from __future__ import annotations

import subprocess
import sys

_PROBE = """
import sys
from perception import numba_blas
assert numba_blas.install()
assert not numba_blas.install()  # once
import numpy as np
from numba import njit

@njit(cache=False)
def dot(a, b):
    return np.dot(a, b)

a = np.arange(16.0).reshape(4, 4) / 7.0
assert np.array_equal(dot(a, a), a @ a)  # numba's BLAS call through the module
import numba.np.arraymath as am
assert am._HAVE_BLAS
assert "scipy.linalg" not in sys.modules, "scipy.linalg was imported"
import scipy.linalg
from scipy.linalg import cython_blas
from scipy.spatial import cKDTree
assert cython_blas is sys.modules["scipy.linalg.cython_blas"]
m = a + 4.0 * np.eye(4)
assert np.allclose(scipy.linalg.solve(m, a[:, 0]), np.linalg.solve(m, a[:, 0]))
q, r = scipy.linalg.qr(m)
q1, r1 = scipy.linalg.qr_update(q, r, a[:, 0], a[:, 1])  # cimports cython_blas
assert np.allclose(q1 @ r1, m + np.outer(a[:, 0], a[:, 1]))
assert cKDTree(a).query(a[2])[1] == 2
print("ok")
"""


def test_numba_blas_check_without_scipy_linalg() -> None:
    out = subprocess.run(
        [sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=300, check=False
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip() == "ok"


def test_install_is_a_no_op_once_scipy_linalg_is_loaded() -> None:
    probe = (
        "import scipy.linalg, sys\n"
        "from perception import numba_blas\n"
        "assert not numba_blas.install()\n"
        "assert scipy.linalg.cython_blas is sys.modules['scipy.linalg.cython_blas']\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=300, check=False
    )
    assert out.returncode == 0, out.stderr[-3000:]
