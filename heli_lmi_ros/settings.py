"""Every run-time parameter in one table: name, default, range, description, validation.

The same specs declare the ROS parameters of the nodes (with descriptors and range
checks) and validate the ``heli-lmi`` config file, so a value is refused with the same
message wherever it comes from.  Config files use the ``ros__parameters`` format::

    /**:
      ros__parameters:
        mode: certified
        control_rate: 100.0
"""

from __future__ import annotations

import array
import itertools
import math
import re
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from heli_lmi_ros.design.result import MODES
from heli_lmi_ros.errors import ConfigError, yaml_error_line
from heli_lmi_ros.model.actuators import uncertainty_from_params as actuator_uncertainty
from heli_lmi_ros.model.hover import INPUT_NAMES, STATE_NAMES
from heli_lmi_ros.model.uncertainty import DEFAULT_GROUPS, parse_groups


@dataclass(frozen=True)
class ParamSpec:
    """One parameter.

    Attributes
    ----------
    name : str
    default : bool, int, float, str or list
        Also fixes the ROS parameter type.
    description : str
        Includes the unit.
    low, high : float, optional
        Inclusive range of a scalar, or of every element of a numeric list.
    choices : tuple[str, ...], optional
        Allowed strings (or list elements).
    length : tuple[int, ...], optional
        Allowed list lengths.
    """

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    choices: tuple[str, ...] | None = None
    length: tuple[int, ...] | None = None

    def range_text(self) -> str:
        """Describe the allowed values (range, choices, lengths) for messages and descriptors."""
        parts = []
        if self.low is not None or self.high is not None:
            parts.append(
                f"[{self.low if self.low is not None else '-inf'}, {self.high if self.high is not None else 'inf'}]"
            )
        if self.choices:
            parts.append(f"one of {list(self.choices)}")
        if self.length:
            lo, hi = min(self.length), max(self.length)
            contiguous = len(self.length) == hi - lo + 1
            parts.append(
                f"length {lo}-{hi}" if contiguous and hi > lo else f"length {' or '.join(map(str, self.length))}"
            )
        return ", ".join(parts) or "any"

    def check(self, value: Any) -> Any:
        """Return ``value`` converted to the spec's type, or raise ConfigError naming the field.

        The rules are ROS 2's parameter types: a double takes a float only (an int is refused, as
        rclpy refuses INTEGER for a DOUBLE parameter), an integer an int, a bool a bool, and a
        list one element type throughout.  Arrays may come as list, tuple or ``array.array``
        (how rclpy hands over array parameters).
        """
        kind = type(self.default)
        fail = f"'{self.name}' must be {self._kind_text()} in {self.range_text()}, got {value!r}"
        if kind is bool:
            if not isinstance(value, bool):
                raise ConfigError(fail)
            return value
        if kind is str:
            if not isinstance(value, str) or (self.choices and value not in self.choices):
                raise ConfigError(fail)
            return value
        if kind in (int, float):
            if not _is_a(value, kind):
                raise ConfigError(fail + _type_hint(value, kind))
            self._check_range(float(value), fail)
            return kind(value)
        # lists
        if not isinstance(value, (list, tuple, array.array)) or (self.length and len(value) not in self.length):
            raise ConfigError(fail)
        if self._string_list():
            if not all(isinstance(v, str) for v in value) or (self.choices and not set(value) <= set(self.choices)):
                raise ConfigError(fail)
            return list(value)
        bad = next((v for v in value if not _is_a(v, float)), None)
        if bad is not None:
            raise ConfigError(fail + _type_hint(bad, float))
        for v in value:
            self._check_range(v, fail)
        return [float(v) for v in value]

    def _check_range(self, v: float, fail: str) -> None:
        if not math.isfinite(v) or (self.low is not None and v < self.low) or (self.high is not None and v > self.high):
            raise ConfigError(fail)

    def _string_list(self) -> bool:
        return bool(self.choices) or (bool(self.default) and isinstance(self.default[0], str))

    def _kind_text(self) -> str:
        kind = type(self.default)
        if kind is list:
            return "a list of strings" if self._string_list() else "a list of numbers"
        return {bool: "true or false", str: "a string", int: "an integer", float: "a number"}[kind]


def _is_a(value: Any, kind: type) -> bool:
    """``value`` has ROS parameter type ``kind`` (bool is not an integer; an int is not a double)."""
    return isinstance(value, kind) and not isinstance(value, bool)


def _type_hint(value: Any, kind: type) -> str:
    """Why a value of the wrong type was refused, and what to write instead."""
    if kind is float and _is_a(value, int):
        return f" (write {value}.0: ROS 2 parameters are typed and an integer is not a double)"
    if isinstance(value, str):
        try:
            float(value)
        except ValueError:
            return ""
        return " (a quoted number is a string: write it without quotes)"
    return ""


SPECS: tuple[ParamSpec, ...] = (
    # model and synthesis
    ParamSpec("model_file", "", "model YAML file; empty: the packaged Raptor 90 SE-class model"),
    ParamSpec("mode", "certified", "synthesis mode: 'paper' (eq. 23-24 as printed) or 'certified'", choices=MODES),
    ParamSpec("tau1", 0.0, "S-procedure multiplier tau1, 1/s; 0 searches it (certified only)", low=0.0, high=1000.0),
    ParamSpec("tau1_min", 0.05, "lower end of the certified-mode tau1 search, 1/s", low=1e-6, high=1000.0),
    ParamSpec("tau1_max", 10.0, "upper end of the certified-mode tau1 search, 1/s", low=1e-6, high=1000.0),
    ParamSpec(
        "invariant_scale",
        0.05,
        "certified: arbitrary-reference guarantee proven for r^T R r <= rho^2",
        low=1e-4,
        high=1.0,
    ),
    ParamSpec(
        "lambda_split", 0.5, "certified: weight of the state ellipsoid in the saturation LMI", low=0.01, high=0.99
    ),
    ParamSpec(
        "reference_bounds",
        [10.0, 4.0, 4.0, math.pi / 4],
        "semi-axes of the reference set, R = diag(1/b^2) (eq. 25); m/s, m/s, m/s, rad",
        low=1e-6,
        high=1e6,
        length=(1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11),
    ),
    ParamSpec(
        "tracked_states",
        ["u", "v", "w", "psi"],
        "tracked states, in reference order",
        choices=STATE_NAMES,
        length=tuple(range(1, 12)),
    ),
    ParamSpec(
        "error_weight",
        [1.0],
        "weight W_e on the tracking errors in z (one value or one per reference)",
        low=0.0,
        high=1e6,
    ),
    ParamSpec(
        "integral_weight",
        [1.0],
        "weight W_i on the error integrals in z (one value or one per reference)",
        low=0.0,
        high=1e6,
    ),
    ParamSpec("control_weight", [0.0], "weight W_u on u in z (one value or one per input; 0 omits)", low=0.0, high=1e6),
    ParamSpec("solver", "CLARABEL", "cvxpy SDP solver", choices=("CLARABEL", "SCS", "MOSEK", "CVXOPT", "COPT", "SDPA")),
    ParamSpec(
        "design",
        "tracking",
        "certified mode: 'tracking' (K by H2 + decay LMI, L by a convex tracking program), 'robust' (the same "
        "for every vertex of the uncertainty set) or 'hinf' (the L2-gain SDP)",
        choices=("tracking", "robust", "hinf"),
    ),
    ParamSpec(
        "design_model",
        "packaged",
        "the linear model the gains are designed on and the controller's flapping estimator runs: 'packaged' (the "
        "model file's Mettler derivatives) or 'nonlinear_hover' (the hover linearisation of its physical section's "
        "nonlinear model, every coupling kept; not with design 'robust')",
        choices=("packaged", "nonlinear_hover"),
    ),
    ParamSpec(
        "authority_margin",
        0.8,
        "tracking design: exact worst |u_i| over the step set c^T R c <= 1 from trim (normalised command)",
        low=1e-3,
        high=1.0,
    ),
    ParamSpec(
        "integral_weight_search",
        "scalar",
        "tracking design: one stage-1 integral weight q for all channels ('scalar'; the robust design needs "
        "it) or one per channel by coordinate search ('per_channel'; tighter tracking, start-up ~15 s)",
        choices=("scalar", "per_channel"),
    ),
    ParamSpec(
        "reference_omega",
        [2.0],
        "reference-model bandwidth, rad/s (one value or one per reference)",
        low=0.01,
        high=100.0,
    ),
    ParamSpec(
        "feedforward_lags",
        [0.0, 0.05, 0.1, 0.2, 0.4],
        "sampled tracking design: the reference feedforward's taps sum_j L_j r(t - lag_j), s, increasing from 0 "
        "(rounded to whole control periods, taps that coincide merged; [0.0]: the paper's L r)",
        low=0.0,
        high=2.0,
        length=tuple(range(1, 9)),
    ),
    ParamSpec(
        "sampled_control_weight",
        [6.0, 8.0, 6.0, 10.0],
        "sampled tracking design: stage-1 weight w_u per input [lon lat col ped] where the margin search starts "
        "(one value or one per input)",
        low=1e-3,
        high=1e6,
        length=(1, len(INPUT_NAMES)),
    ),
    ParamSpec(
        "gains_file",
        "",
        "synthesis: gains file (heli-lmi synth --out) to load and re-certify on this model and loop instead of "
        "solving; empty: synthesise",
    ),
    # actuators and delays of the loop that flies (heli_lmi_ros.model.actuators)
    ParamSpec(
        "servo_omega",
        [36.0, 36.0, 36.0, 44.0],
        "servo natural frequency per input [lon lat col ped], rad/s (one value or one per input; 0 = no servo)",
        low=0.0,
        high=1e4,
        length=(1, len(INPUT_NAMES)),
    ),
    ParamSpec(
        "servo_damping",
        [0.5, 0.5, 0.5, 0.6],
        "servo damping ratio per input (one value or one per input)",
        low=0.05,
        high=10.0,
        length=(1, len(INPUT_NAMES)),
    ),
    ParamSpec(
        "servo_rate_limit",
        [0.0],
        "servo rate limit per input, normalised command per second (one value or one per input; 0 = none)",
        low=0.0,
        high=1e4,
        length=(1, len(INPUT_NAMES)),
    ),
    ParamSpec(
        "actuator_delay", 0.03, "transport delay from the controller's output to the servos, s", low=0.0, high=0.5
    ),
    ParamSpec(
        "computation_delay",
        -1.0,
        "the controller's own delay, s; negative: one control period with the timer trigger, "
        "0.0025 s with the state trigger",
        low=-1.0,
        high=0.5,
    ),
    ParamSpec(
        "margin_gain_db",
        6.0,
        "required loop-at-a-time gain margin at each actuator input, both ways, dB (MIL-F-9490D)",
        low=0.0,
        high=40.0,
    ),
    ParamSpec(
        "margin_phase_deg",
        45.0,
        "required loop-at-a-time phase margin at each actuator input, deg (MIL-F-9490D)",
        low=0.0,
        high=90.0,
    ),
    ParamSpec(
        "margin_disk_gain_db", 6.0, "required multiloop disk gain margin at the actuator inputs, dB", low=0.0, high=40.0
    ),
    ParamSpec("margin_delay", 0.02, "required extra common input delay beyond the modelled one, s", low=0.0, high=1.0),
    # loop
    ParamSpec("control_rate", 100.0, "controller rate, Hz", low=1.0, high=2000.0),
    ParamSpec("sim_rate", 500.0, "plant integration rate, Hz", low=1.0, high=20000.0),
    ParamSpec(
        "odom_rate",
        0.0,
        "plant: rate of the published odometry and flapping, Hz (a sensor's, e.g. an EKF's 100-400 Hz); "
        "0 = every plant step (sim_rate); else sim_rate / n with control_rate dividing it (a fresh "
        "odometry at every control instant)",
        low=0.0,
        high=20000.0,
    ),
    ParamSpec(
        "plant_model",
        "linear",
        "plant_sim and heli-lmi simulate: the simulated airframe, 'linear' (the model file's A, B, exact ZOH) or "
        "'nonlinear' (the 6-DOF model of its physical section about its hover trim, RK4 at sim_rate)",
        choices=("linear", "nonlinear"),
    ),
    ParamSpec(
        "trim_feedforward",
        False,
        "controller: add the nonlinear model's trim inputs at the reference velocity and fly the deviation from "
        "its trim attitude and flapping there (a trim map over trim_map_bounds, computed at start-up), beyond the "
        "design model's own steady state; needs tracked states u, v, w, psi",
    ),
    ParamSpec(
        "kinematic_compensation",
        False,
        "controller: cancel the rigid body's kinematic terms beyond their hover linearisation (the body axes "
        "turning under the velocity, gravity on the tilted axes, the Euler heading rate) through the collective "
        "and pedal and the pitch, roll and yaw rate the gains see, at the state the design closed loop predicts "
        "one transport delay on, the turn's -r u from the reference (runtime.kinematics); not in campaigns",
    ),
    ParamSpec(
        "trim_map_bounds",
        [10.0, 4.0, 4.0],
        "controller: half-widths of the trim map's grid of body velocities u, v, w (2 m/s spacing), m/s; 0 "
        "holds that velocity at 0 (the trims must exist: the grid's corner |(u, v, w)| at advance ratio <= 0.15, "
        "checked on the model file's rotor when trim_feedforward is on)",
        low=0.0,
        length=(3,),
    ),
    ParamSpec("state_timeout", 0.1, "state older than this triggers the failsafe command, s", low=1e-3, high=10.0),
    ParamSpec(
        "flapping_timeout", 0.1, "flapping older than this is replaced by the model estimate, s", low=1e-3, high=10.0
    ),
    ParamSpec(
        "failsafe_command",
        [0.0, 0.0, 0.0, 0.0],
        "command sent on stale state [lon lat col ped] (0 = hover trim)",
        low=-1.0,
        high=1.0,
        length=(len(INPUT_NAMES),),
    ),
    ParamSpec(
        "disturbance_std",
        0.0,
        "std of a white input disturbance added at the plant, per unit command",
        low=0.0,
        high=1.0,
    ),
    ParamSpec("seed", 0, "seed of the disturbance generator", low=0, high=2**31 - 1),
    # air and sensor disturbances of plant_sim and heli-lmi simulate (heli_lmi_ros.runtime.disturbances), all off
    ParamSpec(
        "wind_ned",
        [0.0, 0.0, 0.0],
        "plant: steady wind, the air mass's velocity north, east, down, m/s (linear plant: through A's velocity "
        "columns; nonlinear: air-relative velocity in every load)",
        low=-15.0,
        high=15.0,
        length=(3,),
    ),
    ParamSpec(
        "turbulence_level",
        "none",
        "plant: Dryden turbulence of MIL-F-8785C low altitude, W_20 = 15, 30, 45 kt for light, moderate, severe",
        choices=("none", "light", "moderate", "severe"),
    ),
    ParamSpec(
        "turbulence_w20",
        0.0,
        "plant: wind at 20 ft that sets the turbulence intensities, m/s; > 0 overrides turbulence_level",
        low=0.0,
        high=30.0,
    ),
    ParamSpec(
        "turbulence_altitude",
        10.0,
        "plant: altitude of the MIL-F-8785C low-altitude scale lengths and intensities, m (10-1000 ft)",
        low=3.048,
        high=304.8,
    ),
    ParamSpec(
        "turbulence_min_speed",
        1.0,
        "plant: floor of the gusts' convection speed (the steady wind's speed), m/s: the hover treatment of "
        "the frozen-turbulence field",
        low=0.1,
        high=20.0,
    ),
    ParamSpec("turbulence_seed", 0, "plant: seed of the turbulence", low=0, high=2**31 - 1),
    ParamSpec(
        "odom_noise_std",
        [0.0],
        "plant: std of white noise on each odometry message [u v w p q r phi theta psi], m/s, rad/s, rad "
        "(one value or one per channel)",
        low=0.0,
        high=10.0,
        length=(1, 9),
    ),
    ParamSpec(
        "odom_bias",
        [0.0],
        "plant: bias on the odometry [u v w p q r phi theta psi], m/s, rad/s, rad (one value or one per channel)",
        low=-10.0,
        high=10.0,
        length=(1, 9),
    ),
    ParamSpec("odom_noise_seed", 0, "plant: seed of the odometry noise", low=0, high=2**31 - 1),
    ParamSpec("duration", 20.0, "length of an embedded run or a scenario, s", low=0.01, high=3600.0),
    ParamSpec(
        "scenario", "paper", "step scenario: 'paper' (the paper's steps), a scenario YAML path, or '' (setpoints only)"
    ),
    ParamSpec(
        "engage_on_start",
        False,
        "reference: engage as soon as the gains and a valid odometry are in (simulation); false: hold (zero "
        "velocity, heading held) until the ~/engage service is called",
    ),
    ParamSpec(
        "initial_heading",
        0.0,
        "plant_sim: heading psi of the simulated vehicle at start, rad (NED: from north, clockwise)",
        low=-math.pi,
        high=math.pi,
    ),
    # ROS-only
    ParamSpec("publish_clock", False, "plant_sim: publish /clock from its own simulated time (for use_sim_time)"),
    ParamSpec("bag_path", "", "recorder: new bag directory; empty: heli_lmi_bag_<UTC time> in the working directory"),
    ParamSpec("flush_period", 1.0, "recorder: close the MCAP chunk and fsync this often, s", low=0.01, high=60.0),
    # uncertainty set and Monte-Carlo campaign (heli_lmi_ros.model.uncertainty, heli_lmi_ros.sim.campaign)
    ParamSpec(
        "uncertainty_groups",
        list(DEFAULT_GROUPS),
        "groups 'name:Key1,Key2,...' of model parameters sharing one relative scale factor (tau_f via 1/tau_f)",
    ),
    ParamSpec(
        "uncertainty_bounds",
        [0.0],
        "relative bound of each group's factor, in [0, 1) (one value or one per group; 0 = exact)",
        low=0.0,
        high=1.0,
    ),
    ParamSpec(
        "uncertainty_model_files",
        [""],
        "further model YAML files whose (A, B) span the polytope with model_file; '' entries are ignored",
    ),
    ParamSpec(
        "uncertainty_servo_omega",
        0.0,
        "relative bound delta of one factor s in [1 - delta, 1 + delta] on every servo's omega, in [0, 1) (0 = exact)",
        low=0.0,
        high=1.0,
    ),
    ParamSpec(
        "uncertainty_actuator_delay",
        [0.0, 0.0],
        "range [lo, hi] of the transport delay actuator_delay, s, lo <= actuator_delay <= hi, lo < hi; "
        "[0.0, 0.0] = exact",
        low=0.0,
        high=0.5,
        length=(2,),
    ),
    ParamSpec("campaign_samples", 1000, "campaign: number of models drawn inside the set", low=1, high=10_000_000),
    ParamSpec(
        "campaign_batch", 250, "campaign: samples per batch (one batched loop or dask task)", low=1, high=100_000
    ),
    # ROS integration: trigger, executor, odometry axes
    ParamSpec(
        "control_trigger",
        "timer",
        "controller: 'timer' (a command each 1/control_rate) or 'state' (a command on each state arrival; "
        "the timer then only watches for stale state)",
        choices=("timer", "state"),
    ),
    ParamSpec(
        "executor",
        "single_threaded",
        "controller: rclpy executor; 'multi_threaded' runs diagnostics and parameters beside the control "
        "callbacks; 'events' is rclpy.experimental.EventsExecutor (where the installed rclpy has it)",
        choices=("single_threaded", "multi_threaded", "events"),
    ),
    ParamSpec(
        "odom_frame_convention",
        "ned",
        "plant_sim: axes of the published odometry, 'ned' (odom_ned/base_link_frd) or 'enu' (REP-103 odom/base_link)",
        choices=("ned", "enu"),
    ),
)
SPEC_BY_NAME: dict[str, ParamSpec] = {s.name: s for s in SPECS}


def defaults() -> dict[str, Any]:
    """Every parameter at its default."""
    return {s.name: s.default for s in SPECS}


def validate(values: Mapping[str, Any], source: str = "<parameters>") -> dict[str, Any]:
    """Merge ``values`` over the defaults, checking each field and the cross-field rules."""
    out = defaults()
    for key, value in values.items():
        if key not in SPEC_BY_NAME:
            raise ConfigError(f"{source}: unknown parameter '{key}'; known: {sorted(SPEC_BY_NAME)}")
        try:
            out[key] = SPEC_BY_NAME[key].check(value)
        except ConfigError as exc:
            raise ConfigError(f"{source}: {exc}") from None
    try:
        check_consistency(out)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return out


def check_consistency(p: Mapping[str, Any], present: Collection[str] | None = None) -> None:
    """Cross-field rules that single-parameter ranges cannot express.

    ``present`` limits the rules to those whose parameters are all in it (a node checks only
    what it declares); None checks every rule.
    """

    def has(*names: str) -> bool:
        return present is None or all(n in present for n in names)

    n_ref = len(p["tracked_states"])
    if has("tracked_states") and len(set(p["tracked_states"])) != n_ref:
        raise ConfigError(f"'tracked_states' has duplicates: {p['tracked_states']}")
    for name in ("reference_bounds", "error_weight", "integral_weight", "reference_omega"):
        if has(name, "tracked_states") and len(p[name]) not in (1, n_ref):
            raise ConfigError(f"'{name}' must have 1 or {n_ref} (= len(tracked_states)) entries, got {len(p[name])}")
    if has("control_weight") and len(p["control_weight"]) not in (1, len(INPUT_NAMES)):
        raise ConfigError(f"'control_weight' must have 1 or {len(INPUT_NAMES)} entries, got {len(p['control_weight'])}")
    if has("feedforward_lags"):
        lags = p["feedforward_lags"]
        if lags[0] != 0.0 or any(b <= a for a, b in itertools.pairwise(lags)):
            raise ConfigError(f"'feedforward_lags' must start at 0.0 and increase, got {lags}")
    if has("tau1_min", "tau1_max") and p["tau1_min"] >= p["tau1_max"]:
        raise ConfigError(f"'tau1_min' ({p['tau1_min']}) must be < 'tau1_max' ({p['tau1_max']})")
    if has("mode", "tau1") and p["mode"] == "paper" and p["tau1"] <= 0.0:
        raise ConfigError("'tau1' must be > 0 in paper mode (the paper uses 14)")
    if has("sim_rate", "control_rate") and p["sim_rate"] < p["control_rate"]:
        raise ConfigError(f"'sim_rate' ({p['sim_rate']} Hz) must be >= 'control_rate' ({p['control_rate']} Hz)")
    if p["odom_rate"] != 0.0:
        for fast, slow in (("sim_rate", "odom_rate"), ("odom_rate", "control_rate")):
            if has(fast, slow):
                try:
                    rate_ratio(p[fast], p[slow], fast, slow)
                except ConfigError as exc:
                    raise ConfigError(f"{exc}; {_allowed_odom_rates(p, has)}") from None
    if has("design", "integral_weight_search") and p["design"] == "robust" and p["integral_weight_search"] != "scalar":
        # per channel, stage 1 would hold on the nominal model only: no common Lyapunov matrix by construction
        raise ConfigError(
            "'integral_weight_search' must be 'scalar' with design 'robust' (its stage 1 holds at every vertex "
            f"for one q), got '{p['integral_weight_search']}'"
        )
    if has("design", "design_model") and p["design"] == "robust" and p["design_model"] != "packaged":
        raise ConfigError(
            "'design_model' must be 'packaged' with design 'robust' (its uncertainty set scales the model file's "
            f"derivatives), got '{p['design_model']}'"
        )
    # the trim map schedules the body velocities and the heading (model.trim.MAP_AXES and psi), one per command
    scheduled = {"u", "v", "w", "psi"}
    if has("trim_feedforward", "tracked_states") and p["trim_feedforward"] and set(p["tracked_states"]) != scheduled:
        raise ConfigError(
            f"'trim_feedforward' needs 'tracked_states' {sorted(scheduled)} in any order (the trim map's body "
            f"velocities and the heading), got {p['tracked_states']}"
        )
    if has("uncertainty_groups", "uncertainty_bounds"):
        parse_groups(p["uncertainty_groups"], p["uncertainty_bounds"])
    if has("uncertainty_servo_omega", "uncertainty_actuator_delay", "servo_omega", "actuator_delay"):
        actuator_uncertainty(p)


def rate_ratio(fast: float, slow: float, fast_name: str = "sim_rate", slow_name: str = "control_rate") -> int:
    """Return the whole number of ``fast`` periods in one ``slow`` period (rates in Hz), or raise ConfigError.

    Lock step needs the rates to divide exactly; the message names both fields.
    """
    ratio = fast / slow
    if abs(ratio - round(ratio)) > 1e-9 * ratio:
        raise ConfigError(f"'{fast_name}' ({fast} Hz) must be an integer multiple of '{slow_name}' ({slow} Hz)")
    return round(ratio)


def _allowed_odom_rates(p: Mapping[str, Any], has: Callable[..., bool]) -> str:
    """Word the ``odom_rate`` values the present rates allow, for a refusal's message."""
    if has("sim_rate", "control_rate"):
        try:
            n_sub = rate_ratio(p["sim_rate"], p["control_rate"])
        except ConfigError:
            return "no 'odom_rate' but 0 (every plant step) while 'sim_rate' is not a multiple of 'control_rate'"
        rates = [p["control_rate"] * d for d in range(1, n_sub + 1) if n_sub % d == 0]
        return f"'odom_rate' must be 0 (every plant step) or one of {rates} Hz"
    if has("sim_rate"):
        return f"'odom_rate' must be 0 (every plant step) or {p['sim_rate']} Hz / n for a whole n"
    return f"'odom_rate' must be 0 (every plant step) or n x {p['control_rate']} Hz for a whole n"


def odom_every(p: Mapping[str, Any]) -> int:
    """Return the plant steps per published odometry (and flapping) message: ``sim_rate / odom_rate``, 1 for 0."""
    return 1 if p["odom_rate"] == 0.0 else rate_ratio(p["sim_rate"], p["odom_rate"], "sim_rate", "odom_rate")


#: The parameters of the actuator model (heli_lmi_ros.model.actuators.from_params).
ACTUATOR_PARAMS = ("servo_omega", "servo_damping", "servo_rate_limit", "actuator_delay", "computation_delay")
#: Every parameter a synthesis reads: the design, its loop that flies (actuators, rate, trigger) and the
#: margin requirements its certificates are checked against (synthesis_node's, a gains file's record).
DESIGN_PARAMS = (
    "model_file",
    "mode",
    "tau1",
    "tau1_min",
    "tau1_max",
    "invariant_scale",
    "lambda_split",
    "reference_bounds",
    "tracked_states",
    "error_weight",
    "integral_weight",
    "control_weight",
    "solver",
    "design",
    "design_model",
    "authority_margin",
    "integral_weight_search",
    "reference_omega",
    "feedforward_lags",
    "sampled_control_weight",
    *ACTUATOR_PARAMS,
    "control_rate",
    "control_trigger",
    "margin_gain_db",
    "margin_phase_deg",
    "margin_disk_gain_db",
    "margin_delay",
    "uncertainty_groups",
    "uncertainty_bounds",
    "uncertainty_model_files",
    "uncertainty_servo_omega",
    "uncertainty_actuator_delay",
)


def per_reference(values: list[float], p: int) -> np.ndarray:
    """Broadcast a 1- or p-element list to shape (p,)."""
    return np.full(p, values[0]) if len(values) == 1 else np.asarray(values, dtype=float)


def reference_R(p_values: Mapping[str, Any]) -> np.ndarray:
    """R = diag(1 / b^2) from ``reference_bounds`` (eq. 7, 25)."""
    b = per_reference(p_values["reference_bounds"], len(p_values["tracked_states"]))
    return np.diag(1.0 / b**2)


class RosYamlLoader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2 floats, as ROS 2's parameter file parser reads them.

    YAML 1.1 (PyYAML's default) needs a dot in a float, so ``1e-3`` would be the string
    '1e-3'; rcl_yaml_param_parser reads every plain scalar that ``strtod`` accepts as a double.
    Integers stay integers (``100`` is an INTEGER parameter in ROS too).
    """


class RosYamlDumper(yaml.SafeDumper):
    """PyYAML's safe dumper that quotes every string :class:`RosYamlLoader` would read as a number.

    A dumper quotes a string whose plain form its own resolvers would type otherwise; PyYAML's do not
    take ``0E0`` for a float, so ``yaml.safe_dump`` writes it bare and ROS 2 reads back the double 0.0.
    """


# Copy the resolver lists before adding to them: add_implicit_resolver copies the dict shallowly,
# so appending would change yaml.SafeLoader (yaml.SafeDumper) itself.
for _cls in (RosYamlLoader, RosYamlDumper):
    _cls.yaml_implicit_resolvers = {k: list(v) for k, v in _cls.yaml_implicit_resolvers.items()}
    _cls.add_implicit_resolver(
        "tag:yaml.org,2002:float",
        re.compile(r"^[-+]?[0-9]+(?:\.[0-9]*)?[eE][-+]?[0-9]+$"),
        list("-+0123456789"),
    )


def load_config(path: str | Path | None) -> dict[str, Any]:
    """Read a ``ros__parameters`` YAML file (all node sections merged, ``/**`` first) and validate it.

    Scalars are typed as ROS 2 types them (:class:`RosYamlLoader`), so a file accepted here is
    accepted by the nodes and a file refused here is refused by them.
    """
    if path is None:
        return validate({})
    path = Path(path)
    try:
        data = yaml.load(path.read_text(encoding="utf-8"), Loader=RosYamlLoader)  # a SafeLoader subclass
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    except yaml.YAMLError as exc:
        raise ConfigError(yaml_error_line(path, exc)) from None
    if data is None:
        return validate({}, str(path))
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a config file must be a mapping of node names to 'ros__parameters'")
    merged: dict[str, Any] = {}
    for node in sorted(data, key=lambda k: k != "/**"):
        section = data[node]
        if (
            not isinstance(section, dict)
            or set(section) != {"ros__parameters"}
            or not isinstance(section["ros__parameters"], dict)
        ):
            raise ConfigError(f"{path}: section '{node}' must contain only a 'ros__parameters' mapping")
        merged.update(section["ros__parameters"])
    return validate(merged, str(path))
