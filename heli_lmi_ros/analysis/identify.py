"""Identify the model file's derivatives from a recorded flight: output error or filter error, in closed loop.

Data.  Only ``odom`` and ``cmd`` are used (flapping is rarely measured), with their receive times; the
clock's origin and the odometry rate are free.  Time convention (how the package records): a command
stamped ``t_k`` was computed from the odometry stamped ``t_k`` and is held until the next command; it
reaches the rotor ``delay`` later (servo lag and transport delay lumped into one input delay).  The
commands are put on a uniform grid of their median period ``h`` (zero-order hold); the odometry at a
grid instant is interpolated linearly (faster odometry is sampled, not averaged).

Model.  The full 11-state model of the file (:func:`heli_lmi_ros.model.hover.build_matrices`), in series with
the vehicle's servos when they are given (:meth:`heli_lmi_ros.model.actuators.ActuatorModel.plant`), discretised
exactly for a piecewise-constant input delayed by ``delay = (d + f) h`` (``0 <= f < 1``)::

    x_{k+1} = Phi x_k + Gamma_a u_{k-d-1} + Gamma_b u_{k-d},
    Gamma_a = e^{A (1-f) h} int_0^{f h} e^{A s} ds B,   Gamma_b = int_0^{(1-f) h} e^{A s} ds B.

Output error on segments.  The record is cut into segments of ``segment`` s, each simulated from the
commands alone.  Each segment's initial state (flapping and servo states included, none of them measured)
is profiled out: for given parameters it is the linear least-squares fit of that segment, since the output
is ``C Phi^j x_0`` plus the forced response (variable projection).  Starting from the measured state
instead would bias the fit: an attitude error of 2 mrad alone drifts u by 0.1 m/s in 6 s.  Segments keep
an airframe that candidate parameters make unstable from diverging, while each lasts long enough for the
slow derivatives (Xu, Yv, Zw, Nr) to act.  Residuals are the nine measured channels (u v w p q r phi
theta psi) at every instant, weighted by one over each channel's residual RMS (two passes: the first
weights by the channel's spread).  In closed loop this is consistent when the odometry noise is white:
the prediction depends on the commands, i.e. on past noise only.

Rigid body (``rigid_body=True``, ``heli-lmi identify --rigid-body``).  The package's linear plant is level at
trim and linear in its kinematics; a vehicle (and the nonlinear plant) is neither, and its odometry carries
the real pose.  Then the trim attitude :data:`TRIM_ATTITUDE` is estimated with the derivatives, the
kinematics and gravity are linearised about it (:func:`attitude_terms`), the rest of the rigid-body
equations enters as a known input computed from the measurements (:func:`kinematic_input`), and the pedal's
side force and roll can be tied to Nped by the tail rotor's geometry (:func:`tail_rotor_ratios`).

Filter error (``method="filter_error"``, ``heli-lmi identify --method filter_error``).  For a flight in
turbulence, whose gusts are process noise that output error does not model: after output error's first
pass, the residuals are the innovations of a steady-state Kalman filter of the model (:class:`FilterError`),
with random-walk gust and angular-acceleration states whose intensities are fitted with the derivatives
(and, with the tail rotor's geometry, its share of Nr, :data:`TAIL_RATE`: the yaw rate's side force and roll),
and the measurement noise from the data (second differences, then the innovations: the relaxation step).

Only :data:`FITTED` and the delay (and the trim attitude) are estimated; the other derivatives keep the prior
file's values.
Cramér–Rao standard errors come from the Jacobian at the optimum and the residual variance,
``cov = s^2 (J^T J)^-1``; with coloured residuals (model error) they are optimistic.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.linalg import expm, solve_discrete_are
from scipy.optimize import least_squares

from heli_lmi_ros import topics
from heli_lmi_ros.bag.messages import MessageError, odometry_to_state, vector_from_msg
from heli_lmi_ros.bag.recording import BagError, read_bag
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import (
    INPUT_NAMES,
    PARAMETER_KEYS,
    STATE_NAMES,
    HeliModel,
    build_matrices,
    default_model_path,
    load_model,
    parse_model,
)
from heli_lmi_ros.model.nonlinear import load_physical
from heli_lmi_ros.model.trim import derivative
from heli_lmi_ros.model.uncertainty import DEFAULT_GROUPS, parse_groups, uncertainty_set
from heli_lmi_ros.paths import config_file, write_new_file
from heli_lmi_ros.settings import RosYamlDumper, RosYamlLoader, validate

#: Derivatives estimated (every other key keeps the prior's value): the rotor-body coupling, damping,
#: control and the couplings large enough to show in the response.  Xa = -g and Yb = g are thrust = weight.
FITTED: tuple[str, ...] = (
    "Xu",
    "Yv",
    "Lv",
    "Mu",
    "Lb",
    "Ma",
    "tau_f",
    "Ab",
    "Ba",
    "Alon",
    "Blat",
    "Zw",
    "Zcol",
    "Nv",
    "Nw",
    "Nr",
    "Ncol",
    "Nped",
)
#: The hover trim attitude (rad) the odometry's attitude is about: a vehicle's odometry (and the nonlinear
#: plant's) carries the real pose, whose hover roll is a few degrees (the tail rotor's side force).  The
#: model's attitude is the deviation from it, and its kinematics and gravity are linearised about it
#: (:func:`attitude_terms`): at the nonlinear helicopter's 4.8 degree trim roll a yaw rate pitches the
#: body by ``-sin(phi0) r``, and ignoring that made Xu 270 % high on the linearisation's own linear plant.
TRIM_ATTITUDE: tuple[str, ...] = ("phi0", "theta0")
#: The issue's dominant parameters (the truth tests' subject).
DOMINANT: tuple[str, ...] = ("Xu", "Yv", "Zw", "Lb", "Ma", "Nr", "tau_f", "Alon", "Blat", "Zcol", "Nped")
MEASURED: tuple[str, ...] = ("u", "v", "w", "p", "q", "r", "phi", "theta", "psi")
_MEAS = np.array([STATE_NAMES.index(s) for s in MEASURED])
_ATT = np.array([MEASURED.index("phi"), MEASURED.index("theta")])  # the channels TRIM_ATTITUDE offsets
_S = {name: i for i, name in enumerate(STATE_NAMES)}
_PED = INPUT_NAMES.index("ped")
_VEL = np.array([_S[c] for c in ("u", "v", "w")])  # the velocity columns the gusts enter by
#: A bag shorter than this (s of overlapping odom and cmd) is refused.
MIN_DURATION = 20.0
#: Largest delay searched, s.
MAX_DELAY = 0.2
#: The derivatives any excitation must pin down (the short-term responses to each control): a bag is
#: refused when one's relative Cramér–Rao error after the first pass exceeds :data:`MAX_RELATIVE_ERROR`.
#: The speed derivatives are left out: model-structure error inflates their errors (26 % for Xu on the
#: nonlinear plant's bag) while the flight is still well excited; their errors are reported instead.
REQUIRED: tuple[str, ...] = ("Lb", "Ma", "tau_f", "Alon", "Blat", "Zcol", "Nped")
MAX_RELATIVE_ERROR = 0.1
#: A bag is also refused when, after the first pass, the model explains less than this share (VAF, %) of
#: an angular rate: its response is noise.  Hover under noise alone: 3-27 %, and small standard errors
#: all the same (the closed loop's noise excites it, and the fit explains that noise with nonsense:
#: Xu 17 times the true value); excited flights: above 97 % on the linear plant and on the nonlinear one.
MIN_VAF = 50.0
RATES = ("p", "q", "r")
#: Iterations of the first pass (equal weights): enough to reach the noise level from a prior 15 % off;
#: the second pass goes on to convergence.
PASS1_ITERATIONS = 15
#: Standard errors per relative bound written by default (``heli-lmi identify --bounds-sigma``).
BOUNDS_SIGMA = 3.0
#: The packaged parameters file of ``design: robust`` that an identified set's parameters start from.
ROBUST_CONFIG = "heli_lmi_robust.yaml"
#: Methods of :func:`identify`: the residuals are the output error of each segment's simulation
#: (:class:`OutputError`), or a Kalman filter's innovations (:class:`FilterError`), which also model the
#: gusts as process noise.
METHODS: tuple[str, ...] = ("output_error", "filter_error")
#: The filter-error method's process-noise parameters, fitted with the derivatives: natural logs of the
#: intensities of its random walks, the gusts (u, v, w of the air in body axes, (m/s)^2/s) and the angular
#: accelerations on p, q, r ((rad/s^2)^2/s).
PROCESS_NOISE: tuple[str, ...] = ("ln_q_u", "ln_q_v", "ln_q_w", "ln_q_p", "ln_q_q", "ln_q_r")
#: The rates whose accelerations the last three drive: the moments the gusts give beyond the model's
#: velocity columns (a rotor's torque and flapping change with the square of the airspeed, for one).
_MOMENT = np.array([STATE_NAMES.index(c) for c in ("p", "q", "r")])
#: The filter-error method's share of Nr that is the tail rotor's (rad/s^2 per rad/s), fitted with the derivatives
#: when the tail rotor's geometry is given: a yaw rate changes the tail rotor's thrust as the pedal does, so it
#: also gives the side force and roll of :func:`tail_rotor_ratios` (``A[v, r]``, ``A[p, r]``, not Mettler keys).
#: Left out, the filter's side gust explains them, and through Nv's gust-to-yaw coupling it biased Nr
#: (13 % low on the nonlinear helicopter at W20 = 1 m/s; 0.8 % with it).  Its start is the first pass's Nr.
TAIL_RATE = "Nr_tail"
#: Their start: a gust random walk of 1e-4 (m/s)^2/s drifts 0.1 m/s in 100 s.
LN_Q0 = math.log(1e-4)
#: Process noise (variance per step) on every state of the filter, so that the Riccati equation is regular.
_Q_FLOOR = 1e-12
#: Relaxation steps of the filter-error method (fit, then the measurement noise from the innovations).
RELAXATIONS = 2
#: Relative change of the filter-error cost at which its fit stops.  The cost is about the number of
#: residuals (each channel weighted by its innovations' RMS), 2e4-8e4 for 20-90 s, so this stops once
#: it moves by under 0.1: a tenth of what one standard error of one parameter moves it by.
FE_FTOL = 1e-6
EXCITATION_TOPIC = "excitation"  # relative name (heli_lmi_ros.analysis.excitation_flight.EXCITATION)
NS = 1_000_000_000


@dataclass(frozen=True)
class FlightData:
    """Commands and odometry on one uniform grid.

    Attributes
    ----------
    h : float
        Grid step (the median command period), s.
    u : ndarray, shape (k, 4)
        Command held over ``[t_j, t_j + h)``.
    y : ndarray, shape (k, 9)
        Odometry at ``t_j`` (:data:`MEASURED` order; psi unwrapped).
    start : float
        Clock time of ``t_0``, s.
    odom_rate : float
        Median odometry rate, Hz.
    excitation_peak : float or None
        Largest ``|excitation|`` recorded, or None when the bag has no excitation topic.
    """

    h: float
    u: np.ndarray
    y: np.ndarray
    start: float
    odom_rate: float
    excitation_peak: float | None

    @property
    def duration(self) -> float:
        """Length of the grid, s."""
        return self.h * (self.u.shape[0] - 1)


def load_flight(bag: str | Path, namespace: str = topics.DEFAULT_NAMESPACE) -> FlightData:
    """Read odom, cmd (and excitation, if recorded) of vehicle ``namespace`` onto the command grid.

    Raises
    ------
    BagError
        Unreadable, a topic missing, fewer than two valid messages of either, or no overlap.
    """
    odom_t, cmd_t = topics.ODOM.name_in(namespace), topics.CMD.name_in(namespace)
    exc_t = topics.qualify(EXCITATION_TOPIC, namespace)
    data = read_bag(bag, [odom_t, cmd_t], optional=[exc_t])
    to, yo, tc, uc = [], [], [], []
    for t_ns, msg in data[odom_t]:
        try:
            x, _ = odometry_to_state(msg)
        except MessageError:
            continue  # a malformed sample is skipped, as the controller drops it
        to.append(t_ns)
        yo.append(x[_MEAS])
    for t_ns, msg in data[cmd_t]:
        try:
            uc.append(vector_from_msg(msg, "cmd", INPUT_NAMES))
        except MessageError:
            continue
        tc.append(t_ns)
    if len(to) < 2 or len(tc) < 2:
        raise BagError(f"{bag}: needs at least two valid odom and cmd messages, got {len(to)} and {len(tc)}")
    to_a, tc_a = np.asarray(to, dtype=np.int64), np.asarray(tc, dtype=np.int64)
    origin = int(min(to_a[0], tc_a[0]))
    ts_o, ts_c = (to_a - origin) / NS, (tc_a - origin) / NS
    yo_a = np.asarray(yo)
    yo_a[:, MEASURED.index("psi")] = np.unwrap(yo_a[:, MEASURED.index("psi")])
    h = float(np.median(np.diff(ts_c)))
    first, last = max(ts_c[0], ts_o[0]), min(ts_c[-1], ts_o[-1])
    if not h > 0.0 or last <= first:
        raise BagError(f"{bag}: odom and cmd do not overlap in time")
    grid = first + h * np.arange(math.floor((last - first) / h + 1e-9) + 1)
    held = np.searchsorted(ts_c, grid + 1e-9 * h, side="right") - 1  # the newest command at each instant
    u = np.asarray(uc)[np.maximum(held, 0)]
    # samples, not averages: any average of faster odometry would also filter the response (1 - cos(w h / 2)
    # biases tau_f by several standard errors) unless the prediction were filtered alike
    y = np.column_stack([np.interp(grid, ts_o, yo_a[:, j]) for j in range(len(MEASURED))])
    exc = data.get(exc_t)
    peak = None
    if exc is not None:
        peak = max((float(np.abs(np.asarray(m.data)).max(initial=0.0)) for _, m in exc), default=0.0)
    return FlightData(h, u, y, (origin / NS) + grid[0], float(1.0 / np.median(np.diff(ts_o))), peak)


def tail_rotor_ratios(model_file: str | Path | None = None) -> tuple[float, float] | None:
    """Return the pedal's side force and rolling moment per unit of its yaw moment, from a model file's geometry.

    The tail rotor's thrust ``T`` (along body y, ``l_tr`` aft of and ``h_tr`` above the centre of mass) gives
    ``v' = T / m``, ``p' = h_tr T / Ixx`` and ``r' = -l_tr T / Izz``, so a pedal command whose yaw
    acceleration is ``Nped`` also gives ``Yped = -Izz / (m l_tr) Nped`` (m/s^2) and
    ``Lped = -Izz h_tr / (Ixx l_tr) Nped`` (rad/s^2).  The Mettler keys have no place for them; left out, a
    pedal sweep's side force is explained with Yv and Lv (on the nonlinear helicopter's own linearisation
    Yv came out 32 % and Lv 40 % low; with them 5 % and 2 %).

    Returns
    -------
    (float, float) or None
        ``(Yped / Nped, Lped / Nped)``, dimensionless and 1/m; None when the file (packaged when None) has no
        ``physical`` section (then the pedal has no side force, as in the Mettler structure).

    Raises
    ------
    ConfigError
        The file has a ``physical`` section the nonlinear model cannot read (:func:`load_physical`).
    """
    source = Path(model_file) if model_file is not None else default_model_path()
    doc = yaml.safe_load(source.read_text(encoding="utf-8"))
    if not isinstance(doc, dict) or "physical" not in doc:
        return None
    P, _ = load_physical(source)
    return -P["Izz"] / (P["mass"] * P["l_tr"]), -P["Izz"] * P["h_tr"] / (P["Ixx"] * P["l_tr"])


def linearisation_reference(A: np.ndarray, B: np.ndarray) -> dict[str, float]:
    """Return the :data:`DOMINANT` Mettler keys of a rigid body's linearisation (A (11, 11), B (11, 4)).

    The packaged model's reduction (:func:`heli_lmi_ros.model.trim.derivative`): the steady speed-induced
    flapping folded into Xu and Yv; tau_f, Alon and Blat from the flapping rows' ``1/tau_f``, ``Alon/tau_f``
    and ``Blat/tau_f``.  What identify on the nonlinear helicopter's flights is compared with.
    """
    ref = {k: derivative(A, B, k) for k in DOMINANT if k not in ("tau_f", "Alon", "Blat")}
    ref["tau_f"] = 1.0 / derivative(A, B, "1/tau_f")
    ref["Alon"] = derivative(A, B, "Alon/tau_f") * ref["tau_f"]
    ref["Blat"] = derivative(A, B, "Blat/tau_f") * ref["tau_f"]
    return ref


def attitude_terms(A: np.ndarray, phi0: float, theta0: float, g: float) -> np.ndarray:
    """Return A (11, 11) with its kinematic and gravity terms linearised about the trim attitude (phi0, theta0).

    At hover (no trim velocity or rate) the Euler kinematics ``theta' = q cos(phi) - r sin(phi)``,
    ``phi' = p + (q sin(phi) + r cos(phi)) tan(theta)``, ``psi' = (q sin(phi) + r cos(phi)) / cos(theta)`` and
    the body-axis gravity ``g (-sin(theta), sin(phi) cos(theta), cos(phi) cos(theta))`` give these entries
    exactly; the Mettler structure's ``1`` and ``+-g`` are their values at a level trim.  Angles in rad.
    """
    A = A.copy()
    sp, cp, st, ct = math.sin(phi0), math.cos(phi0), math.sin(theta0), math.cos(theta0)
    k = _S
    A[k["theta"], [k["q"], k["r"]]] = [cp, -sp]
    A[k["phi"], [k["p"], k["q"], k["r"]]] = [1.0, sp * st / ct, cp * st / ct]
    A[k["psi"], [k["q"], k["r"]]] = [sp / ct, cp / ct]
    A[[k["u"], k["v"], k["w"]], k["theta"]] = [-g * ct, -g * sp * st, -g * cp * st]
    A[[k["u"], k["v"], k["w"]], k["phi"]] = [0.0, g * cp * ct, -g * sp * ct]
    return A


def kinematic_input(y: np.ndarray, phi0: float, theta0: float, g: float) -> np.ndarray:
    """Return the rigid-body kinematics and gravity that :func:`attitude_terms` leaves out, from measurements.

    The model's velocity and attitude rows are linear about a hover trim (no velocity or rate).  The rest of
    the rigid-body equations, ``-omega x V``, gravity ``g (-sin(theta), sin(phi) cos(theta), cos(phi) cos(theta))``
    and the Euler kinematics beyond their linearisation, is known exactly: it is computed here from the
    measured states and enters the model as a known input (the speed derivatives need it: a yaw sweep at
    1 rad/s turns 0.8 m/s of u into 0.8 m/s^2 of v through ``-r u``).

    Parameters
    ----------
    y : ndarray, shape (k, 9)
        Measured channels (:data:`MEASURED` order; m/s, rad/s, rad, the attitude with the trim in it).
    phi0, theta0 : float
        Trim attitude, rad.
    g : float
        m/s^2.

    Returns
    -------
    ndarray, shape (k, 11)
        Rate of each model state (:data:`STATE_NAMES` order) not in the linear model: m/s^2, rad/s.
    """
    u, v, w, p, q, r, phi, theta = (y[:, MEASURED.index(c)] for c in MEASURED[:8])
    dphi, dth = phi - phi0, theta - theta0
    sp, cp, st, ct = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    sp0, cp0, st0, ct0 = math.sin(phi0), math.cos(phi0), math.sin(theta0), math.cos(theta0)
    out = np.zeros((y.shape[0], len(STATE_NAMES)))
    k = _S
    out[:, k["u"]] = r * v - q * w - g * (st - st0) + g * ct0 * dth
    out[:, k["v"]] = p * w - r * u + g * (sp * ct - sp0 * ct0) - g * (cp0 * ct0 * dphi - sp0 * st0 * dth)
    out[:, k["w"]] = q * u - p * v + g * (cp * ct - cp0 * ct0) + g * (sp0 * ct0 * dphi + cp0 * st0 * dth)
    out[:, k["theta"]] = q * cp - r * sp - (cp0 * q - sp0 * r)
    out[:, k["phi"]] = (q * sp + r * cp) * st / ct - (sp0 * q + cp0 * r) * st0 / ct0
    out[:, k["psi"]] = (q * sp + r * cp) / ct - (sp0 * q + cp0 * r) / ct0
    return out


def discretise(A: np.ndarray, B: np.ndarray, h: float, f: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Phi, Gamma_a, Gamma_b)`` of a step h whose input switches from u_{k-d-1} to u_{k-d} at ``f h``."""
    n, m = B.shape

    def piece(tau: float) -> tuple[np.ndarray, np.ndarray]:
        M = np.zeros((n + m, n + m))
        M[:n, :n], M[:n, n:] = A * tau, B * tau
        E = expm(M)
        return E[:n, :n], E[:n, n:]

    P1, G1 = piece((1.0 - f) * h)
    Pf, Gf = piece(f * h)
    return P1 @ Pf, P1 @ Gf, G1


@dataclass(frozen=True)
class Discrete:
    """A model discretised on the grid for a delay of ``(d + f) h`` (:func:`discretise`).

    Attributes
    ----------
    Phi : ndarray, shape (n, n)
    Ga, Gb : ndarray, shape (n, 4)
        Input matrices of the commands ``u_{j-d-1}`` and ``u_{j-d}`` over step j.
    offset : ndarray, shape (9,)
        Added to the model's measured channels (the trim attitude; zero on the linear plant).
    d : int
        Whole grid steps of the delay.
    Ge : ndarray, shape (n, 11), optional
        Input matrix of the known kinematic input (rigid body only).
    kin : ndarray, shape (k - 1, 11), optional
        That input over each step, from the measurements (:func:`kinematic_input`).
    """

    Phi: np.ndarray
    Ga: np.ndarray
    Gb: np.ndarray
    offset: np.ndarray
    d: int
    Ge: np.ndarray | None = None
    kin: np.ndarray | None = None

    def forced(self, u: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """Return the input term of the steps ``steps`` (any shape, each >= d + 1) of commands ``u`` (k, 4).

        Shape ``(*steps.shape, n)``.
        """
        held = steps - self.d
        out = u[held - 1] @ self.Ga.T + u[held] @ self.Gb.T
        if self.Ge is not None:
            out = out + self.kin[steps] @ self.Ge.T
        return out


class OutputError:
    """The segmented output-error problem of one flight.

    Parameters
    ----------
    data : FlightData
    prior : HeliModel
        Values of the derivatives not fitted, and the starting point.
    segment : float
        Segment length, s.
    servos : ActuatorModel, optional
        Known servo dynamics between the delayed command and the rotor (None: none); their delays are
        not used (the delay is the fitted one).
    rigid_body : bool
        The flight is a rigid body's (a vehicle's, the nonlinear plant's), not the linear model's: the trim
        attitude (:data:`TRIM_ATTITUDE`) is estimated too and the kinematics and gravity are exact
        (:func:`attitude_terms`, :func:`kinematic_input`).
    tail_rotor : (float, float), optional
        The pedal's side force and rolling moment per unit yaw moment (:func:`tail_rotor_ratios`; None: none).
    """

    def __init__(
        self,
        data: FlightData,
        prior: HeliModel,
        segment: float = 10.0,
        servos: ActuatorModel | None = None,
        rigid_body: bool = False,
        tail_rotor: tuple[float, float] | None = None,
    ) -> None:
        self.data, self.prior = data, prior
        self.rigid_body, self.tail_rotor = rigid_body, tail_rotor
        #: What the parameter vector holds besides the delay, in order.
        self.names: tuple[str, ...] = (*FITTED, *TRIM_ATTITUDE) if rigid_body else FITTED
        self.servos = ActuatorModel.ideal(len(INPUT_NAMES)) if servos is None else servos
        self.n_states = len(STATE_NAMES) + 2 * self.servos.servo_channels.size  # profiled per segment
        h = data.h
        self.N = max(2, round(segment / h))
        self.d_max = math.floor(MAX_DELAY / h)
        k = data.u.shape[0]
        self.starts = np.arange(self.d_max + 1, k - self.N, self.N)  # every delayed command index >= 0
        if self.starts.size == 0:
            raise BagError(f"too short to identify: {data.duration:.1f} s holds no {segment:g} s segment")
        # y at every segment instant (S, N+1, 9)
        self.idx = self.starts[:, None] + np.arange(self.N + 1)[None]
        self.y_seg = data.y[self.idx]
        self.weights = 1.0 / np.maximum(self.y_seg.reshape(-1, len(MEASURED)).std(axis=0), 1e-12)
        self.evaluations = 0
        self._kin_trim: tuple[float, float] | None = None
        self._kin = np.zeros((0, len(STATE_NAMES)))

    def discrete(
        self, values: np.ndarray, delay: float, gusts: bool = False, tail_rate: float | None = None
    ) -> Discrete:
        """Return the model of ``values`` (:attr:`names` order first) and ``delay`` (s), discretised on the grid.

        With ``gusts``, six random-walk disturbance states follow the model's (:data:`PROCESS_NOISE`): the gusts
        (u, v, w of the air, m/s, body axes), which enter through the model's own velocity columns,
        ``x' = A (x - [g; 0]) + ...`` (the aerodynamics act on the air-relative velocity; the kinematic input
        stays on the ground-relative one), and angular accelerations on p, q and r (rad/s^2).  ``tail_rate``
        (:data:`TAIL_RATE`, rad/s^2 per rad/s; needs :attr:`tail_rotor`): the yaw rate's side force and roll,
        ``A[[v, p], r] = tail_rotor * tail_rate``.
        """
        params = dict(self.prior.params)
        params.update(zip(FITTED, map(float, values[: len(FITTED)]), strict=True))
        A, B = build_matrices(params, self.prior.g)
        offset = np.zeros(len(MEASURED))
        phi0 = theta0 = 0.0
        if self.rigid_body:
            phi0, theta0 = map(float, values[len(FITTED) : len(FITTED) + len(TRIM_ATTITUDE)])
            A = attitude_terms(A, phi0, theta0, self.prior.g)
            offset[_ATT] = phi0, theta0
        if self.tail_rotor is not None:
            B[[_S["v"], _S["p"]], _PED] = np.multiply(self.tail_rotor, params["Nped"])
        if tail_rate is not None:
            A[[_S["v"], _S["p"]], _S["r"]] = np.multiply(self.tail_rotor, tail_rate)  # zero in the Mettler keys
        A, B = self.servos.plant(A, B)  # [airframe; servo states]
        if gusts:
            n, extra = A.shape[0], len(PROCESS_NOISE)
            E = np.zeros((n, _MOMENT.size))
            E[_MOMENT, np.arange(_MOMENT.size)] = 1.0
            A = np.block([[A, -A[:, _VEL], E], [np.zeros((extra, n + extra))]])
            B = np.vstack([B, np.zeros((extra, B.shape[1]))])
        h = self.data.h
        d = min(math.floor(delay / h + 1e-12), self.d_max)
        f = min(max(delay / h - d, 0.0), 1.0)
        if self.rigid_body:  # the known kinematic input drives the airframe rows, undelayed (over the whole step)
            m = B.shape[1]
            Phi, Ga, Gb = discretise(A, np.hstack([B, np.eye(A.shape[0], len(STATE_NAMES))]), h, f)
            Ge, Ga, Gb = Ga[:, m:] + Gb[:, m:], Ga[:, :m], Gb[:, :m]
            return Discrete(Phi, Ga, Gb, offset, d, Ge, self.kinematics(phi0, theta0))
        Phi, Ga, Gb = discretise(A, B, h, f)
        return Discrete(Phi, Ga, Gb, offset, d)

    def kinematics(self, phi0: float, theta0: float) -> np.ndarray:
        """Return the known kinematic input (k - 1, 11) over each step about the trim attitude (phi0, theta0), rad.

        It is the mean of :func:`kinematic_input` at the step's ends (trapezoidal).  The last trim's is kept:
        a finite-difference Jacobian moves the trim in two of its columns only.
        """
        if self._kin_trim != (phi0, theta0):
            kin = kinematic_input(self.data.y, phi0, theta0, self.prior.g)
            self._kin, self._kin_trim = 0.5 * (kin[:-1] + kin[1:]), (phi0, theta0)
        return self._kin

    def simulate(self, values: np.ndarray, delay: float) -> np.ndarray:
        """Predicted measured channels (S, N+1, 9) for ``values`` (:attr:`names` order) and ``delay`` (s).

        Each segment starts from the state that fits it best for these parameters (see the module text).
        """
        self.evaluations += 1
        sys = self.discrete(values, delay)
        Phi, offset = sys.Phi, sys.offset
        forced_in = sys.forced(self.data.u, self.idx[:, :-1])  # >= 1: the first segment starts after the longest delay
        S, n = self.starts.size, Phi.shape[0]
        # rows 0..S-1: each segment's forced response; rows S..S+n-1 start at I and become (Phi^j)^T, whose
        # measured columns are (C Phi^j)^T: one product per step gives both
        z = np.vstack([np.zeros((S, n)), np.eye(n)])
        drive = np.zeros((S + n, self.N, n))
        drive[:S] = forced_in
        traj = np.empty((self.N + 1, S + n, len(MEASURED)))
        traj[0] = z[:, _MEAS]
        PhiT = Phi.T
        for i in range(self.N):
            z = z @ PhiT + drive[:, i]
            traj[i + 1] = z[:, _MEAS]
        forced = traj[:, :S].transpose(1, 0, 2)  # (S, N+1, 9)
        O = traj[:, S:].transpose(0, 2, 1)  # (N+1, 9, n): C Phi^j
        w = self.weights
        Ow = O * w[None, :, None]
        G = np.einsum("jcn,jcm->nm", Ow, Ow)
        b = np.einsum("jcn,sjc->ns", Ow, (self.y_seg - offset - forced) * w)
        scale = 1.0 / np.sqrt(np.diag(G))  # Jacobi scaling: the flapping columns are small
        x0 = scale[:, None] * np.linalg.lstsq(G * np.outer(scale, scale), scale[:, None] * b, rcond=None)[0]  # (n, S)
        return offset + forced + np.einsum("jcn,ns->sjc", O, x0)

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        """Weighted residuals of ``theta = [values..., delay]``, flattened."""
        pred = self.simulate(theta[:-1], theta[-1])
        return ((pred - self.y_seg) * self.weights).ravel()

    def channel_fit(self, theta: np.ndarray) -> dict[str, dict[str, float]]:
        """VAF (%) and normalised RMS (RMS error / RMS of the measurement about its mean) per channel."""
        pred = self.simulate(theta[:-1], theta[-1]).reshape(-1, len(MEASURED))
        meas = self.y_seg.reshape(-1, len(MEASURED))
        err = meas - pred
        out = {}
        for c, name in enumerate(MEASURED):
            spread = float(meas[:, c].std())
            out[name] = {
                "vaf_percent": float(100.0 * (1.0 - err[:, c].var() / spread**2)) if spread else float("nan"),
                "nrms": float(np.sqrt(np.mean(err[:, c] ** 2)) / spread) if spread else float("nan"),
            }
        return out


class FilterError:
    """The filter-error problem of one flight: the residuals are a steady-state Kalman filter's innovations.

    The model of :meth:`OutputError.discrete` with its six disturbance states (random-walk gusts entering
    through the model's velocity columns, and angular accelerations; with the tail rotor's geometry, also the
    yaw rate's side force and roll, :data:`TAIL_RATE`) is run over the whole record as the
    predictor ``x_{j+1} = Phi x_j + Gamma u + K (y_j - C x_j)``, ``K = Phi P C^T (C P C^T + R)^-1``, with
    ``P`` the stationary prediction covariance of the discrete Riccati equation for the process noise ``Q``
    (the disturbances' increments, ``exp(ln_q) h`` per step, :data:`PROCESS_NOISE`, fitted with the
    derivatives) and the measurement noise ``R`` (diagonal, :attr:`noise`: from second differences, then
    :meth:`relax`).  The filter is stable whatever the candidate, so the record is one piece: no segments,
    no profiled initial states.

    Parameters
    ----------
    oe : OutputError
        The flight's output-error problem: its data, prior, servos and rigid-body terms (and its
        :meth:`~OutputError.discrete`) are this problem's.
    burn : float
        Start of the residuals, s after the first step (the filter starts from the measured states).
    """

    def __init__(self, oe: OutputError, burn: float = 1.0) -> None:
        self.oe = oe
        #: What the parameter vector holds besides the delay, in order.
        self.names: tuple[str, ...] = (*oe.names, *PROCESS_NOISE, *(() if oe.tail_rotor is None else (TAIL_RATE,)))
        h, k = oe.data.h, oe.data.u.shape[0]
        steps = np.arange(oe.d_max + 1, k - 1)  # every delayed command index >= 0; a kinematic input each
        self.T = steps.size
        self.nb = math.ceil(math.sqrt(self.T))  # steps per block of the blockwise recursion
        self.S = math.ceil(self.T / self.nb)
        self.steps = np.minimum(steps[0] + np.arange(self.S * self.nb), steps[-1]).reshape(self.S, self.nb)
        self.y = oe.data.y[self.steps]  # (S, nb, 9); the padding past the record repeats its last step
        self.burn = min(round(burn / h), self.T - 1)
        # measurement noise: the second differences of white noise have 6 times its variance (a start; see relax)
        self.noise = np.maximum(np.mean(np.diff(oe.data.y, 2, axis=0) ** 2, axis=0) / 6.0, 1e-12)
        self.weights = 1.0 / np.sqrt(self.noise)
        self.evaluations = 0

    def innovations(self, values: np.ndarray, delay: float) -> tuple[np.ndarray, np.ndarray]:
        """Innovations (T, 9) of ``values`` (:attr:`names` order) and ``delay`` (s), and ``diag(C P C^T)`` (9,).

        The predictor is linear and time-invariant, so it runs in blocks of :attr:`nb` steps at once: a first
        sweep gives each block's response from a zero state and ``(Phi - K C)^nb`` (one product per step gives
        both, as in :meth:`OutputError.simulate`), then the blocks' initial states follow in sequence, and a
        second sweep from those gives the predictions (without a large product at the end: the BLAS threads
        of one cost more than both sweeps on a loaded machine).
        """
        self.evaluations += 1
        m = len(self.oe.names)
        tail = None if self.oe.tail_rotor is None else float(values[m + len(PROCESS_NOISE)])
        sys = self.oe.discrete(values[:m], delay, gusts=True, tail_rate=tail)
        n = sys.Phi.shape[0]
        K, P = self.gain(sys.Phi, values[m : m + len(PROCESS_NOISE)])
        AfT = (sys.Phi - K @ np.eye(n)[_MEAS]).T
        drive = sys.forced(self.oe.data.u, self.steps) + (self.y - sys.offset) @ K.T  # (S, nb, n)
        z = np.vstack([np.zeros((self.S, n)), np.eye(n)])
        for i in range(self.nb):
            z = z @ AfT
            z[: self.S] += drive[:, i]
        x = np.zeros(n)
        x[_MEAS] = self.oe.data.y[self.steps[0, 0]] - sys.offset  # the measured states; the rest at trim
        starts = np.empty((self.S, n))
        for s in range(self.S):
            starts[s] = x
            x = x @ z[self.S :] + z[s]
        pred = np.empty((self.nb, self.S, len(MEASURED)))
        for i in range(self.nb):
            pred[i] = starts[:, _MEAS]
            starts = starts @ AfT + drive[:, i]
        pred = sys.offset + pred.transpose(1, 0, 2)
        return (self.y - pred).reshape(-1, len(MEASURED))[: self.T], np.diag(P[np.ix_(_MEAS, _MEAS)])

    def gain(self, Phi: np.ndarray, ln_q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Steady-state predictor gain ``K`` (n, 9) and prediction covariance ``P`` (n, n) of the filter model.

        ``Phi`` (n, n) is the model with its disturbance states last (:meth:`OutputError.discrete` with
        ``gusts``), ``ln_q`` (6,) the logs of their increments' intensities (:data:`PROCESS_NOISE`).
        """
        n = Phi.shape[0]
        q = np.zeros(n)
        q[n - len(PROCESS_NOISE) :] = np.exp(ln_q) * self.oe.data.h
        C = np.eye(n)[_MEAS]
        # a floor on every state keeps the pencil off the unit circle (the heading's integrator)
        P = solve_discrete_are(Phi.T, C.T, np.diag(q + _Q_FLOOR), np.diag(self.noise))
        CP = P[_MEAS]
        return np.linalg.solve(CP[:, _MEAS] + np.diag(self.noise), CP @ Phi.T).T, P  # Phi P C^T (C P C^T + R)^-1

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        """Weighted innovations of ``theta = [values..., delay]`` after the burn-in, flattened."""
        e, _ = self.innovations(theta[:-1], theta[-1])
        return (e[self.burn :] * self.weights).ravel()

    def relax(self, theta: np.ndarray) -> None:
        """Set the measurement noise and the weights from the innovations of ``theta`` (the relaxation step).

        The innovations' covariance is ``C P C^T + R``, so ``R`` is their variance less the filter's own
        part, floored at a hundredth of it; each channel is then weighted by one over its innovations' RMS.
        """
        e, cpc = self.innovations(theta[:-1], theta[-1])
        var = np.mean(e[self.burn :] ** 2, axis=0)
        self.noise = np.maximum(var - cpc, 0.01 * var)
        self.weights = 1.0 / np.sqrt(var)


@dataclass(frozen=True)
class Identification:
    """Outcome of :func:`identify`.

    Attributes
    ----------
    values, standard_errors, prior : dict[str, float]
        Estimate, Cramér–Rao standard error and prior value of each fitted derivative, of the trim attitude
        (``phi0``, ``theta0``, rad, rigid body only; its "prior" the flight's mean attitude) and ``delay`` (s;
        its "prior" is the start of the fit: the best of a coarse search on the prior model, or the given one).
    delay_fixed : bool
        The delay was given, not estimated.
    fit : dict
        Per channel VAF (%) and normalised RMS.
    model : HeliModel
        The identified model.
    info : dict
        Grid step, odometry rate, duration, segments, residuals, evaluations, solve time.
    time, measured, predicted : ndarray, shape (S, N+1) and (S, N+1, 9)
        Each segment's instants from the start of the grid (s), odometry and identified model's prediction.
    """

    values: dict[str, float]
    standard_errors: dict[str, float]
    prior: dict[str, float]
    delay_fixed: bool
    fit: dict[str, dict[str, float]]
    model: HeliModel
    info: dict[str, Any]
    time: np.ndarray
    measured: np.ndarray
    predicted: np.ndarray


def _standard_errors(jac: np.ndarray, resid: np.ndarray, free: int) -> np.ndarray:
    s2 = float(resid @ resid) / max(resid.size - free, 1)
    JtJ = jac.T @ jac
    return np.sqrt(np.diag(np.linalg.pinv(JtJ)) * s2)


def _fit(
    residuals: Callable[[np.ndarray], np.ndarray],
    theta: np.ndarray,
    delay: float | None,
    scale: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    **options: Any,
) -> Any:
    """``scipy.optimize.least_squares`` of ``residuals`` over the free parameters ``theta``.

    With a given ``delay`` it is appended to every evaluation, and the last entries of ``scale``, ``lo``, ``hi``
    (the delay's) are left out; ``options`` go to least_squares.
    """
    free = slice(None) if delay is None else slice(0, -1)

    def fun(theta_free: np.ndarray) -> np.ndarray:
        return residuals(theta_free if delay is None else np.append(theta_free, delay))

    return least_squares(fun, theta, x_scale=scale[free], bounds=(lo[free], hi[free]), xtol=1e-10, **options)


def identify(
    bag: str | Path,
    prior: HeliModel | None = None,
    namespace: str = topics.DEFAULT_NAMESPACE,
    delay: float | None = None,
    segment: float = 10.0,
    servos: ActuatorModel | None = None,
    rigid_body: bool = False,
    tail_rotor: tuple[float, float] | None = None,
    method: str = "output_error",
) -> Identification:
    """Estimate :data:`FITTED` (and the input delay unless given) from ``bag``.

    Parameters
    ----------
    bag : path
        Bag with ``odom`` and ``cmd`` of vehicle ``namespace``.
    prior : HeliModel, optional
        Starting point and source of the derivatives not fitted (default: the packaged model).
    delay : float, optional
        Input delay, s; estimated when None.
    segment : float
        Output-error segment length, s.
    servos : ActuatorModel, optional
        The vehicle's servo dynamics, when known (their delay fields are ignored: ``delay`` is the whole
        input delay).  Without them the delay also stands for the servos' lag, which biases the rotor
        derivatives (5-10 % with the X-Cell servos of ``config/heli_lmi.yaml``).
    rigid_body : bool
        The bag is a rigid body's (a vehicle's, the nonlinear plant's; ``--rigid-body``): estimate the trim
        attitude its odometry is about and take the kinematics and gravity exactly (:class:`OutputError`).
        False (the default): the package's linear plant, level at trim, whose kinematics are linear.
    tail_rotor : (float, float), optional
        The pedal's side force and rolling moment per unit of its yaw moment (:func:`tail_rotor_ratios` of the
        prior's model file; None: none, as in the Mettler structure).
    method : str
        One of :data:`METHODS`.  ``output_error`` (the default): both passes simulate each segment from the
        commands.  ``filter_error``: the first pass (and its refusals) is output error's; from there the
        derivatives, the gusts' process noise :data:`PROCESS_NOISE` (and :data:`TAIL_RATE` with ``tail_rotor``)
        and the delay are fitted to the innovations of a Kalman filter of the model (:class:`FilterError`),
        :data:`RELAXATIONS` times, the measurement noise set from the innovations in between.  For a flight in
        turbulence.

    Raises
    ------
    BagError
        The bag is unreadable, too short, or without excitation (one line, with the reason).
    """
    if delay is not None and not (math.isfinite(delay) and 0.0 <= delay <= MAX_DELAY):
        raise ConfigError(f"--delay must be in [0, {MAX_DELAY}] s, got {delay!r}")
    if method not in METHODS:
        raise ConfigError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    t0 = time.perf_counter()
    prior = prior or load_model()
    data = load_flight(bag, namespace)
    need = MIN_DURATION
    if data.duration < need:
        raise BagError(f"{bag}: too short to identify: {data.duration:.1f} s of odom and cmd, at least {need:g} s")
    if data.excitation_peak == 0.0:
        raise BagError(f"{bag}: no excitation (its excitation topic is zero throughout); fly an excitation plan")
    problem = OutputError(data, prior, segment, servos, rigid_body, tail_rotor)
    # the trim attitude starts at the flight's mean attitude (the stabilising loop holds the trim)
    trim0 = data.y[:, _ATT].mean(axis=0) if rigid_body else np.zeros(0)
    p0 = np.concatenate([[prior.params[k] for k in FITTED], trim0])
    h = data.h
    if delay is None:  # coarse search on the prior, then the joint fit from the best
        grid = np.arange(0.0, (problem.d_max + 1) * h - 1e-12, h / 2)
        costs = [float(np.sum(problem.residuals(np.append(p0, dl)) ** 2)) for dl in grid]
        d0 = float(grid[int(np.argmin(costs))])
    else:
        d0 = delay
    # the trim attitude's scale is the attitude's spread over the flight (floored for a motionless, exact record)
    att_spread = np.maximum(data.y[:, _ATT].std(axis=0), 1e-6) if rigid_body else np.zeros(0)
    scale = np.concatenate([np.abs(p0[: len(FITTED)]), att_spread, [h]])
    lo = np.append(np.full(p0.size, -np.inf), 0.0)
    hi = np.append(np.full(p0.size, np.inf), (problem.d_max + 1) * h - 1e-9)
    lo[FITTED.index("tau_f")] = 1e-3

    theta = np.append(p0, d0) if delay is None else p0.copy()
    for first in (True, False):  # the second pass weighs each channel by one over its first-pass residual RMS
        sol = _fit(problem.residuals, theta, delay, scale, lo, hi, max_nfev=PASS1_ITERATIONS if first else None)
        theta = sol.x
        se = _standard_errors(sol.jac, sol.fun, theta.size + problem.starts.size * problem.n_states)
        if first:  # refuse a flight whose responses are noise, or that cannot pin the control derivatives down
            full = theta if delay is None else np.append(theta, delay)
            vaf = {c: v["vaf_percent"] for c, v in problem.channel_fit(full).items() if c in RATES}
            rel = {k: se[FITTED.index(k)] / abs(theta[FITTED.index(k)]) for k in REQUIRED}
            low, worst = min(vaf, key=vaf.__getitem__), max(rel, key=rel.__getitem__)
            if not vaf[low] >= MIN_VAF:
                reason = f"the model explains {vaf[low]:.0f} % of {low} (VAF; {MIN_VAF:g} % needed in p, q and r)"
            elif not rel[worst] <= MAX_RELATIVE_ERROR:
                reason = (
                    f"{worst} would have a {100 * rel[worst]:.0f} % standard error (> {100 * MAX_RELATIVE_ERROR:g} %)"
                )
            else:
                reason = ""
            if reason:
                raise BagError(f"{bag}: too little excitation to identify: {reason}; fly an excitation plan")
            r = sol.fun.reshape(-1, len(MEASURED)) / problem.weights
            problem.weights = 1.0 / np.maximum(np.sqrt(np.mean(r**2, axis=0)), 1e-12)
            if method == "filter_error":
                break
    names = (*problem.names, "delay")
    p_start = dict(zip(problem.names, map(float, p0), strict=True))
    if method == "filter_error":
        fe = FilterError(problem)
        start = np.full(len(PROCESS_NOISE), LN_Q0)
        extra_scale = np.ones(start.size)
        if tail_rotor is not None:
            nr = theta[FITTED.index("Nr")]
            start, extra_scale = np.append(start, nr), np.append(extra_scale, abs(nr))
        p_start.update(zip(fe.names[len(problem.names) :], map(float, start), strict=True))
        theta = np.insert(theta, len(problem.names), start)
        scale, lo, hi = (
            np.insert(a, len(problem.names), v)
            for a, v in ((scale, extra_scale), (lo, np.full(start.size, -np.inf)), (hi, np.full(start.size, np.inf)))
        )
        nfev: list[int] = []  # function evaluations of each fit, the Jacobian's aside
        for step in range(RELAXATIONS):
            if step:
                fe.relax(theta if delay is None else np.append(theta, delay))
            last = step == RELAXATIONS - 1
            sol = _fit(
                fe.residuals, theta, delay, scale, lo, hi, ftol=FE_FTOL, max_nfev=None if last else PASS1_ITERATIONS
            )
            theta = sol.x
            nfev.append(int(sol.nfev))
        se = _standard_errors(sol.jac, sol.fun, theta.size)
        names = (*fe.names, "delay")
    full = theta if delay is None else np.append(theta, delay)
    values = dict(zip(names, map(float, full), strict=True))
    errors = dict(zip(names, map(float, np.append(se, 0.0) if delay is not None else se), strict=True))
    params = {**prior.params, **{k: values[k] for k in FITTED}}
    A, B = build_matrices(params, prior.g)
    model = HeliModel(name=f"{prior.name}_identified", A=A, B=B, params=params, g=prior.g)
    info = {
        "grid_step_s": h,
        "odom_rate_hz": data.odom_rate,
        "duration_s": data.duration,
        "start_time_s": data.start,
        "segments": int(problem.starts.size),
        "segment_s": problem.N * h,
        "residuals": int(sol.fun.size),
        "evaluations": problem.evaluations + (fe.evaluations if method == "filter_error" else 0),
        "solve_time_s": time.perf_counter() - t0,
        "excitation_topic": data.excitation_peak is not None,
        "servos": None if servos is None else servos.describe(),
        "rigid_body": rigid_body,
        "tail_rotor": None if tail_rotor is None else list(tail_rotor),
        "estimated": list(names[:-1]),
        "method": method,
    }
    if method == "filter_error":
        info["measurement_noise_std"] = dict(zip(MEASURED, map(float, np.sqrt(fe.noise)), strict=True))
        info["filter_error_nfev"] = nfev
    prior_values = {**p_start, "delay": d0 if delay is None else delay}
    fitted = full[: len(problem.names)], full[-1]
    return Identification(
        values,
        errors,
        prior_values,
        delay is not None,
        problem.channel_fit(np.append(*fitted)),
        model,
        info,
        problem.idx * h,
        problem.y_seg,
        problem.simulate(*fitted),
    )


def model_document(result: Identification, bag: str | Path, prior_path: str | Path | None) -> dict[str, Any]:
    """Build the identified model as a model-file mapping (the prior file's layout, fitted values replaced)."""
    source = Path(prior_path) if prior_path is not None else default_model_path()
    doc = yaml.safe_load(source.read_text(encoding="utf-8"))
    bag_name = str(bag)
    v, se = result.values, result.standard_errors
    delay_text = f"{v['delay']:.4f} s" + (" (given)" if result.delay_fixed else f" +- {se['delay']:.2g} s (estimated)")
    prior_name = doc.get("model", source.stem)
    doc["model"] = result.model.name
    rigid = ""
    if result.info["rigid_body"]:
        rigid = (
            f" Rigid body: trim attitude phi0 {v['phi0']:.4f} rad, theta0 {v['theta0']:.4f} rad (estimated; the "
            "model's attitude is the deviation from it), exact kinematics and gravity"
            + ("" if result.info["tail_rotor"] is None else ", the pedal's side force and roll from the tail rotor")
            + "."
        )
    how = f"time-domain output error on {result.info['segments']} segments of {result.info['segment_s']:g} s"
    if result.info["method"] == "filter_error":
        how = "filter error: a Kalman filter's innovations, the gusts as process noise"
    doc["description"] = (
        f"IDENTIFIED from {bag_name} by heli-lmi identify ({how}, odometry and commands only, closed loop); input "
        f"delay {delay_text}.{rigid} Fitted: {', '.join(FITTED)}; every other derivative, and the 'physical' section, "
        f"are the prior's ({prior_name}, {source})."
    )
    for key in FITTED:
        doc["parameters"][key] = {
            "value": v[key],
            "standard_error": se[key],
            "source": f"identified from {bag_name} (heli-lmi identify, {result.info['method'].replace('_', ' ')}); "
            "Cramér-Rao standard error "
            f"{se[key]:.3g}; prior {result.prior[key]:.6g}",
        }
    return doc


def write_model(
    result: Identification, bag: str | Path, out: str | Path, prior_path: str | Path | None, force: bool = False
) -> Path:
    """Write the identified model file (whole or not at all) once it loads back to the identified matrices.

    An existing ``out`` is refused unless ``force`` (:func:`heli_lmi_ros.paths.write_new_file`).
    """
    out = Path(out)
    doc = model_document(result, bag, prior_path)
    text = yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, width=100000)
    parsed = parse_model(yaml.safe_load(text), str(out))
    if not (np.array_equal(parsed.A, result.model.A) and np.array_equal(parsed.B, result.model.B)):
        raise ConfigError(f"{out}: the written model does not read back to the identified one")
    return write_new_file(out, text, "--out", force)


def uncertainty_bounds(
    result: Identification, k_sigma: float = BOUNDS_SIGMA, groups: Sequence[str] = DEFAULT_GROUPS
) -> list[float]:
    """Relative bound per uncertainty group (``uncertainty_groups`` entries) that holds its fitted keys to k sigma.

    A group's factor ``s in [1 - delta, 1 + delta]`` multiplies each of its keys
    (:mod:`heli_lmi_ros.model.uncertainty`), so a key estimated at ``p`` with standard error ``se`` spans
    ``p +- k se`` once ``delta >= r = k se / |p|``; the group takes its worst key.  ``tau_f`` is scaled
    through ``1/tau_f`` (it becomes ``tau_f / s``), whose lower end ``tau_f / (1 + delta)`` reaches
    ``tau_f - k se`` only at ``delta = r / (1 - r)`` (inf for r >= 1).  Keys a group holds but
    :data:`FITTED` does not have no standard error and do not count (they are scaled with the group all
    the same).  The Cramér–Rao errors are optimistic when the model structure is not the vehicle's, so
    this is the smallest set the flight supports, not a guaranteed one.
    """
    out = []
    for group in groups:
        rel = [0.0]
        for key in (k.strip() for k in group.partition(":")[2].split(",")):
            if key in FITTED:
                r = k_sigma * result.standard_errors[key] / abs(result.values[key])
                rel.append((r / (1.0 - r) if r < 1.0 else math.inf) if key == "tau_f" else r)
        out.append(max(rel))
    return out


def robust_parameters(
    result: Identification,
    model_path: str | Path,
    k_sigma: float = BOUNDS_SIGMA,
    groups: Sequence[str] = DEFAULT_GROUPS,
) -> dict[str, Any]:
    """Build the ``ros__parameters`` of ``design: robust`` over the identified set (validated, vertices counted).

    They are the packaged robust parameters (``config/heli_lmi_robust.yaml``: its authority margin and ideal
    loop, the only one the robust design is made on) with ``model_file`` the identified file (absolute, so
    the file works from any directory) and ``uncertainty_bounds`` from :func:`uncertainty_bounds`.

    Raises
    ------
    ConfigError
        A group's bound is not below 1 (the flight leaves a key's sign open at k sigma), or the set has
        more vertices than the robust design takes.
    """
    bounds = uncertainty_bounds(result, k_sigma, groups)
    for group, bound in zip(groups, bounds, strict=True):
        if not bound < 1.0:
            raise ConfigError(
                f"uncertainty group '{group.partition(':')[0]}' would need a bound of {bound:.3g} at {k_sigma:g} "
                "sigma (at most < 1: a sign would be open); fly more excitation or give a smaller --bounds-sigma"
            )
    base = yaml.load(config_file(ROBUST_CONFIG).read_text(encoding="utf-8"), Loader=RosYamlLoader)
    params = {
        **base["/**"]["ros__parameters"],
        "model_file": str(Path(model_path).resolve()),
        "uncertainty_groups": list(groups),
        "uncertainty_bounds": bounds,
        "uncertainty_model_files": [""],
    }
    checked = validate(params, f"{ROBUST_CONFIG} with the identified bounds")
    uncertainty_set(result.model, parse_groups(checked["uncertainty_groups"], checked["uncertainty_bounds"]))
    return params


def write_robust_config(
    params: dict[str, Any], bag: str | Path, out: str | Path, k_sigma: float, force: bool = False
) -> Path:
    """Write :func:`robust_parameters` ``params`` as a parameters file for ``heli-lmi synth --config`` or the nodes.

    The file appears whole or not at all; an existing ``out`` is refused unless ``force``.
    """
    out = Path(out)
    header = (
        f"# design: robust over the model set identified from {bag} by heli-lmi identify: each uncertainty\n"
        f"# group's bound holds its fitted derivatives within {k_sigma:g} Cramér-Rao standard errors of the\n"
        f"# estimate (optimistic when the model structure is not the vehicle's). Base: {ROBUST_CONFIG}.\n"
    )
    text = header + yaml.dump(
        {"/**": {"ros__parameters": params}}, Dumper=RosYamlDumper, sort_keys=False, allow_unicode=True
    )
    if yaml.load(text, Loader=RosYamlLoader)["/**"]["ros__parameters"] != params:
        raise ConfigError(f"{out}: the written parameters do not read back as written")
    return write_new_file(out, text, "--robust-config", force)


def report(
    result: Identification, out: str | Path, k_sigma: float = BOUNDS_SIGMA, groups: Sequence[str] = DEFAULT_GROUPS
) -> dict[str, Any]:
    """JSON-ready report of ``heli-lmi identify``: per parameter prior, estimate, error; fit; k-sigma bounds."""
    return {
        "model_file": str(out),
        "fitted": list(FITTED),
        "kept_from_prior": [k for k in PARAMETER_KEYS if k not in FITTED],
        "parameters": {
            k: {"prior": result.prior[k], "value": result.values[k], "standard_error": result.standard_errors[k]}
            for k in (*result.info["estimated"], "delay")
        },
        "delay_given": result.delay_fixed,
        "fit": result.fit,
        "uncertainty_groups": list(groups),
        "uncertainty_bounds": uncertainty_bounds(result, k_sigma, groups),
        "bounds_sigma": k_sigma,
        **result.info,
    }


def format_report(rep: dict[str, Any]) -> str:
    """Text of :func:`report` for the terminal."""
    lines = [
        f"identified {len(rep['fitted'])} derivatives and the input delay from {rep['duration_s']:.1f} s "
        f"({rep['segments']} segments of {rep['segment_s']:g} s, odom {rep['odom_rate_hz']:.0f} Hz, grid "
        f"{1000 * rep['grid_step_s']:.3g} ms) in {rep['solve_time_s']:.1f} s; wrote {rep['model_file']}",
        f"  {'':6s} {'prior':>11s} {'identified':>11s} {'std error':>10s}",
    ]
    for k, p in rep["parameters"].items():
        se = "(given)" if k == "delay" and rep["delay_given"] else f"{p['standard_error']:.3g}"
        lines.append(f"  {k:6s} {p['prior']:11.5g} {p['value']:11.5g} {se:>10s}")
    lines.append("  fit    " + "  ".join(f"{c} VAF {v['vaf_percent']:.1f} %" for c, v in rep["fit"].items()))
    lines.append(f"  kept at the prior's values: {', '.join(rep['kept_from_prior'])}")
    bounds = ", ".join(f"{b:.3g}" for b in rep["uncertainty_bounds"])
    lines.append(
        f"  uncertainty_bounds: [{bounds}]  # {rep['bounds_sigma']:g} sigma per uncertainty group (Cramér-Rao: "
        "optimistic)" + (f"; design: robust over them in {rep['robust_config']}" if rep.get("robust_config") else "")
    )
    return "\n".join(lines)
