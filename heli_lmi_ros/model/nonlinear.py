"""Nonlinear 6-DOF helicopter in the Gavrilets-Mettler-Feron structure (AIAA 2001-4333), ROS-free.

State (15), body axes x forward, y right, z down; NED position; quaternion body -> NED, scalar first::

    s = [n e d  u v w  q0 q1 q2 q3  p q r  a b]

``a``, ``b``: tip-path-plane (TPP) tilt, +a aft, +b right (rad), as in the linear model
(``doc/model/derivation.md`` section 2, "data README" below). Controls are the linear model's
normalised commands ``[lon lat col ped]``: cyclic in units of ``delta_cyc_max`` about the centred
swashplate, collective and pedal in units of ``delta_col_max`` / ``delta_ped_max`` about
``col_trim`` / ``ped_trim`` (the hover trim pitches, set by :func:`heli_lmi_ros.model.trim.load_nonlinear`).

Components (each cites the equation it follows). "Gavrilets" is Gavrilets, Mettler & Feron as transcribed
in ``doc/model/flight_references.md`` (secondary, the HELI-01 record [H] of the data README); the primary
paper was not read here.

- rigid body with quaternion attitude (Newton-Euler in body axes, principal inertia);
- first-order TPP flapping with the lumped rotor + flybar lag ``tau_f`` (physical ``tau_e_analog``;
  Gavrilets' a1/b1 equations in the Mettler form of the data README section 2), flap-back and dihedral
  ``2 K_mu (4/3 theta0 - lambda) mu`` (Gavrilets; data README 4.3), hub-spring cross-coupling
  ``A_b = -B_a`` (data README 4.2);
- main-rotor thrust from blade-element theory with uniform momentum inflow, solved by a fixed number
  of Newton steps (Gavrilets' C_T and lambda_0 equations), torque ``C_Q = C_T (kappa lambda_i - mu_z)
  + sigma C_d0 (1 + 7/3 mu^2) / 8`` (Gavrilets with the induced-power factor of data README 4.5),
  profile H-force at the hub (data README 4.3), hub moments ``(K_beta + T h_mr)`` through the TPP tilt;
  rotor speed held by the governor relative to the airframe, so the air sees ``Omega - rotation * r``
  (data README 4.4-4.5);
- tail rotor by the same blade-element / momentum solution, thrust reduced by the fin blockage
  ``1 - 3 S_vf / (4 pi R_tr^2)`` (Gavrilets);
- fuselage drag ``-rho S V_inf (u, v, w - v_i) / 2`` in the rotor wash (Gavrilets);
- vertical fin (at the tail-rotor hub, in a fraction ``eps_vf`` of the tail wake) and horizontal
  stabilizer (``l_ht`` aft, in ``K_lambda_ht v_i`` of main-rotor wash): lift slope faded out smoothly
  at stall plus flat-plate drag (Gavrilets' fin and stabilizer equations, the switch made smooth).

Wind: every aerodynamic load sees the velocity relative to the air, ``(u, v, w) - R^T wind`` (``wind`` the
air mass's NED velocity, steady plus gusts, held over an RK4 step); the kinematics and the Coriolis terms
see the inertial body velocity. The air's rotation (gust gradients) is left out.

Left out: rotor-speed dynamics (governor ideal), inflow dynamics, ground effect, tail-rotor torque,
thrust saturation at C_T,max, wake skew.

:func:`f` evaluates one state as Python floats (the ``math`` module; fast for single runs) or a batch
``(N, 15)`` with numpy, in packed ``(k, N)`` rows (:func:`_batch_derivative`: the two rotors, the two surfaces,
the three axes each one operation); the batch does each entry's operations in the float path's order, so that a
row is the float path's but for numpy's sin, cos and exp against libm's and the inflow, which the batch solves by
its own Newton form to the same root (:func:`_batch_inflow`; :func:`batch_rk4_step` starts it from the step
before's).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache, cached_property
from itertools import pairwise
from pathlib import Path
from types import ModuleType
from typing import Any, NamedTuple

import numpy as np
import yaml

from heli_lmi_ros.errors import ConfigError

STATE_NAMES: tuple[str, ...] = ("n", "e", "d", "u", "v", "w", "q0", "q1", "q2", "q3", "p", "q", "r", "a", "b")
#: Newton steps of the momentum-inflow solution. From the axial-flight root they reach 4e-15 relative on a
#: grid of theta0 in [-0.05, 0.3] rad, mu <= 0.16, mu_z in [-0.06, 0.03] (positive thrust), for both rotors.
INFLOW_NEWTON_STEPS = 6
#: The float path's Newton steps from a warm start (the inflow of the step's first RK4 stage, within ~1e-2 relative for
#: dt <= 0.01 s): quadratic convergence takes 1e-2 to below 1e-16 in 3.
INFLOW_WARM_STEPS = 3
#: A Newton step below this, relative, ends the inflow iteration: the error left is of the order of the step squared
#: (quadratic convergence: 1e-18, below rounding). On the grid above the result stays within 4e-16 of the root.
INFLOW_STOP = 1e-9

#: Physical keys the nonlinear model reads from the model file's ``physical:`` section.
PHYSICAL_KEYS: tuple[str, ...] = (
    "rho", "mass", "Ixx", "Iyy", "Izz", "n_blades", "rotation", "R", "chord", "Omega", "lift_slope", "Cd0",
    "I_beta", "K_beta", "h_mr", "kappa", "K_mu", "tau_e_analog", "S_x", "S_y", "S_z", "n_blades_tr", "R_tr",
    "chord_tr", "lift_slope_tr", "n_tr", "l_tr", "h_tr", "K_cyc", "delta_cyc_max", "delta_col_max",
    "delta_ped_max", "S_vf", "C_La_vf", "eps_vf", "S_ht", "C_La_ht", "l_ht", "K_lambda_ht", "stall_ratio",
)  # fmt: skip

_I = {name: k for k, name in enumerate(STATE_NAMES)}
#: The constants :func:`_derivative` reads, fetched in one call (one dictionary look-up each costs ~5 % of a call).
_TERMS = operator.itemgetter(
    "drag", "mass", "g", "rotation", "l_tr", "h_tr", "delta_col_max", "Omega", "R", "h_mr", "a_sigma", "rho_area",
    "kappa", "profile", "two_K_mu", "rot_eps0", "eps_lam", "k_cyc", "k_h", "K_beta", "tip_tr", "delta_ped_max",
    "a_sigma_tr", "thrust_tr", "S_x", "S_y", "S_z", "rot_eps_vf", "half_rho_vf", "C_La_vf", "stall2", "l_ht",
    "half_rho_ht", "C_La_ht", "K_lambda_ht", "Ixx", "Iyy", "Izz", "tau_e_analog", "col_trim", "ped_trim", "tip_tr2",
    "Iyy_Izz", "Izz_Ixx", "Ixx_Iyy",
)  # fmt: skip
#: libyaml's safe loader where PyYAML has it: the same values as ``yaml.safe_load`` in a tenth of the time (the
#: model file is read at every nonlinear plant's construction).
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_TINY = 1e-24  # keeps 0/0 of the stall fade and of a zero-inflow rotor finite, far below any physical term


@dataclass(frozen=True)
class NonlinearHeli:
    """Physical parameters and trim offsets of the nonlinear model.

    Attributes
    ----------
    phys : Mapping[str, float]
        The ``physical:`` values of the model file, SI units, keys :data:`PHYSICAL_KEYS`.
    g : float
        Gravity, m/s^2.
    col_trim, ped_trim : float
        Main and tail blade pitch at zero collective / pedal command, rad.
    rotor : bool
        False: no main- or tail-rotor force or moment (rotor stopped); flapping states still integrate.
    airframe : bool
        False: no fuselage, fin or stabilizer force (vacuum airframe).
    """

    phys: Mapping[str, float]
    g: float
    col_trim: float = 0.0
    ped_trim: float = 0.0
    rotor: bool = True
    airframe: bool = True

    @cached_property
    def constants(self) -> dict[str, float]:
        """The physical values and the derived constants of every component (computed once)."""
        return _constants(self)

    @cached_property
    def array_constants(self) -> dict[str, np.ndarray]:
        """:attr:`constants` as arrays, 0-d for a float: a batch's operands.

        numpy multiplies an array by a 0-d array a third faster than by a Python float (no scalar conversion).
        """
        return {k: np.asarray(v) for k, v in self.constants.items()}

    @cached_property
    def _batch_by_size(self) -> dict[int, dict[str, np.ndarray]]:
        return {}

    def batch_constants(self, n: int) -> dict[str, np.ndarray]:
        """Return :attr:`array_constants` and the packed rows of a batch of ``n``'s formulas (computed once per n)."""
        by_size = self._batch_by_size
        if n not in by_size:
            by_size[n] = _batch_constants(self, n)
        return by_size[n]

    @property
    def tip_speed(self) -> float:
        """Main-rotor tip speed Omega R at the governed rpm, m/s."""
        return self.phys["Omega"] * self.phys["R"]


def load_physical(path: str | Path) -> tuple[dict[str, float], float]:
    """Read the ``physical:`` section and ``g`` of a model file.

    Returns
    -------
    phys : dict[str, float]
        Keys :data:`PHYSICAL_KEYS`.
    g : float
        m/s^2.

    Raises
    ------
    ConfigError
        Unreadable file, missing or non-numeric key (named).
    """
    path = Path(path)
    try:
        data = yaml.load(path.read_text(encoding="utf-8"), Loader=_LOADER)
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f"{path}: cannot read the model file ({exc})") from None
    raw = data.get("physical") if isinstance(data, dict) else None
    if not isinstance(raw, dict):
        raise ConfigError(f"{path}: the nonlinear model needs a 'physical' mapping")
    missing = [k for k in PHYSICAL_KEYS if k not in raw]
    if missing:
        raise ConfigError(f"{path}: missing physical parameter(s) {missing}")
    phys: dict[str, float] = {}
    for key in PHYSICAL_KEYS:
        value = raw[key].get("value") if isinstance(raw[key], dict) else raw[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{path}: 'physical.{key}' must be a finite number, got {value!r}")
        phys[key] = float(value)
    if phys["rotation"] not in (-1.0, 1.0):
        raise ConfigError(f"{path}: 'physical.rotation' must be -1 (clockwise from above) or 1, got {phys['rotation']}")
    return phys, float(data.get("g", 9.81))


def _inflow(alpha: float, beta: float, mu2: float, mu_z: float, start: float | None = None) -> float:
    """Solve for the induced inflow ratio of momentum theory with blade-element thrust ``C_T = alpha - beta lambda``.

    Solves ``lambda = C_T / (2 sqrt(mu^2 + (lambda - mu_z)^2))`` (Gavrilets' lambda_0 equation) by Newton steps
    from its exact solution at ``mu = 0`` (axial flight), the root of ``lambda^2 + (beta / 2 - mu_z) lambda -
    alpha / 2 = 0``, or from ``start``: at most :data:`INFLOW_NEWTON_STEPS` (:data:`INFLOW_WARM_STEPS` from
    ``start``), stopping after a step below :data:`INFLOW_STOP` relative. The float path's; a batch's is
    :func:`_batch_inflow`.
    """
    if start is None:
        half_b = mu_z - 0.5 * beta
        disc = half_b * half_b + 2.0 * alpha
        lam = 0.5 * (half_b + math.sqrt(0.5 * (disc + abs(disc))))  # max(disc, 0)
        steps = INFLOW_NEWTON_STEPS
    else:
        lam, steps = start, INFLOW_WARM_STEPS
    for _ in range(steps):
        ct = alpha - beta * lam
        d = lam - mu_z
        s2 = mu2 + d * d + _TINY
        half_inv = 0.5 / math.sqrt(s2)
        delta = (lam - ct * half_inv) / (1.0 + (beta + ct * d / s2) * half_inv)
        lam = lam - delta
        if abs(delta) <= INFLOW_STOP * abs(lam):
            break
    return lam


def _rotor(a_sigma: float, theta0: float, mu2: float, mu_z: float, start: float | None = None) -> tuple[float, float]:
    """Compute blade-element thrust with momentum inflow (Gavrilets): ``(lambda_i, C_T)``.

    ``C_T = (a sigma / 2) [theta0 (1/3 + mu^2 / 2) + (mu_z - lambda_i) / 2]``; ``mu_z`` is the shaft-axis
    advance ratio, positive against the thrust (descent); ``start``: a warm start of the inflow, or None.
    """
    alpha = 0.5 * a_sigma * (theta0 * (1.0 / 3.0 + 0.5 * mu2) + 0.5 * mu_z)
    lam = _inflow(alpha, 0.25 * a_sigma, mu2, mu_z, start)
    return lam, alpha - 0.25 * a_sigma * lam


def _surface(
    xp: ModuleType, half_rho_s: Any, lift_slope: Any, stall2: Any, along: Any, normal: Any, tiny: Any = _TINY
) -> Any:
    """Compute the normal force on a fin or stabilizer moving at ``along`` (chordwise) and ``normal``, N.

    ``-rho S (C_La |along| normal * fade + |normal| normal) / 2`` (Gavrilets' fin / stabilizer force);
    the lift-slope term fades as ``exp(-(normal / (stall along))^4)`` past the stall ratio.
    """
    ratio = normal * normal / (stall2 * along * along + tiny)
    return -half_rho_s * (lift_slope * abs(along) * normal * xp.exp(-ratio * ratio) + abs(normal) * normal)


def _constants(model: NonlinearHeli) -> dict[str, float]:
    """Compute the derived constants of the components (data README 4.1-4.5 notation), computed once per model."""
    P = model.phys
    area, area_tr = math.pi * P["R"] ** 2, math.pi * P["R_tr"] ** 2
    sigma = P["n_blades"] * P["chord"] / (math.pi * P["R"])
    sigma_tr = P["n_blades_tr"] * P["chord_tr"] / (math.pi * P["R_tr"])
    tip_tr = P["n_tr"] * P["Omega"] * P["R_tr"]
    lock = P["rho"] * P["chord"] * P["lift_slope"] * P["R"] ** 4 / P["I_beta"]
    # cross-coupling eps = 8 (nu^2 - 1) / gamma* = eps0 (1 + a sigma / (16 lambda)) (data README 4.2)
    eps0 = 8.0 * P["K_beta"] / (P["I_beta"] * P["Omega"] ** 2) / lock
    return {
        **P,
        "g": model.g,
        "col_trim": model.col_trim,
        "ped_trim": model.ped_trim,
        "rho_area": P["rho"] * area,
        "sigma": sigma,
        "a_sigma": P["lift_slope"] * sigma,
        "a_sigma_tr": P["lift_slope_tr"] * sigma_tr,
        "profile": sigma * P["Cd0"] / 8.0,
        # profile H-force k_H / (Omega R) = rho A sigma C_d0 / 4 (data README 4.3)
        "k_h": P["rho"] * area * sigma * P["Cd0"] / 4.0,
        "eps_lam": P["lift_slope"] * sigma / 16.0,
        "k_cyc": P["K_cyc"] * P["delta_cyc_max"],
        "tip_tr": tip_tr,
        # tail thrust per C_T, with the fin blockage 1 - 3 S_vf / (4 pi R_tr^2) (Gavrilets)
        "thrust_tr": (1.0 - 3.0 * P["S_vf"] / (4.0 * area_tr)) * P["rho"] * area_tr * tip_tr**2,
        "half_rho_vf": 0.5 * P["rho"] * P["S_vf"],
        "half_rho_ht": 0.5 * P["rho"] * P["S_ht"],
        "stall2": P["stall_ratio"] ** 2,
        # products of constants alone, formed here in the order the derivative's expressions form them
        "drag": -0.5 * P["rho"],
        "two_K_mu": 2.0 * P["K_mu"],
        "rot_eps0": P["rotation"] * eps0,
        "rot_eps_vf": P["rotation"] * P["eps_vf"],
        "tip_tr2": tip_tr * tip_tr,
        "Iyy_Izz": P["Iyy"] - P["Izz"],
        "Izz_Ixx": P["Izz"] - P["Ixx"],
        "Ixx_Iyy": P["Ixx"] - P["Iyy"],
    }


def _control_rows(batch: int, *controls: np.ndarray) -> np.ndarray:
    """Return s stages' controls of a batch, each (``batch``, 4) or (4,), as rows (s, 4, ``batch``): a command a row."""
    u = [np.asarray(c, dtype=float) for c in controls]
    if any(c.shape != (batch, 4) for c in u):  # np.broadcast_to costs as much as the rest of this call
        u = [np.broadcast_to(c, (batch, 4)) for c in u]
    return np.concatenate(u, axis=1).reshape(batch, len(u), 4).transpose(1, 2, 0)  # np.stack costs twice


def f(model: NonlinearHeli, state: np.ndarray, controls: np.ndarray, wind: np.ndarray | None = None) -> np.ndarray:
    """Compute the time derivative of the state.

    Parameters
    ----------
    model : NonlinearHeli
    state : ndarray, shape (15,) or (N, 15)
        :data:`STATE_NAMES`; m, m/s, -, rad/s, rad.
    controls : ndarray, shape (4,) or (N, 4)
        ``[lon lat col ped]``, normalised (see the module docstring); not clipped here.
    wind : ndarray, shape (3,), optional
        Velocity of the air mass, NED, m/s (None: still air).

    Returns
    -------
    ndarray, same shape as ``state``
        d(state)/dt in SI units.
    """
    state = np.asarray(state, dtype=float)
    if state.ndim == 1:
        return np.array(_derivative(model, state.tolist(), np.asarray(controls, dtype=float).tolist(), wind=wind)[0])
    k = model.batch_constants(state.shape[0])
    cmd = _commands(k, _control_rows(state.shape[0], controls))[0]
    return np.ascontiguousarray(_batch_derivative(model, k, np.ascontiguousarray(state.T), cmd, wind=wind)[0].T)


def rk4_step(
    model: NonlinearHeli,
    state: np.ndarray,
    controls: np.ndarray,
    dt: float | np.ndarray,
    later: tuple[np.ndarray, np.ndarray] | None = None,
    wind: np.ndarray | None = None,
) -> np.ndarray:
    """Take one classical Runge-Kutta step over ``dt``; the quaternion is renormalised after it.

    Parameters
    ----------
    state : ndarray, shape (15,) or (N, 15)
    controls : ndarray, shape (4,) or (N, 4)
        At the start of the step.
    dt : float or ndarray, shape (N,)
        s; a batch's rows may take steps of their own lengths.
    later : (ndarray, ndarray), optional
        The controls at ``dt / 2`` and at ``dt``, each shaped as ``controls``, for inputs that move over the
        step (servo outputs); None holds ``controls``.
    wind : ndarray, shape (3,), optional
        Velocity of the air mass, NED, m/s, held over the step (None: still air).

    Returns
    -------
    ndarray, same shape as ``state``
    """
    state = np.asarray(state, dtype=float)
    if state.ndim == 2:
        return batch_rk4_step(model, state, controls, dt, later, wind)[0]
    # each later stage starts its inflow from the stage before (k3's state is k2's to O(dt^2))
    s = state.tolist()  # Python floats, column by column
    c = np.asarray(controls, dtype=float).tolist()
    c_half, c_end = (c, c) if later is None else (np.asarray(v, dtype=float).tolist() for v in later)

    def stage(h: float, k: list[float]) -> list[float]:
        return [x + h * d for x, d in zip(s, k, strict=True)]

    k1, inflow = _derivative(model, s, c, wind=wind)
    k2, inflow = _derivative(model, stage(0.5 * dt, k1), c_half, inflow, wind)
    k3, inflow = _derivative(model, stage(0.5 * dt, k2), c_half, inflow, wind)
    k4 = _derivative(model, stage(dt, k3), c_end, inflow, wind)[0]
    new = [x + dt / 6.0 * (a + 2.0 * (b + d) + e) for x, a, b, d, e in zip(s, k1, k2, k3, k4, strict=True)]
    norm = math.sqrt(new[6] ** 2 + new[7] ** 2 + new[8] ** 2 + new[9] ** 2)
    new[6:10] = [x / norm for x in new[6:10]]
    return np.array(new)


def batch_rk4_step(
    model: NonlinearHeli,
    state: np.ndarray,
    controls: np.ndarray,
    dt: float | np.ndarray,
    later: tuple[np.ndarray, np.ndarray] | None = None,
    wind: np.ndarray | None = None,
    inflow: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
    """Take :func:`rk4_step` of a batch (N, 15), its inflows started from the step before's (``inflow``).

    The stages run on the (15, N) columns, each in one operation. Each stage's inflow starts from a prediction:
    the first's the step before's last (the same time), the second's and the last's linear through the inflows
    half a step and a step before them, the third's the second's (the same time). ``inflow``: the step before's
    ``(midpoint, end)`` inflows (third and last stages', each (2, N)); None: the first stage cold, as the float
    path's every step, the second from it.

    Returns
    -------
    state : ndarray, shape (N, 15)
    inflow : (ndarray, ndarray) or None
        This step's ``(midpoint, end)`` inflows, the next step's ``inflow`` (None: no rotor).
    """
    n = state.shape[0]
    k = model.batch_constants(n)
    s = np.ascontiguousarray(state.T)
    if later is None:
        c = c_half = c_end = _commands(k, _control_rows(n, controls))[0]
    else:
        c, c_half, c_end = _commands(k, _control_rows(n, controls, *later))
    before, end = (None, None) if inflow is None else inflow
    h = 0.5 * dt
    k1, lam1 = _batch_derivative(model, k, s, c, end, wind)
    k2, lam2 = _batch_derivative(model, k, s + h * k1, c_half, _ahead(lam1, before), wind)
    k3, lam3 = _batch_derivative(model, k, s + h * k2, c_half, lam2, wind)
    k4, lam4 = _batch_derivative(model, k, s + dt * k3, c_end, _ahead(lam3, lam1), wind)
    new = s + dt / 6.0 * (k1 + _TWO * (k2 + k3) + k4)
    quat = new[6:10]
    quat /= np.sqrt(np.add.reduce(quat * quat, 0))  # row after row: the float path's order of the four squares
    return np.ascontiguousarray(new.T), None if lam4 is None else (lam3, lam4)


def _ahead(now: np.ndarray | None, before: np.ndarray | None) -> np.ndarray | None:
    """Return the inflows half a step after ``now``, linear through ``before`` half a step before (None: ``now``)."""
    return now if before is None or now is None else now + (now - before)


def _derivative(
    model: NonlinearHeli,
    s: list[float],
    c: list[float],
    start: tuple[Any, Any] = (None, None),
    wind: np.ndarray | None = None,
) -> tuple[list[float], tuple[Any, Any]]:
    """Compute the state derivative of one state ``s`` (15 floats) under commands ``c``, and the two inflows.

    ``start``: warm starts of the two inflows (see :func:`_inflow`); None entries start cold. ``wind``: the air
    mass's NED velocity (None: still air); the loads see the body velocity relative to it (module docstring).
    """
    (
        drag, m, g, rot, lt, ht, d_col, omega, radius, h, a_sigma, rho_area, kappa, profile, two_k_mu, rot_eps0,
        eps_lam, k_cyc, k_h0, k_beta, tip_tr, d_ped, a_sigma_tr, thrust_tr_k, s_x, s_y, s_z, rot_eps_vf, half_rho_vf,
        cla_vf, stall2, lh, half_rho_ht, cla_ht, k_lam_ht, ixx, iyy, izz, tau, col_trim, ped_trim, tip_tr2, iyy_izz,
        izz_ixx, ixx_iyy,
    ) = _TERMS(model.constants)  # fmt: skip
    _, _, _, u, v, w, q0, q1, q2, q3, p, q, r, a, b = s
    lon, lat, col, ped = c
    # body -> NED rotation from the (unit) quaternion; gravity in body axes is g * its third row
    q11, q22, q33 = q1 * q1, q2 * q2, q3 * q3  # the nine products, each once
    q01, q02, q03, q12, q13, q23 = q0 * q1, q0 * q2, q0 * q3, q1 * q2, q1 * q3, q2 * q3
    r31, r32, r33 = 2.0 * (q13 - q02), 2.0 * (q23 + q01), 1.0 - 2.0 * (q11 + q22)
    r11, r12, r13 = 1.0 - 2.0 * (q22 + q33), 2.0 * (q12 - q03), 2.0 * (q13 + q02)
    r21, r22, r23 = 2.0 * (q12 + q03), 1.0 - 2.0 * (q11 + q33), 2.0 * (q23 - q01)
    ua, va, wa = u, v, w  # velocity relative to the air: the loads' (below); u, v, w: the kinematics'
    if wind is not None:
        wn, we, wd = (float(x) for x in wind)
        ua = u - (r11 * wn + r21 * we + r31 * wd)  # R^T wind: the air's velocity in body axes
        va = v - (r12 * wn + r22 * we + r32 * wd)
        wa = w - (r13 * wn + r23 * we + r33 * wd)
    fx = fy = fz = ml = mm = mn = 0.0
    v_i = v_itr = 0.0
    lam = lam_tr = None
    flap_a = flap_b = 0.0  # TPP tilt the rotor drives a, b towards (Mettler form, data README 2)
    # the tail-rotor hub at (-l_tr, 0, -h_tr): the tail rotor's and the fin's velocity (to the air)
    ut, vt, wt = ua - ht * q, va - lt * r + ht * p, wa + lt * q
    if model.rotor:
        theta0 = col_trim + col * d_col
        tip = (omega - rot * r) * radius  # governor holds rpm relative to the airframe (data README 4.4)
        uh, vh = ua - h * q, va + h * p  # hub velocity (to the air), hub h_mr above the CG
        mu2, mu_z = (uh * uh + vh * vh) / (tip * tip), wa / tip
        # tail rotor, thrust along rotation * y; more pedal = nose right
        theta_tr = ped_trim - rot * ped * d_ped
        mu2_tr, mu_z_tr = (ut * ut + wt * wt) / tip_tr2, -rot * vt / tip_tr
        lam, ct = _rotor(a_sigma, theta0, mu2, mu_z, start[0])
        lam_tr, ct_tr = _rotor(a_sigma_tr, theta_tr, mu2_tr, mu_z_tr, start[1])
        dyn = rho_area * tip * tip
        thrust = ct * dyn
        # C_Q = C_T (kappa lambda_i - mu_z) + sigma C_d0 (1 + 7/3 mu^2) / 8 (Gavrilets; kappa: data README 4.5)
        torque = (ct * (kappa * lam - mu_z) + profile * (1.0 + 7.0 / 3.0 * mu2)) * dyn * radius
        v_i = lam * tip
        # flap-back / dihedral d a1 / d mu = 2 K_mu (4/3 theta0 - lambda) (Gavrilets; data README 4.3),
        # hub-spring cross-coupling A_b = rotation * eps, B_a = -rotation * eps (data README 4.2)
        back = two_k_mu * (4.0 / 3.0 * theta0 - lam) / tip
        eps = rot_eps0 * (1.0 + eps_lam / lam)
        flap_a = eps * b + k_cyc * lon + back * uh
        flap_b = -eps * a + k_cyc * lat - back * vh
        # thrust along the TPP normal, profile H-force at the hub (data README 4.3); moments about the CG
        ca = math.cos(a)
        k_h = k_h0 * tip
        hx = -thrust * math.sin(a) - k_h * uh
        hy = thrust * ca * math.sin(b) - k_h * vh
        fx, fy, fz = hx, hy, -thrust * ca * math.cos(b)
        ml = k_beta * b + h * hy
        mm = k_beta * a - h * hx
        mn = rot * torque  # reaction of the rotor drive on the airframe
        ty = rot * ct_tr * thrust_tr_k
        v_itr = lam_tr * tip_tr
        fy = fy + ty
        ml = ml + ht * ty
        mn = mn - lt * ty
    if model.airframe:
        # fuselage in the main-rotor wash, at the CG (Gavrilets)
        wf = wa - v_i
        k = drag * math.sqrt(ua * ua + va * va + wf * wf)
        fx = fx + k * s_x * ua
        fy = fy + k * s_y * va
        fz = fz + k * s_z * wf
        # vertical fin at the tail-rotor hub, in eps_vf of the tail wake (the wake runs along -rotation * y)
        v_fin = vt + rot_eps_vf * v_itr
        # and the horizontal stabilizer l_ht aft of the CG, in K_lambda v_i of main-rotor wash
        w_ht = wa + lh * q - k_lam_ht * v_i
        y_fin = _surface(math, half_rho_vf, cla_vf, stall2, ut, v_fin)
        z_ht = _surface(math, half_rho_ht, cla_ht, stall2, ua, w_ht)
        fy = fy + y_fin
        ml = ml + ht * y_fin
        mn = mn - lt * y_fin
        fz = fz + z_ht
        mm = mm + lh * z_ht
    return [
        r11 * u + r12 * v + r13 * w,
        r21 * u + r22 * v + r23 * w,
        r31 * u + r32 * v + r33 * w,
        r * v - q * w + fx / m + g * r31,
        p * w - r * u + fy / m + g * r32,
        q * u - p * v + fz / m + g * r33,
        -0.5 * (q1 * p + q2 * q + q3 * r),
        0.5 * (q0 * p + q2 * r - q3 * q),
        0.5 * (q0 * q - q1 * r + q3 * p),
        0.5 * (q0 * r + q1 * q - q2 * p),
        (iyy_izz * q * r + ml) / ixx,
        (izz_ixx * p * r + mm) / iyy,
        (ixx_iyy * p * q + mn) / izz,
        -q + (flap_a - a) / tau,
        -p + (flap_b - b) / tau,
    ], (lam, lam_tr)


# -- the batch: the same arithmetic, entry by entry, in packed (k, N) arrays ----------------------------------------
# numpy's per-call overhead (0.6-0.9 us) costs about as much as 100 helicopters' arithmetic, so the batch forms the
# quantities that go through one formula (the two rotors, the two surfaces, the three axes) as the rows of one array
# and gathers operands with one ``take``. Every operand of a packed operation has the result's shape or is 0-d
# (numpy's fast path: a broadcast row or column, or a strided view, costs about twice). Each entry keeps the float
# path's operations in their order (products by exact factors of 2, sums with exact zeros, sign flips), so that a
# row is the float path's to the last bit but for numpy's sin, cos and exp against libm's and the inflow's Newton
# form (the same root to rounding).


def _rotation_map() -> np.ndarray:
    """Return the map of the quaternion's pairwise products ``q_a q_b`` (16, a-major) to ``R - I`` and ``R``'s row 3.

    Rows: the nine entries of the body -> NED rotation R column by column (r11 r21 r31 r12 ...), then r31 r32 r33
    (gravity's direction in body axes). Every entry is ``2 (q_a q_b +- q_c q_d)`` off the identity: products by 2
    and one sum, exact in any order, so that the map's product rounds as the float path's formula does.
    """
    entries = {
        (0, 0): ((2, 2, -2.0), (3, 3, -2.0)), (0, 1): ((1, 2, 2.0), (0, 3, -2.0)), (0, 2): ((1, 3, 2.0), (0, 2, 2.0)),
        (1, 0): ((1, 2, 2.0), (0, 3, 2.0)), (1, 1): ((1, 1, -2.0), (3, 3, -2.0)), (1, 2): ((2, 3, 2.0), (0, 1, -2.0)),
        (2, 0): ((1, 3, 2.0), (0, 2, -2.0)), (2, 1): ((2, 3, 2.0), (0, 1, 2.0)), (2, 2): ((1, 1, -2.0), (2, 2, -2.0)),
    }  # fmt: skip
    T = np.zeros((12, 4, 4))
    for (i, j), terms in entries.items():
        for a, b, coef in terms:
            T[3 * j + i, a, b] = coef
            if i == 2:
                T[9 + j, a, b] = coef
    return T.reshape(12, 16)


_ROTATION = _rotation_map()
#: The identity the rotation's entries are taken off, in :func:`_rotation_map`'s rows (12, 1).
_ROTATION_EYE = np.r_[np.eye(3).T.reshape(9), 0.0, 0.0, 1.0][:, None]
#: The literals of the batch's formulas as 0-d arrays: numpy takes a 0-d operand at its fast path, a Python float it
#: converts at every call (the same values: the same results).
_HALF, _ONE, _TWO, _THIRD = np.asarray(0.5), np.asarray(1.0), np.asarray(2.0), np.asarray(1.0 / 3.0)
_FOUR, _FOUR_THIRDS, _SEVEN_THIRDS = np.asarray(4.0), np.asarray(4.0 / 3.0), np.asarray(7.0 / 3.0)
_ZERO, _TINY_0D, _STOP = np.asarray(0.0), np.asarray(_TINY), np.asarray(INFLOW_STOP)
# hub air velocities x (8, N) = air[_HUB_AIR] + lever * state[_HUB_RATE] (vt then + h_tr p): rows
# [uh ut ua vh wt wa vt w_ht], so that the rotor pairs (uh, ut), (vh, wt), (wa, vt) and the surfaces' (ut, ua),
# (vt, w_ht) are slices
_HUB_AIR = np.array([0, 0, 0, 1, 2, 2, 1, 2])
_HUB_RATE = np.array([1, 1, 1, 0, 1, 1, 2, 1]) + _I["p"]
# the bilinear terms of the state derivative as products of two gathers of the state, ``(first, second)``: vel x
# rates as the first three products less the next three, the quaternion rate as three terms of four (its signs on
# the second factor), the gyroscopic products (the inertia difference multiplies the first factor first)
_PRODUCTS = (
    *(("v", "r"), ("w", "p"), ("u", "q")), *(("w", "q"), ("u", "r"), ("v", "p")),
    *(("q1", "p"), ("q0", "p"), ("q0", "q"), ("q0", "r")),
    *(("q2", "q"), ("q2", "r"), ("q1", "-r"), ("q1", "q")),
    *(("q3", "r"), ("q3", "-q"), ("q3", "p"), ("q2", "-p")),
    *(("q", "r"), ("p", "r"), ("p", "q")),
)  # fmt: skip
_FIRST = np.array([_I[a] for a, _ in _PRODUCTS])
_SECOND = np.array([_I[b.lstrip("-")] for _, b in _PRODUCTS])
_VEL3 = np.repeat(np.arange(3, 6), 3)  # u u u v v v w w w: R's columns times the velocity
_ROTOR_R = np.array([_I["r"], _I["r"]])
_BA = np.array([_I["b"], _I["a"]])
_UV_HUB = np.array([0, 3])  # uh, vh of the hub air velocities
_FIN_STAB_FIN = np.array([0, 1, 0])  # the fin's, the stabilizer's, the fin's force: the moments' order
_QP = np.array([_I["q"], _I["p"]])


def _gather_rows(*parts: np.ndarray) -> tuple[np.ndarray, list[slice]]:
    """Return the state rows of ``parts`` one after the other, and each part's slice of them: one ``take`` for all."""
    ends = np.cumsum([0, *(len(q) for q in parts)]).tolist()
    return np.concatenate(parts), [slice(a, b) for a, b in pairwise(ends)]


# the state rows every stage gathers, in one take: the hub velocities' (still air), their rates, the rotors' r, the
# flapping swapped (b, a), the two factors of the bilinear terms, the velocity by R's columns, the flapping's rates
_GATHER, (_G_AIR, _G_RATE, _G_R, _G_BA, _G_FIRST, _G_SECOND, _G_VEL3, _G_QP) = _gather_rows(
    _HUB_AIR + _I["u"], _HUB_RATE, _ROTOR_R, _BA, _FIRST, _SECOND, _VEL3, _QP
)
_SWAP = np.array([1, 0])


def _batch_constants(model: NonlinearHeli, n: int) -> dict[str, np.ndarray]:
    """Pack the constants the batch derivative of ``n`` helicopters reads: 0-d, (n,), or its formulas' rows (k, n).

    The packed rows are whole (k, n) arrays, not broadcast, for numpy's fast path.
    """
    c = model.array_constants

    def pack(*values: Any) -> np.ndarray:
        return np.stack([np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in values])

    rot = c["rotation"]
    return {
        **c,
        "lever": pack(-c["h_mr"], -c["h_tr"], 0.0, c["h_mr"], c["l_tr"], 0.0, -c["l_tr"], c["l_ht"]),
        # tip speeds (Omega - rotation r) R of the main rotor, the tail's fixed
        "tip_c": pack(c["Omega"], c["tip_tr"]),
        "tip_r": pack(rot, 0.0),
        "tip_radius": pack(c["R"], 1.0),
        "muz_sign": pack(1.0, -rot),
        # a sigma / 4 and / 8 (exact scalings): alpha / 2 and beta / 2 of the two rotors' inflows
        "quarter_a_sigma2": pack(c["a_sigma"], c["a_sigma_tr"]) * 0.25,
        "eighth_a_sigma2": pack(c["a_sigma"], c["a_sigma_tr"]) * 0.125,
        # the command terms of the three controls an RK4 step sees (start, half, end), stage after stage
        "theta_trim3": pack(*(c["col_trim"], c["ped_trim"]) * 3).reshape(3, 2, n),
        "theta_gain3": pack(*(c["delta_col_max"], -rot * c["delta_ped_max"]) * 3).reshape(3, 2, n),
        "k_cyc3": pack(*(c["k_cyc"],) * 6).reshape(3, 2, n),
        "signs2": pack(1.0, -1.0),
        "h_mr_signs": pack(c["h_mr"], -c["h_mr"]),
        "side_lever": pack(c["h_tr"], c["l_ht"], -c["l_tr"]),
        "half_rho2": pack(c["half_rho_vf"], c["half_rho_ht"]),
        "lift_slope2": pack(c["C_La_vf"], c["C_La_ht"]),
        "wash2": pack(c["rot_eps_vf"], -c["K_lambda_ht"]),
        "tau2": pack(c["tau_e_analog"], c["tau_e_analog"]),
        "areas": pack(c["S_x"], c["S_y"], c["S_z"]),
        "mass3": pack(c["mass"], c["mass"], c["mass"]),
        "inertia_diff": pack(c["Iyy_Izz"], c["Izz_Ixx"], c["Ixx_Iyy"]),
        "inertia": pack(c["Ixx"], c["Iyy"], c["Izz"]),
        "half_signs": pack(-0.5, 0.5, 0.5, 0.5),
        "second_sign": pack(*(-1.0 if b.startswith("-") else 1.0 for _, b in _PRODUCTS)),
        "eye": np.broadcast_to(_ROTATION_EYE, (len(_ROTATION_EYE), n)).copy(),
    }


class _Commands(NamedTuple):
    """The command terms of one stage's controls (4, N), formed once for the stages that share them.

    A tuple: a frozen dataclass costs as much to build as its three products. ``cyclic``: ``K_cyc delta_cyc_max
    [lon lat]`` (2, N); ``theta``: the main and tail blade pitches (2, N), rad; ``theta43``: ``4/3`` of the main
    rotor's (N,).
    """

    cyclic: np.ndarray
    theta: np.ndarray
    theta43: np.ndarray


def _commands(k: Mapping[str, np.ndarray], rows: np.ndarray) -> list[_Commands]:
    """Form the command terms of s stages' controls ``rows`` (s, 4, N), s <= 3, all stages in each operation.

    Each entry the float path's ``theta0``, ``theta_tr``, ``k_cyc lon``...
    """
    n = len(rows)
    theta = k["theta_trim3"][:n] + rows[:, 2:4] * k["theta_gain3"][:n]
    cyclic = k["k_cyc3"][:n] * rows[:, 0:2]
    theta43 = _FOUR_THIRDS * theta[:, 0]
    return [_Commands(cyclic[i], theta[i], theta43[i]) for i in range(n)]


def _batch_inflow(
    alpha2: np.ndarray, beta2: np.ndarray, mu2: np.ndarray, mu_z: np.ndarray, start: np.ndarray | None = None
) -> np.ndarray:
    """Solve :func:`_inflow`'s equation for a batch's rotors (k, N), from its halves ``alpha / 2``, ``beta / 2``.

    The same root by Newton steps on ``G(lambda) = lambda (sqrt(mu^2 + (lambda - mu_z)^2) + beta / 2) - alpha / 2``,
    12 operations a step against 17 for :func:`_inflow`'s residual, from the axial root of :func:`_inflow` (cold)
    or from ``start``: at most :data:`INFLOW_NEWTON_STEPS`, ending after a step below :data:`INFLOW_STOP` relative
    in every entry; from a start where none was, cold (a start far from the root: a state set anew). Quadratic
    convergence: the error after a step is about a third of the step's square, relative, so that a start within
    1e-9 passes the test after one step (half of :func:`batch_rk4_step`'s predictions in a campaign, nine in ten
    of its first stages), within 1e-4 after two, 1e-2 after three; cold, in forward flight, five or six.
    """
    mu2_tiny = mu2 + _TINY_0D
    lam = start
    if start is None:
        half_b = mu_z - beta2
        lam = _HALF * (half_b + np.sqrt(np.maximum(half_b * half_b + _FOUR * alpha2, _ZERO)))
    for _ in range(INFLOW_NEWTON_STEPS):
        d = lam - mu_z
        r = np.sqrt(mu2_tiny + d * d)
        t = r + beta2
        delta = (lam * t - alpha2) / (t + lam * d / r)
        lam = lam - delta
        if np.count_nonzero(abs(delta) <= _STOP * abs(lam)) == lam.size:  # all(): a third the cost
            return lam
    return lam if start is None else _batch_inflow(alpha2, beta2, mu2, mu_z)


def _batch_derivative(
    model: NonlinearHeli,
    k: Mapping[str, np.ndarray],
    s: np.ndarray,
    cmd: _Commands,
    start: np.ndarray | None = None,
    wind: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Compute :func:`_derivative` of a batch's columns ``s`` (15, N): d(state)/dt (15, N) and the two inflows (2, N).

    ``k``: :func:`_batch_constants`; ``cmd``: :func:`_commands` of the stage's controls; ``start``: the inflows' warm
    start (2, N), or None (cold).
    """
    N = s.shape[1]
    vel, flap = s[3:6], s[13:15]
    quat = s[6:10]
    R = _ROTATION @ (quat[:, None] * quat).reshape(16, N) + k["eye"]  # R by columns, then its third row (12, N)
    air = vel  # velocity relative to the air: the loads' (below); vel: the kinematics'
    if wind is not None:
        wn, we, wd = (float(x) for x in wind)
        air = vel - (R[0:9:3] * wn + R[1:9:3] * we + R[2:9:3] * wd)  # R^T wind
    g = s.take(_GATHER, 0)
    hub_air = g[_G_AIR] if wind is None else air.take(_HUB_AIR, 0)
    x = hub_air + k["lever"] * g[_G_RATE]  # [uh ut ua vh wt wa vt w_ht] (8, N)
    x[6] += k["h_tr"] * s[10]  # + h_tr p
    force, moment, target = np.zeros((3, N)), np.zeros((3, N)), _ZERO  # target: the TPP tilt driven to
    v_i = lam = None
    if model.rotor:
        tip = (k["tip_c"] - k["tip_r"] * g[_G_R]) * k["tip_radius"]  # main, tail (2, N)
        xx = x * x
        mu2 = (xx[0:2] + xx[3:5]) / (tip * tip)
        mu_z = x[5:7] * k["muz_sign"] / tip
        # _rotor's C_T and inflow from the halves of alpha and beta (exact scalings: the same values)
        alpha2 = k["quarter_a_sigma2"] * (cmd.theta * (_THIRD + _HALF * mu2) + _HALF * mu_z)
        beta2 = k["eighth_a_sigma2"]
        lam = _batch_inflow(alpha2, beta2, mu2, mu_z, start)
        ct = alpha2 - beta2 * lam
        ct += ct
        v_i = lam * tip  # main and tail induced velocities
        tip0, lam0, ct0 = tip[0], lam[0], ct[0]
        dyn = k["rho_area"] * tip0 * tip0
        thrust = ct0 * dyn
        torque = (ct0 * (k["kappa"] * lam0 - mu_z[0]) + k["profile"] * (_ONE + _SEVEN_THIRDS * mu2[0])) * dyn * k["R"]
        back = k["two_K_mu"] * (cmd.theta43 - lam0) / tip0
        eps = k["rot_eps0"] * (_ONE + k["eps_lam"] / lam0)
        # [eps b + k_cyc lon + back uh, -eps a + k_cyc lat - back vh]: the float path's, a sign flip exact
        uv = x.take(_UV_HUB, 0)  # uh, vh
        target = k["signs2"] * eps * g[_G_BA] + cmd.cyclic
        target += k["signs2"] * back * uv
        sin, cos_ba = np.sin(flap), np.cos(g[_G_BA])  # [sin a, sin b], [cos b, cos a]
        pull = thrust * cos_ba
        np.negative(thrust, out=pull[0])  # [-T, T cos a]
        hxy = pull * sin - k["k_h"] * tip0 * uv  # the hub forces [hx, hy], each the float path's
        ty = k["rotation"] * ct[1] * k["thrust_tr"]
        force[0:2] = hxy
        force[1] += ty
        np.multiply(-pull[1], cos_ba[0], out=force[2])  # -T cos a cos b
        # [K_beta b + h_mr hy, K_beta a - h_mr hx], then the tail's
        np.add(k["K_beta"] * g[_G_BA], k["h_mr_signs"] * hxy.take(_SWAP, 0), out=moment[0:2])
        moment[0] += k["h_tr"] * ty
        np.subtract(k["rotation"] * torque, k["l_tr"] * ty, out=moment[2])
    if model.airframe:
        fus = air.copy()
        if v_i is not None:
            fus[2] -= v_i[0]  # the fuselage in the main-rotor wash
        # the sum row after row: the float path's order of the three squares
        force += k["drag"] * np.sqrt(np.add.reduce(fus * fus, 0)) * k["areas"] * fus
        normal = x[6:8] if v_i is None else x[6:8] + k["wash2"] * v_i.take(_SWAP, 0)
        side = _surface(np, k["half_rho2"], k["lift_slope2"], k["stall2"], x[1:3], normal, _TINY_0D)  # fin y, stab z
        force[1:3] += side
        moment += k["side_lever"] * side.take(_FIN_STAB_FIN, 0)  # + h_tr y_fin, + l_ht z_ht, - l_tr y_fin
    first = g[_G_FIRST]
    first[18:21] *= k["inertia_diff"]
    prod = first * (g[_G_SECOND] * k["second_sign"])
    col = R[0:9] * g[_G_VEL3]
    out = np.empty((15, N))
    np.add(col[0:3] + col[3:6], col[6:9], out=out[0:3])
    np.add(prod[0:3] - prod[3:6] + force / k["mass3"], k["g"] * R[9:12], out=out[3:6])
    np.multiply(k["half_signs"], prod[6:10] + prod[10:14] + prod[14:18], out=out[6:10])
    np.divide(prod[18:21] + moment, k["inertia"], out=out[10:13])
    np.subtract((target - flap) / k["tau2"], g[_G_QP], out=out[13:15])
    return out, lam


def quaternion_from_euler(phi: Any, theta: Any, psi: Any) -> np.ndarray:
    """Return the unit quaternion ``[q0 q1 q2 q3]`` (body -> NED) of ZYX Euler angles, rad; shape ``(..., 4)``."""
    half = np.multiply(np.stack(np.broadcast_arrays(phi, theta, psi)), 0.5)  # the three angles' cosines at once
    (cf, ct, cp), (sf, st, sp) = np.cos(half), np.sin(half)
    q = np.empty((*half.shape[1:], 4))
    q[..., 0] = cf * ct * cp + sf * st * sp
    q[..., 1] = sf * ct * cp - cf * st * sp
    q[..., 2] = cf * st * cp + sf * ct * sp
    q[..., 3] = cf * ct * sp - sf * st * cp
    return q


def euler_from_quaternion(quat: np.ndarray) -> np.ndarray:
    """Return the ZYX Euler angles ``[phi theta psi]`` (rad) of quaternions ``(..., 4)`` (normalised first)."""
    return np.stack(_euler_angles(np.asarray(quat, dtype=float)), axis=-1)


def _euler_angles(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return :func:`euler_from_quaternion`'s phi, theta, psi of quaternions ``q`` (..., 4), each (...,), rad.

    The norm is ``np.linalg.norm``'s (the root of the reduced squares) and the clip ``np.clip``'s, at a third of
    their cost.
    """
    q = q / np.sqrt(np.add.reduce(q * q, axis=-1, keepdims=True))
    q0, q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    phi = np.arctan2(2.0 * (q0 * q1 + q2 * q3), 1.0 - 2.0 * (q1 * q1 + q2 * q2))
    theta = np.arcsin(np.minimum(np.maximum(2.0 * (q0 * q2 - q3 * q1), -1.0), 1.0))
    psi = np.arctan2(2.0 * (q0 * q3 + q1 * q2), 1.0 - 2.0 * (q2 * q2 + q3 * q3))
    return phi, theta, psi


#: Where each of the linear model's 11 states sits: velocity and rate entries index the 15-state vector.
_LINEAR_FROM_FULL = {"u": "u", "v": "v", "q": "q", "p": "p", "a": "a", "b": "b", "w": "w", "r": "r"}


@cache
def _linear_indices() -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """Return the linear states that are full states' entries (their columns, then the full ones) and all columns."""
    from heli_lmi_ros.model.hover import STATE_NAMES as LINEAR_NAMES

    lin = {n: i for i, n in enumerate(LINEAR_NAMES)}
    return np.array([lin[n] for n in _LINEAR_FROM_FULL]), np.array([_I[n] for n in _LINEAR_FROM_FULL.values()]), lin


def to_linear_state(state: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
    """Return the linear model's state ``[u v theta phi q p a b w r psi]`` of full states.

    Parameters
    ----------
    state : ndarray, shape (15,) or (N, 15)
    reference : ndarray, shape (11,), optional
        Subtracted (e.g. a trim's ``x``); the heading difference is wrapped to [-pi, pi).

    Returns
    -------
    ndarray, shape (11,) or (N, 11)
        m/s, rad, rad/s.
    """
    s = np.asarray(state, dtype=float)
    lin_cols, full_cols, k = _linear_indices()
    x = np.empty((*s.shape[:-1], len(k)))
    x[..., lin_cols] = s[..., full_cols]
    x[..., k["phi"]], x[..., k["theta"]], x[..., k["psi"]] = _euler_angles(s[..., 6:10])
    if reference is None:
        return x
    dx = x - np.asarray(reference, dtype=float)
    psi = k["psi"]
    dx[..., psi] = (dx[..., psi] + math.pi) % (2.0 * math.pi) - math.pi
    return dx


def from_linear_state(x: np.ndarray, position: np.ndarray | None = None) -> np.ndarray:
    """Build full states of linear-model states ``[u v theta phi q p a b w r psi]`` (see :func:`to_linear_state`).

    Parameters
    ----------
    x : ndarray, shape (11,) or (N, 11)
    position : ndarray, shape (3,) or (N, 3), optional
        NED position, m (default 0).

    Returns
    -------
    ndarray, shape (15,) or (N, 15)
    """
    x = np.asarray(x, dtype=float)
    lin_cols, full_cols, k = _linear_indices()
    s = np.zeros((*x.shape[:-1], len(STATE_NAMES)))
    if position is not None:
        s[..., 0:3] = position
    s[..., full_cols] = x[..., lin_cols]
    s[..., 6:10] = quaternion_from_euler(x[..., k["phi"]], x[..., k["theta"]], x[..., k["psi"]])
    return s


def linear_derivative(model: NonlinearHeli, x: np.ndarray, controls: np.ndarray) -> np.ndarray:
    """Compute d/dt of the linear model's state vector under the nonlinear dynamics (exact Euler-angle kinematics).

    Parameters
    ----------
    x : ndarray, shape (N, 11)
        ``[u v theta phi q p a b w r psi]``.
    controls : ndarray, shape (N, 4) or (4,)

    Returns
    -------
    ndarray, shape (N, 11)
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    full = from_linear_state(x)
    if x.shape[0] == 1:  # one state (a trim's root finding): the float path, 20x faster than a batch of one
        sd = f(model, full[0], np.reshape(controls, 4))[None]
    else:
        sd = f(model, full, controls)
    lin_cols, full_cols, k = _linear_indices()
    phi, theta = x[:, k["phi"]], x[:, k["theta"]]
    p, q, r = x[:, k["p"]], x[:, k["q"]], x[:, k["r"]]
    sin_phi, cos_phi = np.sin(phi), np.cos(phi)
    qr = q * sin_phi + r * cos_phi
    out = np.empty(x.shape)
    out[:, lin_cols] = sd[:, full_cols]
    out[:, k["phi"]] = p + qr * np.tan(theta)
    out[:, k["theta"]] = q * cos_phi - r * sin_phi
    out[:, k["psi"]] = qr / np.cos(theta)
    return out
