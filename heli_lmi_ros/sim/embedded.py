"""The closed loop in one process, in lock step and simulated time, on the ROS graph's topics.

Every exchange goes through the same stock messages the nodes publish (built with rosbags'
classes), in the causal order of one control period::

    reference (r_k)  ->  controller (u_k from the newest odom, flapping, r_k)  ->  plant
    plant steps sim_rate/control_rate times holding u_k, publishing odom + flapping every sim_rate/odom_rate steps

(``odom_rate`` 0: every step), so the recorded bag is what ``ros2 bag record`` would see and replays exactly.
The control instants are odometry instants (the settings make ``control_rate`` divide ``odom_rate``), so the
controller sees the same states at any odometry rate.  The plant flies in the parameters' wind and turbulence,
and the odometry it publishes, which is what the controller reads, carries their sensor noise and bias
(:mod:`heli_lmi_ros.runtime.disturbances`); one draw a published message, recorded or not.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from heli_lmi_ros import topics
from heli_lmi_ros.bag.messages import MsgFactory, measured_state
from heli_lmi_ros.bag.recording import BagWriter
from heli_lmi_ros.core.metrics import channel_metrics
from heli_lmi_ros.core.reference import ReferenceModel, Scenario
from heli_lmi_ros.design.result import SynthesisResult
from heli_lmi_ros.errors import ConfigError, SynthesisError
from heli_lmi_ros.model.trim import trim_map_from_params
from heli_lmi_ros.pipeline import Design, build_design, run_synthesis
from heli_lmi_ros.runtime.controller import Controller
from heli_lmi_ros.runtime.diagnostics import controller_status, synthesis_status
from heli_lmi_ros.runtime.disturbances import PARAMS as DISTURBANCE_PARAMS
from heli_lmi_ros.runtime.disturbances import sensor_from_params
from heli_lmi_ros.runtime.kinematics import kinematics_from_params
from heli_lmi_ros.runtime.plant import ActuatedPlant, Pose
from heli_lmi_ros.scenario_file import scenario_from
from heli_lmi_ros.settings import odom_every, rate_ratio
from heli_lmi_ros.sim.nonlinear_plant import build_plant

NS = 1_000_000_000


@dataclass
class RunResult:
    """Histories of an embedded run, sampled at the control rate.

    Attributes
    ----------
    t : ndarray, shape (k,)
        Control instants, s.
    x : ndarray, shape (k, n)
        Plant state at each instant (the deviation from the operating point of a nonlinear plant).
    target : ndarray, shape (k, p)
        Step targets in force.
    r : ndarray, shape (k, p)
        Shaped references.
    u : ndarray, shape (k, m)
        Commands sent (clipped).
    raw : ndarray, shape (k, m)
        Unclipped ``K x_a + L r``.
    tracked_index : list[int]
        Columns of x that track r.
    gains : SynthesisResult
    certificates : dict
    summary : dict
        :func:`summarise`, and the disturbance parameters flown in (``disturbances``).
    """

    t: np.ndarray
    x: np.ndarray
    target: np.ndarray
    r: np.ndarray
    u: np.ndarray
    raw: np.ndarray
    tracked_index: list[int]
    gains: SynthesisResult
    certificates: dict[str, Any]
    summary: dict[str, Any]


def summarise(
    res: RunResult, scenario: Scenario, names: tuple[str, ...], input_names: tuple[str, ...]
) -> dict[str, Any]:
    """Per-channel tracking (:func:`metrics.channel_metrics`, last step) and actuator figures of a run."""
    t_step = float(scenario.times[-1])
    channels = {}
    for j, name in enumerate(names):
        channels[name] = channel_metrics(res.t, res.x[:, res.tracked_index[j]], res.r[:, j], res.target[:, j], t_step)
    sat = np.abs(res.raw) > 1.0
    return {
        "tracking": channels,
        "peak_abs_command": {n: float(v) for n, v in zip(input_names, np.abs(res.raw).max(axis=0), strict=False)},
        "saturated_fraction": {n: float(v) for n, v in zip(input_names, sat.mean(axis=0), strict=False)},
        "clipped_samples": int(sat.any(axis=1).sum()),
        "duration_s": float(res.t[-1]),
    }


def run_closed_loop(
    params: Mapping[str, Any],
    bag_path: str | Path | None = None,
    design: Design | None = None,
    precomputed: tuple[SynthesisResult, dict[str, Any]] | None = None,
    plant: ActuatedPlant | None = None,
    scenario: Scenario | None = None,
) -> RunResult:
    """Synthesis, then the closed loop of the scenario, optionally recorded.

    Parameters
    ----------
    params : mapping
        Validated parameters (:func:`heli_lmi_ros.settings.validate`).
    bag_path : path, optional
        New bag directory to record every topic to.
    design, precomputed : optional
        Reuse a design and its (gains, certificates) instead of solving again.
    plant : ActuatedPlant, optional
        Fly this plant (stepped at ``1 / sim_rate``, at rest) instead of the one ``plant_model`` names
        (its air is its own; the odometry's sensor model is the parameters').
    scenario : Scenario, optional
        Fly these steps instead of the ``scenario`` parameter's.

    Raises
    ------
    SynthesisError
        Synthesis gave no usable gains (the message is its one-line reason).
    """
    design = design or build_design(params)
    gains, certs = precomputed or run_synthesis(design, arbitrary_references=False)
    if not gains.ok:
        raise SynthesisError(gains.reason)
    sys, model = design.system, design.model
    p = sys.p
    scenario = scenario if scenario is not None else scenario_from(params, p)
    if scenario is None:
        raise ConfigError("'scenario' must be 'paper' or a scenario file for an embedded run, got ''")
    n_sub = rate_ratio(params["sim_rate"], params["control_rate"])
    n_odom = odom_every(params)  # divides n_sub (settings.check_consistency)
    dt_c = 1.0 / params["control_rate"]
    # one process: the computation delay of the loop that flies is the plant's to model (in design.loop.actuator)
    actuator = design.loop.actuator
    plant = plant or build_plant(params, model, dt_c / n_sub, actuator)
    point = plant.operating_point
    sensor = sensor_from_params(params)
    ctrl = Controller(
        model,
        dt_c,
        params["state_timeout"],
        params["flapping_timeout"],
        np.array(params["failsafe_command"]),
        actuator,
        trim_map_from_params(params),
        kinematics_from_params(params, model),
    )
    refm = ReferenceModel(design.omega, dt_c)
    f = MsgFactory.rosbags()
    bag = BagWriter(bag_path, topics.RUN_TOPICS) if bag_path is not None else None
    flap_idx = ctrl.estimator.idx

    def publish(topic: str, msg: Any, t_ns: int) -> None:
        bag.write(topic, msg, t_ns)

    def sense() -> Pose:
        """Return what the odometry and flapping of the plant's present state carry (one sensor draw)."""
        pose = plant.pose()
        return pose if sensor is None else sensor.measure(pose)

    def publish_pose(pose: Pose, t_ns: int) -> None:
        publish(topics.ODOM.name, f.odometry(pose.x, t_ns, pose.position, attitude=pose.attitude), t_ns)
        publish(topics.FLAPPING.name, f.flapping(pose.x[flap_idx], t_ns), t_ns)

    steps = round(scenario.duration / dt_c) + 1
    hist = {k: [] for k in ("t", "x", "target", "r", "u", "raw")}
    try:
        ctrl.set_gains(gains.K, gains.L, sys.tracked, gains.lags)
        sensed = sense()
        if bag is not None:
            publish(
                topics.GAINS.name,
                f.gains(gains.K, gains.L, sys.input_names, sys.state_names, sys.tracked, gains.lags),
                0,
            )
            publish(topics.DIAGNOSTICS.name, f.diagnostics(0, [synthesis_status(gains, certs)]), 0)
            publish_pose(sensed, 0)
        last_target: np.ndarray | None = None
        diag_every = max(1, round(params["control_rate"]))
        t_meas = 0.0
        for k in range(steps):
            t = k * dt_c
            t_ns = round(t * NS)
            target = scenario.target_at(t)
            r = refm.r
            if bag is not None:
                if last_target is None or not np.array_equal(target, last_target):
                    publish(topics.SETPOINT.name, f.vector_msg(target, "setpoint", sys.tracked), t_ns)
                    last_target = target
                publish(topics.REFERENCE.name, f.vector_msg(r, "reference", sys.tracked), t_ns)
            refm.step(target)
            # The controller sees exactly what the messages carry (measured_state is the Odometry round trip),
            # from the operating point of a nonlinear plant (replay does the same).
            measured, flapping = measured_state(sensed.x, sensed.attitude), sensed.x[flap_idx]
            if point is not None:
                measured, flapping = point.state(measured), point.flapping(flapping)
            ctrl.update_state(measured, t_meas)
            ctrl.update_flapping(flapping, t_meas)
            ctrl.update_reference(r)
            cmd = ctrl.step(t)
            if bag is not None:
                publish(topics.CMD.name, f.vector_msg(cmd.u, "cmd", sys.input_names), t_ns)
                if k % diag_every == 0:
                    publish(topics.DIAGNOSTICS.name, f.diagnostics(t_ns, [controller_status(ctrl, cmd)]), t_ns)
            hist["t"].append(t)
            hist["x"].append(plant.x)
            hist["target"].append(target)
            hist["r"].append(r)
            hist["u"].append(cmd.u)
            # no law output where the failsafe went out on a stale or lost state: NaN, not a number made up
            hist["raw"].append(cmd.raw if cmd.raw is not None else np.full(len(sys.input_names), np.nan))
            plant.set_command(cmd.u)
            for j in range(1, n_sub + 1):
                plant.advance()
                # a sensor draws for every message; the controller reads the last (j == n_sub)
                if j % n_odom == 0 and (bag is not None or sensor is not None or j == n_sub):
                    sensed = sense()
                    if bag is not None:
                        publish_pose(sensed, round((t + j * dt_c / n_sub) * NS))
            t_meas = (k + 1) * dt_c
    finally:
        if bag is not None:
            bag.close()
    arrays = {k: np.asarray(v, dtype=float) for k, v in hist.items()}
    idx = [model.state_names.index(s) for s in sys.tracked]
    res = RunResult(**arrays, tracked_index=idx, gains=gains, certificates=certs or {}, summary={})
    res.summary = summarise(res, scenario, sys.tracked, sys.input_names)
    res.summary["disturbances"] = {k: params[k] for k in DISTURBANCE_PARAMS}
    return res
