"""The shared linear-algebra helpers against their definitions (numpy and scipy as referees)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import LinAlgError

from heli_lmi_ros.core.linalg import inverse_sqrt, matvec, spd_inverse

EPS = np.finfo(float).eps


def _spd(seed: int, n: int) -> np.ndarray:
    """A random symmetric positive definite matrix of condition number at most about 1e3."""
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    return (Q * np.logspace(0, 3, n)) @ Q.T


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 8))
def test_inverse_sqrt_whitens_the_matrix(seed, n):
    R = _spd(seed, n)
    Rm12 = inverse_sqrt(R)
    assert np.array_equal(Rm12, np.triu(Rm12))  # the inverse of an upper triangular factor
    # Rm12^T R Rm12 = I: an error of a few eps times the condition number (1e3) per entry
    np.testing.assert_allclose(Rm12.T @ R @ Rm12, np.eye(n), atol=100 * n * 1e3 * EPS)
    U = np.linalg.inv(Rm12)
    np.testing.assert_allclose(U.T @ U, R, atol=100 * n * EPS * np.abs(R).max())


def test_inverse_sqrt_refuses_a_matrix_that_is_not_positive_definite():
    with pytest.raises(LinAlgError):
        inverse_sqrt(np.diag([1.0, -1.0]))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 8))
def test_spd_inverse_is_the_symmetric_inverse(seed, n):
    X = _spd(seed, n)
    Xi = spd_inverse(X)
    assert np.array_equal(Xi, Xi.T)
    np.testing.assert_allclose(X @ Xi, np.eye(n), atol=100 * n * 1e3 * EPS)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.integers(1, 12), rows=st.integers(1, 6))
def test_matvec_of_a_vector_is_each_row_of_a_batch_bit_for_bit(seed, k, rows):
    rng = np.random.default_rng(seed)
    M, V = rng.standard_normal((k + 1, k)), rng.standard_normal((rows, k))
    batch = matvec(M, V)
    assert batch.shape == (rows, k + 1)
    for v, b in zip(V, batch, strict=True):
        assert np.array_equal(matvec(M, v), b)  # the one-vector fast path and the batched product
    np.testing.assert_allclose(batch, V @ M.T, rtol=1e-13, atol=1e-13 * np.abs(V).max() * np.abs(M).max() * k)
    Ms = rng.standard_normal((rows, k + 1, k))  # one matrix per row
    assert np.array_equal(matvec(Ms, V), np.array([matvec(m, v) for m, v in zip(Ms, V, strict=True)]))
