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
``(N, 15)`` with numpy; both run the same code.
"""

from __future__ import annotations

import math
import operator
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import yaml

from heli_lmi_ros.errors import ConfigError

STATE_NAMES: tuple[str, ...] = ("n", "e", "d", "u", "v", "w", "q0", "q1", "q2", "q3", "p", "q", "r", "a", "b")
#: Newton steps of the momentum-inflow solution. From the axial-flight root they reach 4e-15 relative on a
#: grid of theta0 in [-0.05, 0.3] rad, mu <= 0.16, mu_z in [-0.06, 0.03] (positive thrust), for both rotors.
INFLOW_NEWTON_STEPS = 6
#: Newton steps from a warm start (the inflow of the step's first RK4 stage, within ~1e-2 relative for dt <= 0.01 s):
#: quadratic convergence takes 1e-2 to below 1e-16 in 3.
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


def _inflow(xp: ModuleType, alpha: Any, beta: float, mu2: Any, mu_z: Any, start: Any = None) -> Any:
    """Solve for the induced inflow ratio of momentum theory with blade-element thrust ``C_T = alpha - beta lambda``.

    Solves ``lambda = C_T / (2 sqrt(mu^2 + (lambda - mu_z)^2))`` (Gavrilets' lambda_0 equation) by Newton steps
    from its exact solution at ``mu = 0`` (axial flight), the root of ``lambda^2 + (beta / 2 - mu_z) lambda -
    alpha / 2 = 0``, or from ``start``: at most :data:`INFLOW_NEWTON_STEPS` (:data:`INFLOW_WARM_STEPS` from
    ``start``), stopping after a step below :data:`INFLOW_STOP` relative (every row's, for a batch). A batch from
    ``start`` takes all its steps: the test costs a quarter of a step, and a step past convergence moves lambda by
    rounding only.
    """
    if start is None:
        half_b = mu_z - 0.5 * beta
        disc = half_b * half_b + 2.0 * alpha
        lam = 0.5 * (half_b + xp.sqrt(0.5 * (disc + abs(disc))))  # max(disc, 0) for floats and arrays alike
        steps = INFLOW_NEWTON_STEPS
    else:
        lam, steps = start, INFLOW_WARM_STEPS
    sqrt, tiny, stop = xp.sqrt, _TINY, INFLOW_STOP
    for _ in range(steps):
        ct = alpha - beta * lam
        d = lam - mu_z
        s2 = mu2 + d * d + tiny
        half_inv = 0.5 / sqrt(s2)
        delta = (lam - ct * half_inv) / (1.0 + (beta + ct * d / s2) * half_inv)
        lam = lam - delta
        if xp is math:
            if abs(delta) <= stop * abs(lam):
                break
        elif start is None and (abs(delta) <= stop * abs(lam)).all():
            break
    return lam


def _rotor(xp: ModuleType, a_sigma: Any, theta0: Any, mu2: Any, mu_z: Any, start: Any = None) -> tuple[Any, Any]:
    """Compute blade-element thrust with momentum inflow (Gavrilets): ``(lambda_i, C_T)``.

    ``C_T = (a sigma / 2) [theta0 (1/3 + mu^2 / 2) + (mu_z - lambda_i) / 2]``; ``mu_z`` is the shaft-axis
    advance ratio, positive against the thrust (descent); ``start``: a warm start of the inflow, or None.
    """
    alpha = 0.5 * a_sigma * (theta0 * (1.0 / 3.0 + 0.5 * mu2) + 0.5 * mu_z)
    lam = _inflow(xp, alpha, 0.25 * a_sigma, mu2, mu_z, start)
    return lam, alpha - 0.25 * a_sigma * lam


def _both(fn: Any, first: tuple[Any, ...], second: tuple[Any, ...], like: np.ndarray) -> tuple[Any, Any]:
    """Return ``fn(np, *first)`` and ``fn(np, *second)`` of a batch (two rotors, two surfaces), ``like`` a column (N,).

    The two are one ``(2, N)`` problem: the same arithmetic entry by entry at half the numpy calls (each costs
    about as much for one helicopter as for a hundred). Floats call ``fn`` twice instead (cheaper than this call).
    """
    pair = np.empty((len(first), 2, *like.shape))
    for row, x, y in zip(pair, first, second, strict=True):
        row[0], row[1] = x, y
    out = fn(np, *pair)
    if isinstance(out, tuple):
        return tuple(o[0] for o in out), tuple(o[1] for o in out)
    return out[0], out[1]


def _surface(xp: ModuleType, half_rho_s: Any, lift_slope: Any, stall2: Any, along: Any, normal: Any) -> Any:
    """Compute the normal force on a fin or stabilizer moving at ``along`` (chordwise) and ``normal``, N.

    ``-rho S (C_La |along| normal * fade + |normal| normal) / 2`` (Gavrilets' fin / stabilizer force);
    the lift-slope term fades as ``exp(-(normal / (stall along))^4)`` past the stall ratio.
    """
    ratio = normal * normal / (stall2 * along * along + _TINY)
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


def _columns(state: np.ndarray, controls: np.ndarray) -> tuple[ModuleType, bool, Any, list[Any]]:
    """Split state and controls into per-component columns: Python floats for one state, for a batch arrays.

    A batch's state columns are the rows of one contiguous (15, N) array (a strided column costs a quarter more
    a ufunc), which :func:`rk4_step` combines in one operation a stage.
    """
    state = np.asarray(state, dtype=float)
    if state.ndim == 1:
        return math, True, state.tolist(), _control_columns(None, controls)
    return np, False, np.ascontiguousarray(state.T), _control_columns(state.shape[0], controls)


def _control_columns(batch: int | None, controls: np.ndarray) -> list[Any]:
    """Split controls into columns: floats for one state (``batch`` None), arrays of ``batch`` rows otherwise."""
    if batch is None:
        return np.asarray(controls, dtype=float).tolist()
    u = np.asarray(controls, dtype=float)
    if u.shape != (batch, 4):  # np.broadcast_to costs as much as the rest of this call
        u = np.broadcast_to(u, (batch, 4))
    return list(np.ascontiguousarray(u.T))


def _assemble(single: bool, cols: Any) -> np.ndarray:
    return np.array(cols) if single else np.ascontiguousarray(np.asarray(cols).T)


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
    xp, single, s, c = _columns(state, controls)
    return _assemble(single, _derivative(model, xp, s, c, wind=wind)[0])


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
    xp, single, s, c = _columns(state, controls)
    batch = None if single else len(s[0])
    c_half, c_end = (c, c) if later is None else (_control_columns(batch, v) for v in later)
    # each later stage starts its inflow from the stage before (k3's state is k2's to O(dt^2))
    if single:  # Python floats, column by column

        def stage(h: float, k: list[float]) -> Any:
            return [x + h * d for x, d in zip(s, k, strict=True)]
    else:  # the (15, N) columns in one operation (the same arithmetic, entry by entry)
        stacked: list[np.ndarray] = []  # k1, k2, k3 as (15, N), for the step's sum too

        def stage(h: float, k: list[np.ndarray]) -> Any:
            stacked.append(np.array(k))
            return s + h * stacked[-1]

    k1, inflow = _derivative(model, xp, s, c, wind=wind)
    k2, inflow = _derivative(model, xp, stage(0.5 * dt, k1), c_half, inflow, wind)
    k3, inflow = _derivative(model, xp, stage(0.5 * dt, k2), c_half, inflow, wind)
    k4 = _derivative(model, xp, stage(dt, k3), c_end, inflow, wind)[0]
    if single:
        new = [x + dt / 6.0 * (a + 2.0 * (b + d) + e) for x, a, b, d, e in zip(s, k1, k2, k3, k4, strict=True)]
        norm = math.sqrt(new[6] ** 2 + new[7] ** 2 + new[8] ** 2 + new[9] ** 2)
        new[6:10] = [x / norm for x in new[6:10]]
        return np.array(new)
    a, b, d, e = (*stacked, np.array(k4))
    new = s + dt / 6.0 * (a + 2.0 * (b + d) + e)
    new[6:10] /= np.sqrt(new[6] ** 2 + new[7] ** 2 + new[8] ** 2 + new[9] ** 2)
    return np.ascontiguousarray(new.T)


def _derivative(
    model: NonlinearHeli,
    xp: ModuleType,
    s: list[Any],
    c: list[Any],
    start: tuple[Any, Any] = (None, None),
    wind: np.ndarray | None = None,
) -> tuple[list[Any], tuple[Any, Any]]:
    """Compute the state derivative of columns ``s`` under commands ``c``, and the main and tail inflows.

    ``start``: warm starts of the two inflows (see :func:`_inflow`); None entries start cold. ``wind``: the air
    mass's NED velocity (None: still air); the loads see the body velocity relative to it (module docstring).
    """
    (
        drag, m, g, rot, lt, ht, d_col, omega, radius, h, a_sigma, rho_area, kappa, profile, two_k_mu, rot_eps0,
        eps_lam, k_cyc, k_h0, k_beta, tip_tr, d_ped, a_sigma_tr, thrust_tr_k, s_x, s_y, s_z, rot_eps_vf, half_rho_vf,
        cla_vf, stall2, lh, half_rho_ht, cla_ht, k_lam_ht, ixx, iyy, izz, tau, col_trim, ped_trim, tip_tr2, iyy_izz,
        izz_ixx, ixx_iyy,
    ) = _TERMS(model.constants if xp is math else model.array_constants)  # fmt: skip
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
        if xp is math:
            lam, ct = _rotor(xp, a_sigma, theta0, mu2, mu_z, start[0])
            lam_tr, ct_tr = _rotor(xp, a_sigma_tr, theta_tr, mu2_tr, mu_z_tr, start[1])
        else:
            warm = () if start[0] is None else start
            main, tail = (a_sigma, theta0, mu2, mu_z, *warm[:1]), (a_sigma_tr, theta_tr, mu2_tr, mu_z_tr, *warm[1:])
            (lam, ct), (lam_tr, ct_tr) = _both(_rotor, main, tail, u)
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
        ca = xp.cos(a)
        k_h = k_h0 * tip
        hx = -thrust * xp.sin(a) - k_h * uh
        hy = thrust * ca * xp.sin(b) - k_h * vh
        fx, fy, fz = hx, hy, -thrust * ca * xp.cos(b)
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
        k = drag * xp.sqrt(ua * ua + va * va + wf * wf)
        fx = fx + k * s_x * ua
        fy = fy + k * s_y * va
        fz = fz + k * s_z * wf
        # vertical fin at the tail-rotor hub, in eps_vf of the tail wake (the wake runs along -rotation * y)
        v_fin = vt + rot_eps_vf * v_itr
        # and the horizontal stabilizer l_ht aft of the CG, in K_lambda v_i of main-rotor wash
        w_ht = wa + lh * q - k_lam_ht * v_i
        if xp is math:
            y_fin = _surface(xp, half_rho_vf, cla_vf, stall2, ut, v_fin)
            z_ht = _surface(xp, half_rho_ht, cla_ht, stall2, ua, w_ht)
        else:
            fin, stab = (half_rho_vf, cla_vf, stall2, ut, v_fin), (half_rho_ht, cla_ht, stall2, ua, w_ht)
            y_fin, z_ht = _both(_surface, fin, stab, u)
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


def quaternion_from_euler(phi: Any, theta: Any, psi: Any) -> np.ndarray:
    """Return the unit quaternion ``[q0 q1 q2 q3]`` (body -> NED) of ZYX Euler angles, rad; shape ``(..., 4)``."""
    cf, sf = np.cos(np.multiply(phi, 0.5)), np.sin(np.multiply(phi, 0.5))
    ct, st = np.cos(np.multiply(theta, 0.5)), np.sin(np.multiply(theta, 0.5))
    cp, sp = np.cos(np.multiply(psi, 0.5)), np.sin(np.multiply(psi, 0.5))
    return np.stack(
        [
            cf * ct * cp + sf * st * sp,
            sf * ct * cp - cf * st * sp,
            cf * st * cp + sf * ct * sp,
            cf * ct * sp - sf * st * cp,
        ],
        axis=-1,
    )


def euler_from_quaternion(quat: np.ndarray) -> np.ndarray:
    """Return the ZYX Euler angles ``[phi theta psi]`` (rad) of quaternions ``(..., 4)`` (normalised first)."""
    q = np.asarray(quat, dtype=float)
    q0, q1, q2, q3 = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    phi = np.arctan2(2.0 * (q0 * q1 + q2 * q3), 1.0 - 2.0 * (q1 * q1 + q2 * q2))
    theta = np.arcsin(np.clip(2.0 * (q0 * q2 - q3 * q1), -1.0, 1.0))
    psi = np.arctan2(2.0 * (q0 * q3 + q1 * q2), 1.0 - 2.0 * (q2 * q2 + q3 * q3))
    return np.stack([phi, theta, psi], axis=-1)


#: Where each of the linear model's 11 states sits: velocity and rate entries index the 15-state vector.
_LINEAR_FROM_FULL = {"u": "u", "v": "v", "q": "q", "p": "p", "a": "a", "b": "b", "w": "w", "r": "r"}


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
    from heli_lmi_ros.model.hover import STATE_NAMES as LINEAR_NAMES

    s = np.asarray(state, dtype=float)
    phi, theta, psi = np.moveaxis(euler_from_quaternion(s[..., 6:10]), -1, 0)
    angles = {"theta": theta, "phi": phi, "psi": psi}
    x = np.stack([angles[n] if n in angles else s[..., _I[_LINEAR_FROM_FULL[n]]] for n in LINEAR_NAMES], axis=-1)
    if reference is None:
        return x
    dx = x - np.asarray(reference, dtype=float)
    k = LINEAR_NAMES.index("psi")
    dx[..., k] = (dx[..., k] + math.pi) % (2.0 * math.pi) - math.pi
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
    from heli_lmi_ros.model.hover import STATE_NAMES as LINEAR_NAMES

    x = np.asarray(x, dtype=float)
    k = {n: i for i, n in enumerate(LINEAR_NAMES)}
    s = np.zeros((*x.shape[:-1], len(STATE_NAMES)))
    if position is not None:
        s[..., 0:3] = position
    for lin, full in _LINEAR_FROM_FULL.items():
        s[..., _I[full]] = x[..., k[lin]]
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
    from heli_lmi_ros.model.hover import STATE_NAMES as LINEAR_NAMES

    x = np.atleast_2d(np.asarray(x, dtype=float))
    full = from_linear_state(x)
    if x.shape[0] == 1:  # one state (a trim's root finding): the float path, 20x faster than a batch of one
        sd = f(model, full[0], np.reshape(controls, 4))[None]
    else:
        sd = f(model, full, controls)
    k = {n: i for i, n in enumerate(LINEAR_NAMES)}
    phi, theta = x[:, k["phi"]], x[:, k["theta"]]
    p, q, r = x[:, k["p"]], x[:, k["q"]], x[:, k["r"]]
    qr = q * np.sin(phi) + r * np.cos(phi)
    rates = {"phi": p + qr * np.tan(theta), "theta": q * np.cos(phi) - r * np.sin(phi), "psi": qr / np.cos(theta)}
    return np.stack([rates[n] if n in rates else sd[:, _I[_LINEAR_FROM_FULL[n]]] for n in LINEAR_NAMES], axis=-1)
