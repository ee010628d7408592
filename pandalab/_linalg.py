"""Small symmetric positive definite systems, solved without numpy's per-call overhead.

At the arm's sizes (7 and 14) ``numpy.linalg.solve`` and ``inv`` spend most of
their time in dispatch and checks; LAPACK's Cholesky driver ``dposv`` called
through SciPy does the same arithmetic for a fraction of that. The control
loop's filter and model call these every period.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack


def spd_solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``x`` with ``A x = b`` for a symmetric positive definite ``A`` (Cholesky, LAPACK
    dposv); ``b`` of shape (n,) or (n, k). LinAlgError if ``A`` is not positive definite.

    Examples
    --------
    >>> spd_solve(np.array([[4.0, 2.0], [2.0, 3.0]]), np.array([2.0, 1.0]))
    array([0.5, 0. ])
    """
    _, x, info = lapack.dposv(A, b)
    if info != 0:
        raise np.linalg.LinAlgError(f"dposv failed with info = {info}: the matrix is not "
                                    "positive definite")
    return x


def spd_inverse(A: np.ndarray) -> np.ndarray:
    """The inverse of a symmetric positive definite ``A`` (:func:`spd_solve` of ``I``).

    Examples
    --------
    >>> spd_inverse(np.diag([2.0, 4.0]))
    array([[0.5 , 0.  ],
           [0.  , 0.25]])
    """
    return spd_solve(A, np.eye(len(A)))
