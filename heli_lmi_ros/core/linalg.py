"""Linear-algebra helpers shared by every layer: symmetric parts, SPD inverses, batched products, ZOH."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.linalg import cho_factor, cho_solve, cholesky
from scipy.signal import cont2discrete


def sym(M: Any) -> Any:
    """Return the symmetric part ``(M + M^T) / 2`` (numpy arrays and cvxpy expressions alike)."""
    return (M + M.T) / 2


def spd_inverse(X: np.ndarray) -> np.ndarray:
    """Return the inverse of a symmetric positive definite matrix, by Cholesky (stable, exactly symmetric)."""
    c = cho_factor(sym(X))
    return sym(cho_solve(c, np.eye(X.shape[0])))


def inverse_sqrt(M: np.ndarray) -> np.ndarray:
    """Return ``U^-1`` for the upper Cholesky factor U of a symmetric positive definite M (``M = U^T U``).

    ``M^-1/2`` up to an orthogonal factor: ``B @ inverse_sqrt(R)`` maps the unit ball onto the ellipsoid
    ``w^T R w <= 1`` of the references (eq. 25), and ``||L inverse_sqrt(R)||`` is L's gain over it.
    """
    return np.linalg.inv(cholesky(M, lower=False))


def matvec(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Return ``M v`` for each row of v (..., k), M (k', k) shared or (..., k', k) one per row.

    One matrix-vector product (BLAS gemv) per row, so that a batch's rows are bit for bit what each gives alone;
    a single vector goes through ``ndarray.dot``, the same gemv at a third of the gufunc's call overhead.
    """
    if v.ndim == 1 and M.ndim == 2:
        return M.dot(v)
    return (M @ v[..., None])[..., 0]


def zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation ``(e^{A dt}, int_0^dt e^{A s} ds B)``."""
    Phi, Gamma, *_ = cont2discrete((A, B, np.eye(A.shape[0]), np.zeros(B.shape)), dt, method="zoh")
    return Phi, Gamma
