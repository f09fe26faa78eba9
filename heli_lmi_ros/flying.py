"""Certificates of the loop that flies: stability, authority, tracking and margins, on the sampled loop.

Computed from K and L alone on :func:`heli_lmi_ros.sampled.flying_loop`: the true airframe with its servos
and delays, sampled at the control rate, and the controller as it runs (its replica of the servo and delay
states, its forward-Euler integrator).  Margins are taken at the actuator inputs (the loop broken where the
command enters the delay line), as MIL-F-9490D asks: loop at a time with the other loops closed, the
multiloop disk margin, and the extra common input delay the loop tolerates beyond the modelled one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from heli_lmi_ros.actuators import ActuatorModel
from heli_lmi_ros.margins import disk_margin, first_instability, loop_at_a_time
from heli_lmi_ros.model import HeliModel
from heli_lmi_ros.sampled import FlyingLoop, flying_loop, spectral_radius, step_set

#: Extra delay searched for the delay margin, s, and the scan step.
DELAY_SEARCH = (0.0, 0.25, 0.002)


@dataclass(frozen=True)
class MarginRequirements:
    """What ``certified`` asks of the margins (MIL-F-9490D / SAE AS94900 defaults).

    Attributes
    ----------
    gain_db : float
        Loop-at-a-time gain margin, both ways, dB.
    phase_deg : float
        Loop-at-a-time phase margin, deg.
    disk_gain_db : float
        Multiloop disk gain margin, dB.
    delay : float
        Extra common input delay, s.
    """

    gain_db: float = 6.0
    phase_deg: float = 45.0
    disk_gain_db: float = 6.0
    delay: float = 0.02


@dataclass(frozen=True)
class FlyingSpec:
    """The loop that flies: airframe, actuators, sampling, and the margin requirements."""

    model: HeliModel
    actuator: ActuatorModel
    Ts: float
    requirements: MarginRequirements
    replica: bool  # the controller holds servo and delay states (a sampled design); False: K on [x; xi]

    def loop(self, K: np.ndarray, L: np.ndarray, C_t: np.ndarray, extra_delay: float = 0.0) -> FlyingLoop:
        """:func:`sampled.flying_loop` with ``extra_delay`` added to the true plant's delay, s."""
        plant = replace(self.actuator, actuator_delay=self.actuator.actuator_delay + extra_delay)
        return flying_loop(self.model, plant, self.actuator if self.replica else None, self.Ts, C_t, K, L)


def margins(spec: FlyingSpec, K: np.ndarray, L: np.ndarray, C_t: np.ndarray) -> dict[str, Any]:
    """Loop-at-a-time and disk margins at the actuator inputs, and the extra delay tolerated.

    The return ratio at the actuator inputs is ``L(z) = -C (zI - A)^-1 B`` of the open :class:`FlyingLoop`
    (negative-feedback convention of :mod:`heli_lmi_ros.margins`).
    """
    loop = spec.loop(K, L, C_t)
    A, B, C, D = loop.A, loop.B, -loop.C, np.zeros((loop.C.shape[0],) * 2)
    names = spec.model.input_names
    per_input = dict(zip(names, loop_at_a_time(A, B, C, D, spec.Ts), strict=True))
    disk = disk_margin(A, B, C, D, spec.Ts)
    lo, hi, step = DELAY_SEARCH
    extra = first_instability(lambda d: spectral_radius(spec.loop(K, L, C_t, d).closed), lo, hi, step, spec.Ts * 1e-3)
    return {"loop_at_a_time": per_input, "disk": disk, "extra_delay_s": extra, "break_point": "actuator inputs"}


def certificates(
    spec: FlyingSpec, K: np.ndarray, L: np.ndarray, C_t: np.ndarray, R: np.ndarray, omega: np.ndarray
) -> dict[str, Any]:
    """Every certificate of the loop that flies, JSON-ready (``margins`` only on a stable loop)."""
    loop = spec.loop(K, L, C_t)
    rho = spectral_radius(loop.closed)
    out: dict[str, Any] = {
        "control_rate_hz": 1.0 / spec.Ts,
        "delay_s": spec.actuator.delay,
        "actuators": spec.actuator.describe(),
        "spectral_radius": rho,
        "stable": bool(rho < 1.0),
        # the continuous-time decay rate a spectral radius rho at period Ts means
        "decay_rate": -math.log(rho) / spec.Ts if 0.0 < rho < 1.0 else (math.inf if rho == 0.0 else 0.0),
    }
    if not out["stable"]:
        return out
    ss = step_set(loop, R, omega, C_t)
    out.update(
        step_set_command=ss.command.tolist(),
        step_set_servo=ss.servo.tolist(),
        step_set_servo_rate=ss.servo_rate.tolist(),
        step_set_bound=ss.bound.tolist(),
        step_set_t_peak=ss.t_peak.tolist(),
        step_set_horizon_s=ss.horizon,
        tracking_ise=ss.ise.tolist(),
        tracking_peak_error=ss.peak_error.tolist(),
        margins=margins(spec, K, L, C_t),
    )
    return out


def checks(spec: FlyingSpec, c: dict[str, Any], authority: float) -> dict[str, dict[str, Any]]:
    """The flying-loop checks ``{name: {passed, value, limit}}`` that ``certified`` requires.

    ``authority``: the limit of the step-set worst command and servo output (the tracking design's
    ``authority_margin``; 1 for the designs that claim saturation-free steps).
    """

    def check(value: float, limit: float, at_most: bool = True, strict: bool = False) -> dict[str, Any]:
        ok = (value < limit if strict else value <= limit) if at_most else value >= limit
        return {"passed": bool(ok), "value": float(value), "limit": float(limit)}

    out = {"flying_stable": check(c["spectral_radius"], 1.0, strict=True)}
    if not c["stable"]:
        return out
    out["flying_step_set_within_authority"] = check(max(c["step_set_bound"]), authority)
    limits = spec.actuator.rate_limit
    if np.any(limits > 0.0):
        used = np.asarray(c["step_set_servo_rate"])[limits > 0.0] / limits[limits > 0.0]
        out["flying_servo_rate_within_limit"] = check(float(used.max()), 1.0)
    req, mg = spec.requirements, c["margins"]
    lat = mg["loop_at_a_time"].values()
    out["gain_margin_up"] = check(min(v["gain_margin_up_db"] for v in lat), req.gain_db, at_most=False)
    out["gain_margin_down"] = check(max(v["gain_margin_down_db"] for v in lat), -req.gain_db)
    out["phase_margin"] = check(min(v["phase_margin_deg"] for v in lat), req.phase_deg, at_most=False)
    out["disk_gain_margin"] = check(mg["disk"]["gain_margin_db"], req.disk_gain_db, at_most=False)
    out["extra_delay_margin"] = check(mg["extra_delay_s"], req.delay, at_most=False)
    return out
