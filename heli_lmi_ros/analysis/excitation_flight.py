"""Fly an excitation plan on the linear or nonlinear plant under a stabilising controller, recorded to MCAP.

The loop is the embedded run's (:mod:`heli_lmi_ros.sim.embedded`), composed from the same pieces, in the same
causal order per control period::

    controller (u_k from the newest odom, r = 0)  ->  cmd_k = clip(u_k + e(t_k))  ->  plant (holds cmd_k)

The recorded ``cmd`` is what the plant receives (controller plus excitation), stamped ``t_k``: it was
computed from the odometry stamped ``t_k`` and is held until the next command.  The excitation alone is
recorded on ``excitation`` (layout ``excitation:lon,lat,col,ped``) at every command, so a bag says which
channel was excited when.  Gaussian noise can be added to the recorded odometry (the controller flies on
the same noisy odometry, as on a vehicle), and the plant can fly in wind and turbulence.  The odometry
carries the plant's real pose, as a vehicle's does: the nonlinear plant's includes its hover trim
attitude, which :mod:`heli_lmi_ros.analysis.identify` estimates.  The stabilising controller is an LQI
on the ideal loop (:func:`heli_lmi_ros.design.lqi.lqi_gain`): it needs no SDP, so a test flight costs only
the simulation.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from heli_lmi_ros import topics
from heli_lmi_ros.analysis.excitation import Plan
from heli_lmi_ros.bag.messages import MsgFactory, measured_state
from heli_lmi_ros.bag.recording import BagWriter
from heli_lmi_ros.core.augmentation import augment
from heli_lmi_ros.design.lqi import lqi_gain
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import INPUT_NAMES, HeliModel
from heli_lmi_ros.model.nonlinear import NonlinearHeli
from heli_lmi_ros.model.trim import Trim
from heli_lmi_ros.runtime.controller import Controller
from heli_lmi_ros.runtime.diagnostics import ERROR, OK
from heli_lmi_ros.runtime.disturbances import Air, OdometrySensor
from heli_lmi_ros.runtime.plant import ActuatedPlant, Plant
from heli_lmi_ros.settings import rate_ratio
from heli_lmi_ros.sim.nonlinear_plant import NonlinearPlant

NS = 1_000_000_000
#: The excitation added to the command, one value per input (a std_msgs/Float64MultiArray, as cmd).
EXCITATION = topics.TopicSpec("excitation", "std_msgs/msg/Float64MultiArray", reliable=True, depth=10)
#: Topics of an excitation flight, in recording order.
FLIGHT_TOPICS = (topics.ODOM, topics.CMD, EXCITATION, topics.DIAGNOSTICS)
STATUS_NAME = "heli_lmi_ros: excitation"
TRACKED = ("u", "v", "w", "psi")  # the stabilising LQI's integrals (augment's default)
_RATES = [4, 5, 9]  # q p r


@dataclass(frozen=True)
class FlightResult:
    """Histories of an excitation flight at the control instants.

    Attributes
    ----------
    t : ndarray, shape (k,)
        Control instants from the start, s.
    x : ndarray, shape (k, 11)
        True airframe state.
    cmd : ndarray, shape (k, 4)
        Command the plant received (controller + excitation, clipped to +-1).
    excitation : ndarray, shape (k, 4)
        The excitation part.
    aborted : str
        Why the flight stopped early ('' if it flew the whole plan).
    """

    t: np.ndarray
    x: np.ndarray
    cmd: np.ndarray
    excitation: np.ndarray
    aborted: str


def stabilising_gains(model: HeliModel, weight: float) -> np.ndarray:
    """LQI state feedback (4, 15) on ``[x; integrals of u, v, w, psi]`` of the ideal loop (R = I).

    ``weight`` is the weight on the integrals (the state weight is :data:`heli_lmi_ros.design.lqi.STATE_WEIGHT`).
    """
    K, _ = lqi_gain(augment(model, TRACKED), weight)
    return K


def limit_passed(x: np.ndarray, attitude_limit: float, rate_limit: float) -> str:
    """Return why the flight must stop, or '' if it may go on.

    It stops when ``|phi|`` or ``|theta|`` passes ``attitude_limit`` (rad), or ``|p|``, ``|q|`` or ``|r|``
    passes ``rate_limit`` (rad/s).
    """
    att = np.abs(x[[2, 3]])
    if att.max() > attitude_limit:
        return f"attitude limit {attitude_limit:g} rad passed ({att.max():.3g} rad)"
    rate = np.abs(x[_RATES])
    if rate.max() > rate_limit:
        return f"rate limit {rate_limit:g} rad/s passed ({rate.max():.3g} rad/s)"
    return ""


def fly(
    model: HeliModel,
    plan: Plan,
    bag_path: str | Path,
    duration: float | None = None,
    control_rate: float = 100.0,
    odom_rate: float = 100.0,
    actuator: ActuatorModel | None = None,
    noise: tuple[float, float, float] = (0.0, 0.0, 0.0),
    attitude_limit: float = 0.5,
    rate_limit: float = 3.0,
    start_time: float = 0.0,
    seed: int = 0,
    integral_weight: float = 1e-3,
    nonlinear: tuple[NonlinearHeli, Trim] | None = None,
    air: Air | None = None,
) -> FlightResult:
    """Fly ``plan`` from hover trim and record odom, cmd and excitation to a new bag.

    Parameters
    ----------
    model : HeliModel
        The linear plant's (true) model, and the one the stabilising LQI is designed on.
    plan : Plan
    bag_path : path
        New bag directory.
    duration : float, optional
        Flight length, s (default: the plan's end + 2 s).
    control_rate, odom_rate : float
        Controller and odometry rates, Hz; odom_rate an integer multiple of control_rate.
    actuator : ActuatorModel, optional
        Servos and delay of the plant (None: ideal).
    noise : (float, float, float)
        Standard deviations of the odometry's white noise
        (:class:`~heli_lmi_ros.runtime.disturbances.OdometrySensor`; the controller flies on the same noisy
        odometry): body velocities (m/s), angular rates (rad/s), Euler angles (rad).
    attitude_limit, rate_limit : float
        The flight stops (excitation off, recording closed) when ``|phi|``, ``|theta|`` pass the first (rad)
        or ``|p|``, ``|q|``, ``|r|`` the second (rad/s); the reason goes to the diagnostics and
        :attr:`FlightResult.aborted`.  Both are deviations from the trim.
    start_time : float
        Clock time of the first message, s (a bag need not start at 0).
    seed : int
        Seed of the noise.
    integral_weight : float
        The stabilising LQI's weight on the velocity and heading integrals: small lets the velocities
        wander as under a pilot's attitude hold, which the speed derivatives (Xu, Yv) need: 1e-3 gives
        Xu a Cramér–Rao error 15 times smaller than 1 on the default plan with the default noise.
    nonlinear : (NonlinearHeli, Trim), optional
        Fly the nonlinear helicopter about this trim (:class:`~heli_lmi_ros.sim.nonlinear_plant.NonlinearPlant`,
        RK4 at the odometry rate) instead of ``model``.  Commands are offsets from the trim's inputs; the
        odometry carries the real pose (the trim attitude in it, as a vehicle's and the embedded run's) and
        the controller flies its deviation from the trim.
    air : Air, optional
        Wind and turbulence the plant flies in (:mod:`heli_lmi_ros.runtime.disturbances`; None: still air).
    """
    n_sub = rate_ratio(odom_rate, control_rate)
    dt_c = 1.0 / control_rate
    if nonlinear is None:
        plant: ActuatedPlant = Plant(model, dt_c / n_sub, actuator=actuator, air=air)
    else:
        plant = NonlinearPlant(*nonlinear, dt_c / n_sub, actuator=actuator, air=air)
    ctrl = Controller(model, dt_c)
    ctrl.set_gains(stabilising_gains(model, integral_weight), np.zeros((4, 4)), TRACKED)
    ctrl.update_reference(np.zeros(len(TRACKED)))
    sensor = OdometrySensor(np.repeat(noise, 3), np.zeros(1), seed) if any(noise) else None
    f = MsgFactory.rosbags()
    t0 = round(start_time * NS)
    steps = round((plan.duration + 2.0 if duration is None else duration) / dt_c) + 1
    hist: dict[str, list[np.ndarray]] = {"t": [], "x": [], "cmd": [], "excitation": []}
    aborted = ""
    flap = ctrl.estimator.idx

    point = plant.operating_point

    def observe(t_ns: int) -> np.ndarray:
        """Record the odometry of the plant's real pose (one sensor draw); return the controller's state."""
        pose = plant.pose()
        sensed = pose if sensor is None else sensor.measure(pose)
        msg = f.odometry(sensed.x, t0 + t_ns, sensed.position, attitude=sensed.attitude)
        bag.write(topics.ODOM.name, msg, t0 + t_ns)
        measured = measured_state(sensed.x, sensed.attitude)  # the Odometry round trip, as the embedded run
        return measured if point is None else point.state(measured)

    def status(level: int, message: str, t_ns: int) -> None:
        bag.write(topics.DIAGNOSTICS.name, f.diagnostics(t0 + t_ns, [(level, STATUS_NAME, message, {})]), t0 + t_ns)

    with BagWriter(bag_path, FLIGHT_TOPICS) as bag:
        y = observe(0)
        for k in range(steps):
            t = k * dt_c
            t_ns = round(t * NS)
            aborted = limit_passed(plant.x, attitude_limit, rate_limit)
            if aborted:
                status(ERROR, aborted, t_ns)
                break
            ctrl.update_state(y, t)
            ctrl.update_flapping(plant.x[flap], t)
            u = ctrl.step(t).u
            e = plan.value(t)
            cmd = np.clip(u + e, -1.0, 1.0)
            bag.write(topics.CMD.name, f.vector_msg(cmd, "cmd", INPUT_NAMES), t0 + t_ns)
            bag.write(EXCITATION.name, f.vector_msg(e, "excitation", INPUT_NAMES), t0 + t_ns)
            for key, v in (("t", t), ("x", plant.x.copy()), ("cmd", cmd), ("excitation", e)):
                hist[key].append(v)
            plant.set_command(cmd)
            for j in range(1, n_sub + 1):
                plant.step()
                y = observe(round((t + j * dt_c / n_sub) * NS))
        else:
            status(OK, "plan flown", t_ns)
    arrays = {k: np.asarray(v, dtype=float) for k, v in hist.items()}
    return FlightResult(**arrays, aborted=aborted)
