"""Tracking augmentation (paper eq. 2-3) and the controlled output z.

The augmented state is ``x_a = [x; xi]`` with ``xi_dot = r - x_t``, the integrals of the
tracking errors of the tracked states ``x_t = C_t x``.  The paper leaves the controlled
output open; the default here is

    z = [W_e (r - x_t); W_i xi; W_u u]

so ``C = [[-W_e C_t, 0], [0, W_i], [0, 0]]``, ``D1 = [W_e; 0; 0]``, ``D2 = [0; 0; W_u]``
(the ``W_u`` rows are omitted when the control weight is zero).  Because ``D1`` carries
``W_e`` and the loop cannot act at infinite frequency, ``gamma >= ||W_e||`` whatever K, L:
with unit weights the L2 gain is at least 1.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.hover import HeliModel

DEFAULT_TRACKED: tuple[str, ...] = ("u", "v", "w", "psi")


@dataclass(frozen=True)
class TrackingSystem:
    """Augmented open loop ``x_a_dot = A_a x_a + B1 r + B2 u``, ``z = C x_a + D1 r + D2 u`` (eq. 2).

    Attributes
    ----------
    A_a : ndarray, shape (n+p, n+p)
    B1 : ndarray, shape (n+p, p)
    B2 : ndarray, shape (n+p, m)
    C : ndarray, shape (c, n+p)
    D1 : ndarray, shape (c, p)
    D2 : ndarray, shape (c, m)
    C_t : ndarray, shape (p, n)
        Selects the tracked states from x.
    tracked : tuple[str, ...]
        Names of the tracked states (the reference channels), length p.
    state_names : tuple[str, ...]
        Names of the n + p augmented states (integrals are ``int_<name>``).
    input_names : tuple[str, ...]
    Ts : float
        0 for the continuous model of eq. 2-3; the sampling period, s, of a sampled design model
        (:func:`heli_lmi_ros.certify.sampled.design_system`), whose A_a, B1, B2 then map one period.
    """

    A_a: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C: np.ndarray
    D1: np.ndarray
    D2: np.ndarray
    C_t: np.ndarray
    tracked: tuple[str, ...]
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    Ts: float = 0.0

    @property
    def n(self) -> int:
        """Number of plant states."""
        return self.C_t.shape[1]

    @property
    def p(self) -> int:
        """Number of references (tracked states)."""
        return self.C_t.shape[0]

    @property
    def m(self) -> int:
        """Number of inputs."""
        return self.B2.shape[1]


def _weight(value: float | Sequence[float], size: int, field: str) -> np.ndarray:
    w = np.broadcast_to(np.asarray(value, dtype=float), (size,)) if np.ndim(value) == 0 else np.asarray(value, float)
    if w.shape != (size,):
        raise ConfigError(f"'{field}' must be a scalar or a list of {size} numbers, got shape {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0.0):
        raise ConfigError(f"'{field}' must be finite and >= 0, got {w.tolist()}")
    return np.diag(w)


def augment(
    model: HeliModel,
    tracked: Sequence[str] = DEFAULT_TRACKED,
    error_weight: float | Sequence[float] = 1.0,
    integral_weight: float | Sequence[float] = 1.0,
    control_weight: float | Sequence[float] = 0.0,
) -> TrackingSystem:
    """Build the augmented tracking system of eq. 2-3.

    Parameters
    ----------
    model : HeliModel
        Plant with n states and m inputs.
    tracked : sequence of str
        Names of the p tracked states, in reference order (default u, v, w, psi: R of eq. 25).
    error_weight, integral_weight : float or sequence of p floats
        Diagonal weights W_e, W_i on the tracking errors and their integrals (>= 0).
    control_weight : float or sequence of m floats
        Diagonal weight W_u on u in z; 0 omits the rows.
    """
    names = model.state_names
    tracked = tuple(tracked)
    unknown = [t for t in tracked if t not in names]
    if unknown or not tracked:
        raise ConfigError(f"'tracked_states' must be a non-empty list of {list(names)}, got {list(tracked)}")
    if len(set(tracked)) != len(tracked):
        raise ConfigError(f"'tracked_states' has duplicates: {list(tracked)}")
    n, m, p = model.A.shape[0], model.B.shape[1], len(tracked)
    C_t = np.zeros((p, n))
    C_t[np.arange(p), [names.index(t) for t in tracked]] = 1.0
    W_e = _weight(error_weight, p, "error_weight")
    W_i = _weight(integral_weight, p, "integral_weight")
    W_u = _weight(control_weight, m, "control_weight")

    A_a = np.block([[model.A, np.zeros((n, p))], [-C_t, np.zeros((p, p))]])  # eq. 3
    B1 = np.vstack([np.zeros((n, p)), np.eye(p)])  # eq. 3
    B2 = np.vstack([model.B, np.zeros((p, m))])  # eq. 3
    C = np.block([[-W_e @ C_t, np.zeros((p, p))], [np.zeros((p, n)), W_i]])
    D1 = np.vstack([W_e, np.zeros((p, p))])
    D2 = np.zeros((2 * p, m))
    if np.any(W_u):
        C = np.vstack([C, np.zeros((m, n + p))])
        D1 = np.vstack([D1, np.zeros((m, p))])
        D2 = np.vstack([D2, W_u])
    return TrackingSystem(
        A_a=A_a,
        B1=B1,
        B2=B2,
        C=C,
        D1=D1,
        D2=D2,
        C_t=C_t,
        tracked=tracked,
        state_names=tuple(names) + tuple(f"int_{t}" for t in tracked),
        input_names=tuple(model.input_names),
    )
