"""Linear-algebra helpers shared by the designs and certificates."""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.linalg import cho_factor, cho_solve


def sym(M: Any) -> Any:
    """Return the symmetric part ``(M + M^T) / 2`` (numpy arrays and cvxpy expressions alike)."""
    return (M + M.T) / 2


def spd_inverse(X: np.ndarray) -> np.ndarray:
    """Return the inverse of a symmetric positive definite matrix, by Cholesky (stable, exactly symmetric)."""
    c = cho_factor(sym(X))
    return sym(cho_solve(c, np.eye(X.shape[0])))


def matvec(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Return ``M v`` for each row of v (..., k), M (k', k) shared or (..., k', k) one per row.

    One matrix-vector product per row, so that a batch's rows are bit for bit what each gives alone.
    """
    return (M @ v[..., None])[..., 0]
