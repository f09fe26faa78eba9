"""Trim and linearisation of the nonlinear helicopter (:mod:`heli_lmi_ros.model.nonlinear`), ROS-free.

Trim: straight and level flight at ground speed U (north, heading 0, no wind), or steady flight at a
body velocity (u, v, w) (:func:`trim_at_velocity`: climbing, descending, sideways); unknowns the pitch
and roll attitudes, the TPP tilts and the four commands; equations zero linear, angular and
flapping accelerations (8 x 8, ``scipy.optimize.root``). Linearisation: central differences of
:func:`heli_lmi_ros.model.nonlinear.linear_derivative` about the trim, in the linear model's state order
and units, all perturbations in one batched evaluation; :func:`hover_linear_model` is the hover one as a
design model.  :class:`TrimMap`: the trims over a grid of body velocities, interpolated (the controller's
trim-map feedforward, :mod:`heli_lmi_ros.runtime.law`).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import RegularGridInterpolator
from scipy.optimize import root
from scipy.sparse.linalg import spsolve

from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.hover import INPUT_NAMES, STATE_NAMES, HeliModel, default_model_path, load_model
from heli_lmi_ros.model.nonlinear import NonlinearHeli, from_linear_state, linear_derivative, load_physical

#: Upper advance ratio of the model's validity (Gavrilets, Mettler & Feron: validated for mu < 0.15).
MU_MAX = 0.15
#: Relative step tolerance of the trim's root finder (MINPACK hybrd ``xtol``).
TRIM_XTOL = 1e-12
#: Central-difference steps: 1e-6 in units of each state / command (m/s, rad, rad/s, full throw); the
#: truncation error h^2 f''' / 6 and the rounding error ``eps |f| / h`` then both sit near 1e-9 relative.
FD_STEP = 1e-6
_K = {n: i for i, n in enumerate(STATE_NAMES)}
_UNKNOWN_STATES = ("theta", "phi", "a", "b")
_CONTINUATION_STEP = 2.5  # m/s; hybr from the hover solution failed at -5 m/s in one step


@dataclass(frozen=True)
class Trim:
    """A trimmed flight condition.

    Attributes
    ----------
    speed : float
        Ground speed north (:func:`trim`) or the body velocity's magnitude (:func:`trim_at_velocity`), m/s;
        no wind: the airspeed.
    x : ndarray, shape (11,)
        Linear-model state ``[u v theta phi q p a b w r psi]`` at trim (body velocities, attitudes), SI.
    inputs : ndarray, shape (4,)
        Normalised commands ``[lon lat col ped]``.
    state : ndarray, shape (15,)
        The full nonlinear state at trim (position 0).
    residual : ndarray, shape (8,)
        The trim equations at the solution (m/s^2, rad/s^2, rad/s).
    jacobian_norm : float
        2-norm of the trim equations' Jacobian in the unknowns (for the residual's tolerance).
    unknowns : ndarray, shape (8,)
        The solver's ``[theta phi a b lon lat col ped]`` (a start for a neighbouring trim).
    """

    speed: float
    x: np.ndarray
    inputs: np.ndarray
    state: np.ndarray
    residual: np.ndarray
    jacobian_norm: float
    unknowns: np.ndarray


def _trim_point(speed: float, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the linear-model state and commands of the trim unknowns ``z = [theta phi a b lon lat col ped]``."""
    theta, phi = z[:2]
    x = np.zeros(11)
    x[[_K[n] for n in _UNKNOWN_STATES]] = z[:4]
    # body velocity of a ground velocity (speed, 0, 0) at heading 0: R^T [U 0 0]
    x[_K["u"]] = speed * math.cos(theta)
    x[_K["v"]] = speed * math.sin(phi) * math.sin(theta)
    x[_K["w"]] = speed * math.cos(phi) * math.sin(theta)
    return x, z[4:]


_ACCELERATIONS = [_K[n] for n in ("u", "v", "w", "p", "q", "r", "a", "b")]


def _equations(model: NonlinearHeli, speed: float, z: np.ndarray) -> np.ndarray:
    x, u = _trim_point(speed, z)
    return linear_derivative(model, x, u)[0, _ACCELERATIONS]


_VELOCITY = [_K[n] for n in ("u", "v", "w")]


def _body_point(velocity: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the linear-model state and commands of a body velocity (3,) and the trim unknowns z (8,)."""
    x = np.zeros(11)
    x[_VELOCITY] = velocity
    x[[_K[n] for n in _UNKNOWN_STATES]] = z[:4]
    return x, z[4:]


def _body_equations(model: NonlinearHeli, velocity: np.ndarray, z: np.ndarray) -> np.ndarray:
    x, u = _body_point(velocity, z)
    return linear_derivative(model, x, u)[0, _ACCELERATIONS]


def _check_range(model: NonlinearHeli, speed: float) -> None:
    """Raise ConfigError when the speed (m/s) is not finite or beyond :data:`MU_MAX`, naming both."""
    if not math.isfinite(speed):
        raise ConfigError(f"trim: speed must be a finite number of m/s, got {speed!r}")
    mu = abs(speed) / model.tip_speed
    if mu > MU_MAX:
        raise ConfigError(
            f"trim: speed {speed:g} m/s is advance ratio mu = {mu:.3f}, outside the model's range mu <= {MU_MAX} "
            f"(|speed| <= {MU_MAX * model.tip_speed:.1f} m/s at Omega R = {model.tip_speed:.1f} m/s)"
        )


def trim(model: NonlinearHeli, speed: float = 0.0, start: np.ndarray | None = None) -> Trim:
    """Trim at ground speed ``speed`` (m/s, north, level, heading 0).

    Parameters
    ----------
    model : NonlinearHeli
    speed : float
        m/s; ``|speed| / (Omega R)`` must not exceed :data:`MU_MAX`.
    start : ndarray, shape (8,), optional
        Initial ``[theta phi a b lon lat col ped]``; default: level, the closed-form hover pitches. Forward-speed
        trims start from the hover solution and continue in steps of at most 2.5 m/s.

    Raises
    ------
    ConfigError
        Speed outside the model's range (the message names it and the limit), or no convergence.
    """
    _check_range(model, speed)
    if start is None and speed != 0.0:
        steps = np.linspace(0.0, speed, max(2, math.ceil(abs(speed) / _CONTINUATION_STEP) + 1))
        z = trim(model, 0.0).unknowns
        for s in steps[1:]:
            z = _solve(model, float(s), z)
    else:
        z = _solve(model, speed, _hover_start(model) if start is None else np.asarray(start, dtype=float))
    x, u = _trim_point(speed, z)
    jac = _jacobian(model, speed, z)
    return Trim(
        speed=speed,
        x=x,
        inputs=u,
        state=from_linear_state(x),
        residual=_equations(model, speed, z),
        jacobian_norm=float(np.linalg.norm(jac, 2)),
        unknowns=z,
    )


def _hover_start(model: NonlinearHeli) -> np.ndarray:
    """Return a hover-trim start: level, the pitches of the closed-form hover rotors (data README 4.1, 4.5).

    Blade-element / momentum hover: ``theta0 = 6 C_T / (a sigma) + 3/2 lambda``, ``lambda = sqrt(C_T / 2)``.
    """
    P = model.phys

    def pitch(thrust: float, radius: float, tip: float, blades: float, chord: float, slope: float) -> float:
        ct = thrust / (P["rho"] * math.pi * radius**2 * tip**2)
        return 6.0 * ct / (slope * blades * chord / (math.pi * radius)) + 1.5 * math.sqrt(ct / 2.0)

    thrust = P["mass"] * model.g
    ct = thrust / (P["rho"] * math.pi * P["R"] ** 2 * model.tip_speed**2)
    torque = thrust * math.sqrt(ct / 2.0) * model.tip_speed * P["kappa"] / P["Omega"]
    theta0 = pitch(thrust, P["R"], model.tip_speed, P["n_blades"], P["chord"], P["lift_slope"])
    tip_tr = P["n_tr"] * P["Omega"] * P["R_tr"]
    theta_tr = pitch(torque / P["l_tr"], P["R_tr"], tip_tr, P["n_blades_tr"], P["chord_tr"], P["lift_slope_tr"])
    col = (theta0 - model.col_trim) / P["delta_col_max"]
    ped = -P["rotation"] * (theta_tr - model.ped_trim) / P["delta_ped_max"]
    return np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, col, ped])


def _solve(model: NonlinearHeli, speed: float, z0: np.ndarray) -> np.ndarray:
    return _root(lambda z: _equations(model, speed, z), z0, f"speed {speed:g} m/s")


def _root(equations: Callable[[np.ndarray], np.ndarray], z0: np.ndarray, where: str) -> np.ndarray:
    sol = root(equations, z0, method="hybr", options={"xtol": TRIM_XTOL})
    if not sol.success:
        raise ConfigError(f"trim: no trim found at {where} ({' '.join(str(sol.message).split())})")
    return sol.x


def _jacobian(model: NonlinearHeli, speed: float, z: np.ndarray) -> np.ndarray:
    return _fd_jacobian(lambda z: _equations(model, speed, z), z)


def _fd_jacobian(equations: Callable[[np.ndarray], np.ndarray], z: np.ndarray) -> np.ndarray:
    steps = np.eye(8) * FD_STEP
    cols = [(equations(z + dz) - equations(z - dz)) / (2 * FD_STEP) for dz in steps]
    return np.stack(cols, axis=1)


def _solve_body(model: NonlinearHeli, velocity: np.ndarray, z0: np.ndarray) -> np.ndarray:
    """Return the trim unknowns (8,) at the body velocity (3,), m/s, from z0 (raises as :func:`trim_at_velocity`)."""
    _check_range(model, float(np.linalg.norm(velocity)))
    return _root(lambda z: _body_equations(model, velocity, z), z0, f"body velocity {velocity.tolist()} m/s")


def trim_at_velocity(model: NonlinearHeli, velocity: np.ndarray, start: np.ndarray | None = None) -> Trim:
    """Trim in steady flight at the body velocity ``velocity`` = (u, v, w), m/s: zero rates, heading 0, no wind.

    The attitude the solver finds sets the flight path (w > 0 with a level attitude is a descent).

    Parameters
    ----------
    model : NonlinearHeli
    velocity : ndarray, shape (3,)
        Body velocity, m/s; its magnitude over ``Omega R`` must not exceed :data:`MU_MAX`.
    start : ndarray, shape (8,), optional
        Initial ``[theta phi a b lon lat col ped]`` (a neighbouring trim's :attr:`Trim.unknowns`); default: from the
        hover trim, continued along u, then v, then w in steps of at most 2.5 m/s.

    Raises
    ------
    ConfigError
        Speed outside the model's range, or no convergence (the message names the velocity).
    """
    velocity = np.asarray(velocity, dtype=float)
    if start is None:
        # from hover one axis at a time, in steps of at most 2.5 m/s: straight along the velocity hybr fails where v
        # and w are both negative (at 52 of the 274 nodes of the default trim map, and already at 0.7 m/s)
        _check_range(model, float(np.linalg.norm(velocity)))
        z, reached = trim(model, 0.0).unknowns, np.zeros(3)
        for k in np.flatnonzero(velocity):
            for s in np.linspace(0.0, velocity[k], math.ceil(abs(velocity[k]) / _CONTINUATION_STEP) + 1)[1:]:
                reached[k] = s
                z = _solve_body(model, reached.copy(), z)
    else:
        z = _solve_body(model, velocity, np.asarray(start, dtype=float))

    def equations(z: np.ndarray) -> np.ndarray:
        return _body_equations(model, velocity, z)

    x, u = _body_point(velocity, z)
    return Trim(
        speed=float(np.linalg.norm(velocity)),
        x=x,
        inputs=u,
        state=from_linear_state(x),
        residual=equations(z),
        jacobian_norm=float(np.linalg.norm(_fd_jacobian(equations, z), 2)),
        unknowns=z,
    )


def load_nonlinear(path: str | Path | None = None) -> NonlinearHeli:
    """Load the nonlinear model of a model file, with collective and pedal offsets at its hover trim.

    Zero collective and pedal commands then mean the hover trim pitches, as in the linear model
    (the packaged default when ``path`` is None).
    """
    phys, g = load_physical(default_model_path() if path is None else path)
    bare = NonlinearHeli(phys=phys, g=g)
    hover = trim(bare, 0.0)
    col, ped = (float(c) for c in hover.inputs[2:])  # Python floats: the single-state path stays off numpy scalars
    return replace(bare, col_trim=col * phys["delta_col_max"], ped_trim=-phys["rotation"] * ped * phys["delta_ped_max"])


def linearise(model: NonlinearHeli, point: Trim, step: float = FD_STEP) -> tuple[np.ndarray, np.ndarray]:
    """Compute A (11 x 11) and B (11 x 4) in the linear model's state order about a trim, by central differences.

    Returns
    -------
    A : ndarray, shape (11, 11)
        1/s and friends, as the packaged linear model.
    B : ndarray, shape (11, 4)
        Per unit normalised command.
    """
    n, m = 11, 4
    dx = np.vstack([np.eye(n) * step, -np.eye(n) * step, np.zeros((2 * m, n))])
    du = np.vstack([np.zeros((2 * n, m)), np.eye(m) * step, -np.eye(m) * step])
    d = linear_derivative(model, point.x + dx, point.inputs + du)
    A = (d[:n] - d[n : 2 * n]).T / (2 * step)
    B = (d[2 * n : 2 * n + m] - d[2 * n + m :]).T / (2 * step)
    return A, B


#: The dominant hover derivatives and the rest of the Mettler structure: name -> (matrix, row, column).
#: Xu, Yv, Mu, Lv fold in the steady flap-back (see :func:`compare_with_linear`).
DERIVATIVES: dict[str, tuple[str, str, str]] = {
    "Xu": ("A", "u", "u"),
    "Yv": ("A", "v", "v"),
    "Zw": ("A", "w", "w"),
    "Xa": ("A", "u", "a"),
    "Yb": ("A", "v", "b"),
    "Ma": ("A", "q", "a"),
    "Lb": ("A", "p", "b"),
    "Nr": ("A", "r", "r"),
    "1/tau_f": ("A", "a", "a"),
    "Zcol": ("B", "w", "col"),
    "Nped": ("B", "r", "ped"),
    "Alon/tau_f": ("B", "a", "lon"),
    "Blat/tau_f": ("B", "b", "lat"),
    "Mu": ("A", "q", "u"),
    "Lv": ("A", "p", "v"),
    "Ab/tau_f": ("A", "a", "b"),
    "Ba/tau_f": ("A", "b", "a"),
    "Zr": ("A", "w", "r"),
    "Nv": ("A", "r", "v"),
    "Np": ("A", "r", "p"),
    "Nw": ("A", "r", "w"),
    "Ncol": ("B", "r", "col"),
}
DOMINANT: tuple[str, ...] = tuple(DERIVATIVES)[:13]
_FOLDED = {"Xu": ("u", "a"), "Yv": ("v", "b"), "Mu": ("u", "a"), "Lv": ("v", "b")}  # name -> (speed, tilt)


def derivative(A: np.ndarray, B: np.ndarray, name: str) -> float:
    """Return one named derivative of (A, B) in the packaged model's convention.

    ``1/tau_f`` is ``-A[a, a]``. ``Xu``, ``Yv``, ``Mu``, ``Lv`` add the steady speed-induced flapping
    ``tau_f A[a, u]`` times the tilt's force or moment (data README 4.3 builds them so: the packaged
    flapping rows have no speed term, the nonlinear model's do).
    """
    matrix, row, col = DERIVATIVES[name]
    M = A if matrix == "A" else B
    j = (STATE_NAMES if matrix == "A" else INPUT_NAMES).index(col)
    value = M[_K[row], j]
    if name in _FOLDED:
        speed, tilt = _FOLDED[name]
        tau = -1.0 / A[_K["a"], _K["a"]]
        value += A[_K[row], _K[tilt]] * tau * A[_K[tilt], _K[speed]]
    return float(-value if name == "1/tau_f" else value)


def compare_with_linear(A: np.ndarray, B: np.ndarray, linear: HeliModel) -> dict[str, dict[str, float]]:
    """Compare every derivative of :data:`DERIVATIVES`, nonlinear vs the packaged linear model.

    Returns
    -------
    dict
        name -> ``{"nonlinear", "linear", "rel_diff"}``; ``rel_diff`` = nonlinear / linear - 1
        (None where the packaged value is 0).
    """
    out = {}
    for name in DERIVATIVES:
        nl, lin = derivative(A, B, name), derivative(linear.A, linear.B, name)
        out[name] = {"nonlinear": nl, "linear": lin, "rel_diff": nl / lin - 1.0 if lin != 0.0 else None}
    return out


#: Entries of a central-difference linearisation below this are rounding (``eps |f| / h`` with ``|f|`` ~ 10 m/s^2
#: and h = FD_STEP is 2e-9; the smallest physical coupling of the hover model is 2e-4): zero in the design model.
FD_NOISE = 1e-8


def hover_linear_model(path: str | Path | None = None) -> HeliModel:
    """Return the nonlinear model's hover linearisation (:func:`linearise`) as an 11-state design model.

    Every coupling the linearisation finds is kept (the kinematics at the trim roll, the tail rotor's side force
    and rolling moment, the speed-induced flapping), only the central differences' rounding
    (:data:`FD_NOISE`) is zeroed; states and commands are the deviations from the hover trim, as the plant's.
    ``params`` is empty: the model has no Mettler derivatives to scale (no uncertainty set is built on it).
    """
    heli = load_nonlinear(path)
    A, B = linearise(heli, trim(heli, 0.0))
    A[np.abs(A) < FD_NOISE] = 0.0
    B[np.abs(B) < FD_NOISE] = 0.0
    name = load_model(path).name
    return HeliModel(name=f"{name}, nonlinear hover linearisation", A=A, B=B, params={}, g=heli.g)


#: Body velocities a trim map covers, in its axes' order.
MAP_AXES: tuple[str, ...] = ("u", "v", "w")
#: Grid spacing of a trim map, m/s, and its fewest points on an axis (the cubic spline's four; odd, to hold 0).
MAP_SPACING, MAP_MIN_POINTS = 2.0, 5


@dataclass(frozen=True)
class TrimMap:
    """Trims of the nonlinear model over a grid of body velocities, as offsets from its hover trim.

    Interpolated by tensor-product cubic splines (:class:`scipy.interpolate.RegularGridInterpolator`, ``cubic``):
    near hover the trims curve (translational lift), which trilinear interpolation on the default 2 m/s grid gets
    wrong by up to 7.5e-3 of a full throw on the collective within 1 m/s of hover, the spline by 1.5e-4; at the
    cells' centres the spline by 3.8e-3 at most (pedal), trilinear by 1.4e-2 (``benchmarks/bench_trim_map.py``).

    Attributes
    ----------
    axes : tuple of 3 ndarrays
        The grid of body u, v, w, m/s, each increasing, with at least 4 points (the cubic spline's; :func:`map_axes`
        gives :data:`MAP_MIN_POINTS`) or one (that velocity is not scheduled: held at the map's value there).
    x : ndarray, shape (n_u, n_v, n_w, 11)
        Trim state minus the hover trim's, the linear model's order and units.
    inputs : ndarray, shape (n_u, n_v, n_w, 4)
        Trim commands minus the hover trim's, normalised.
    """

    axes: tuple[np.ndarray, np.ndarray, np.ndarray]
    x: np.ndarray
    inputs: np.ndarray

    def __post_init__(self) -> None:
        if any(1 < ax.size < 4 for ax in self.axes):
            raise ValueError(f"a trim map's axes need 1 or at least 4 points, got {[ax.size for ax in self.axes]}")
        active = tuple(k for k, ax in enumerate(self.axes) if ax.size > 1)
        values = np.concatenate([self.x, self.inputs], axis=-1)
        values = values.reshape(*(self.axes[k].size for k in active), values.shape[-1])
        # the spline's coefficients by a direct sparse solve: scipy's default is an iterative one, to about 1e-9
        grid = [self.axes[k] for k in active]
        spline = RegularGridInterpolator(grid, values, method="cubic", solver=spsolve) if active else None
        object.__setattr__(self, "_active", active)
        object.__setattr__(self, "_spline", spline)

    def at(self, velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Interpolate the map at body velocities (N, 3), m/s, each held at the grid's edges.

        Returns
        -------
        x : ndarray, shape (N, 11)
        inputs : ndarray, shape (N, 4)
        """
        velocity = np.atleast_2d(velocity)
        n = self.x.shape[-1]
        if self._spline is None:
            node = np.concatenate([self.x, self.inputs], axis=-1).reshape(-1)  # the one node: held everywhere
            values = np.broadcast_to(node, (len(velocity), node.size))
        else:
            points = np.column_stack([np.clip(velocity[:, k], self.axes[k][0], self.axes[k][-1]) for k in self._active])
            values = self._spline(points)
        return values[:, :n], values[:, n:]


def map_axes(bounds: Sequence[float], spacing: float = MAP_SPACING) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the grid of a trim map: per axis of :data:`MAP_AXES`, -b to b, 0 on it, spacing at most ``spacing``.

    At least :data:`MAP_MIN_POINTS` points; a bound of 0 gives the single point 0 (the velocity not scheduled).
    """
    out = []
    for b in bounds:
        half = max(MAP_MIN_POINTS // 2, math.ceil(b / spacing)) if b > 0.0 else 0
        out.append(np.linspace(-b, b, 2 * half + 1))
    return tuple(out)


def build_trim_map(model: NonlinearHeli, axes: tuple[np.ndarray, np.ndarray, np.ndarray]) -> TrimMap:
    """Trim at every grid point of ``axes`` (:func:`trim_at_velocity`), each from its nearest solved neighbour.

    Raises
    ------
    ConfigError
        A grid point outside the model's range or without a trim (the message names it).
    """
    hover = trim(model, 0.0)  # the plant's operating point: at zero velocity the two trims are the same problem
    shape = tuple(ax.size for ax in axes)
    points = np.array(list(itertools.product(*(range(n) for n in shape))))
    velocities = np.stack([axes[k][points[:, k]] for k in range(3)], axis=1)
    order = np.argsort(np.linalg.norm(velocities, axis=1), kind="stable")  # out from hover
    solved: list[int] = []
    unknowns = np.zeros((len(points), 8))
    x, inputs = np.zeros((*shape, 11)), np.zeros((*shape, 4))
    for i in order:
        if solved:  # continuation: start from the nearest trim already found
            j = solved[int(np.argmin(np.linalg.norm(velocities[solved] - velocities[i], axis=1)))]
            start = unknowns[j]
        else:
            start = hover.unknowns
        unknowns[i] = _solve_body(model, velocities[i], start) if velocities[i].any() else hover.unknowns
        solved.append(i)
        xi, ui = _body_point(velocities[i], unknowns[i])
        x[tuple(points[i])] = xi - hover.x
        inputs[tuple(points[i])] = ui - hover.inputs
    return TrimMap(tuple(np.asarray(ax, dtype=float) for ax in axes), x, inputs)


def trim_map_from_params(params: Mapping[str, Any]) -> TrimMap | None:
    """Return the trim map ``trim_feedforward`` asks for (None: off), over ``trim_map_bounds`` of the model file.

    Raises
    ------
    ConfigError
        The grid's corner beyond the model's range, or a grid point without a trim (the message names
        ``trim_map_bounds``).
    """
    if not params["trim_feedforward"]:
        return None
    bounds = params["trim_map_bounds"]
    model = load_nonlinear(params["model_file"] or None)
    try:
        _check_range(model, math.hypot(*bounds))  # the grid's farthest corner, before its trims are solved
        return build_trim_map(model, map_axes(bounds))
    except ConfigError as exc:
        raise ConfigError(f"'trim_map_bounds' {list(bounds)} m/s: {exc}") from None


def design_model_from_params(params: Mapping[str, Any]) -> HeliModel:
    """Return the linear model ``design_model`` names: the model file's (packaged) or its hover linearisation."""
    path = params["model_file"] or None
    return load_model(path) if params["design_model"] == "packaged" else hover_linear_model(path)
