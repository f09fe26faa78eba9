"""Certificates of the loop that flies: stability, authority, tracking and margins, on the sampled loop.

Computed from K and L alone on :func:`heli_lmi_ros.certify.sampled.flying_loop`: the true airframe with its servos
and delays, sampled at the control rate, and the controller as it runs (its replica of the servo and delay
states, its forward-Euler integrator).  Margins are taken at the actuator inputs (the loop broken where the
command enters the delay line), as MIL-F-9490D asks: loop at a time with the other loops closed, the
multiloop disk margin, and the extra common input delay the loop tolerates beyond the modelled one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from heli_lmi_ros.certify.continuous import frequency_response
from heli_lmi_ros.certify.margins import disk_margin, first_instability, loop_at_a_time
from heli_lmi_ros.certify.sampled import FlyingLoop, flying_loop, spectral_radius, step_set
from heli_lmi_ros.model.actuators import ActuatorModel
from heli_lmi_ros.model.hover import HeliModel

#: Extra delay searched for the delay margin, s, and the scan step (bisected below it): 5 times the default
#: requirement; a loop stable over it all reports the end of the range as a lower bound.
DELAY_SEARCH = (0.0, 0.1, 0.005)
#: Resolution of the delay margin, s.
DELAY_TOL = 1e-4
#: Frequencies of :func:`margin_estimates`: log-spaced from this, rad/s, to the Nyquist frequency.
ESTIMATE_GRID = (1e-2, 600)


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
    """The loop that flies: airframe, actuators, sampling, and the margin requirements.

    ``actuator`` is the one the controller knows (its replica's, a sampled design's); ``plant_actuator``, when
    given, the true one it flies with (a corner or a sample of the actuator's uncertainty).
    """

    model: HeliModel
    actuator: ActuatorModel
    Ts: float
    requirements: MarginRequirements
    replica: bool  # the controller holds servo and delay states (a sampled design); False: K on [x; xi]
    plant_actuator: ActuatorModel | None = None

    @property
    def true_actuator(self) -> ActuatorModel:
        """The actuator the loop flies with (``plant_actuator``, else the known one)."""
        return self.actuator if self.plant_actuator is None else self.plant_actuator

    def loop(
        self, K: np.ndarray, L: np.ndarray, C_t: np.ndarray, extra_delay: float = 0.0, lags: tuple[int, ...] = (0,)
    ) -> FlyingLoop:
        """:func:`sampled.flying_loop` with ``extra_delay`` added to the true plant's delay, s."""
        true = self.true_actuator
        plant = replace(true, actuator_delay=true.actuator_delay + extra_delay)
        return flying_loop(self.model, plant, self.actuator if self.replica else None, self.Ts, C_t, K, L, lags)

    def feedback(self, K: np.ndarray, C_t: np.ndarray, extra_delay: float = 0.0) -> FlyingLoop:
        """Close the loop with K alone (no reference): what the margins see, since L acts outside the loop."""
        return self.loop(K, np.zeros((K.shape[0], C_t.shape[0])), C_t, extra_delay)


def _return_ratio(loop: FlyingLoop) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(A, B, C, D)`` of the return ratio ``-C (zI - A)^-1 B`` at the actuator inputs (margins' sign)."""
    return loop.A, loop.B, -loop.C, np.zeros((loop.C.shape[0],) * 2)


def margins(spec: FlyingSpec, K: np.ndarray, C_t: np.ndarray) -> dict[str, Any]:
    """Loop-at-a-time and disk margins at the actuator inputs, and the extra common delay tolerated, s."""
    A, B, C, D = _return_ratio(spec.feedback(K, C_t))
    names = spec.model.input_names
    per_input = dict(zip(names, loop_at_a_time(A, B, C, D, spec.Ts), strict=True))
    disk = disk_margin(A, B, C, D, spec.Ts)
    lo, hi, step = DELAY_SEARCH
    extra = first_instability(lambda d: spectral_radius(spec.feedback(K, C_t, d).closed), lo, hi, step, DELAY_TOL)
    return {
        "loop_at_a_time": per_input,
        "disk": disk,
        "extra_delay_s": min(extra, hi),
        "extra_delay_is_lower_bound": math.isinf(extra),  # stable over the whole searched range
        "break_point": "actuator inputs",
    }


def margin_estimates(spec: FlyingSpec, K: np.ndarray, C_t: np.ndarray) -> dict[str, float]:
    """Grid estimates of the margins of :func:`margins` (min over inputs), cheap enough for a design search.

    From the response on ESTIMATE_GRID: with ``S = (I + L)^-1``, channel i's return ratio with the other
    loops closed is ``1 / S_ii - 1``; its phase margin at the ``|.| = 1`` crossings and gain margins at the
    real-axis crossings; the disk margin from the unstructured bound ``alpha = 1 / max sigma(S - I/2)``
    (a lower bound of the mu-based one); the delay requirement by the spectral radius at it.  Not a
    certificate: the design's certificates are :func:`margins`.
    """
    A, B, C, _ = _return_ratio(spec.feedback(K, C_t))
    m = B.shape[1]
    w = np.geomspace(ESTIMATE_GRID[0], math.pi / spec.Ts, ESTIMATE_GRID[1])
    S = np.linalg.inv(np.eye(m) + frequency_response(A, B, C, np.exp(1j * w * spec.Ts)))
    Li = 1.0 / np.diagonal(S, axis1=1, axis2=2) - 1.0  # (nw, m)
    pm, up, down = math.inf, math.inf, -math.inf
    for i in range(m):
        li = Li[:, i]
        cross = np.flatnonzero(np.diff(np.sign(np.abs(li) - 1.0)))
        if cross.size:
            pm = min(pm, float(np.degrees(np.abs(np.angle(-li[cross]))).min()))
        real = np.flatnonzero((np.diff(np.sign(li.imag)) != 0) & (li.real[:-1] < 0.0))
        k = -1.0 / li.real[real]
        up = min(up, *(20 * math.log10(v) for v in k if v > 1.0), math.inf)
        down = max(down, *(20 * math.log10(v) for v in k if 0.0 < v < 1.0), -math.inf)
    alpha = 1.0 / float(np.linalg.norm(S - 0.5 * np.eye(m), ord=2, axis=(1, 2)).max())
    disk = 20 * math.log10((2.0 + alpha) / (2.0 - alpha)) if alpha < 2.0 else math.inf
    rho_delay = spectral_radius(spec.feedback(K, C_t, spec.requirements.delay).closed)
    return {"gain_up_db": up, "gain_down_db": down, "phase_deg": pm, "disk_gain_db": disk, "rho_at_delay": rho_delay}


def certificates(
    spec: FlyingSpec,
    K: np.ndarray,
    L: np.ndarray,
    C_t: np.ndarray,
    R: np.ndarray,
    omega: np.ndarray,
    lags: tuple[int, ...] = (0,),
) -> dict[str, Any]:
    """Every certificate of the loop that flies, JSON-ready (``margins`` only on a stable loop)."""
    loop = spec.loop(K, L, C_t, lags=lags)
    rho = spectral_radius(loop.closed)
    out: dict[str, Any] = {
        "control_rate_hz": 1.0 / spec.Ts,
        "delay_s": spec.true_actuator.delay,
        "actuators": spec.true_actuator.describe(),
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
        margins=margins(spec, K, C_t),
    )
    return out


def checks(spec: FlyingSpec, c: dict[str, Any], authority: float) -> dict[str, dict[str, Any]]:
    """Compare the flying-loop certificates with what ``certified`` requires: ``{name: {passed, value, limit}}``.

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


def corner_certificates(
    spec: FlyingSpec,
    corners: Sequence[tuple[str, ActuatorModel]],
    delay_range: tuple[float, float] | None,
    K: np.ndarray,
    L: np.ndarray,
    C_t: np.ndarray,
    R: np.ndarray,
    omega: np.ndarray,
    lags: tuple[int, ...],
    authority: float,
) -> dict[str, Any]:
    """Certify the loop that flies at each actuator corner (nominal airframe, the controller's replica nominal).

    Every corner gets :func:`certificates` and :func:`checks`.  With a delay range ``(lo, hi)``, each corner
    at ``lo`` also gets ``flying_delay_range_covered``: its extra-delay margin (the first instability of the
    scan of :data:`DELAY_SEARCH`, bisected) must reach ``hi - lo + requirements.delay``, which then covers the
    range's transport delays with the required margin beyond it, at that corner's servo bandwidth, as far as
    the delay margin itself does (a window of instability narrower than the scan's step could be missed).
    The servo bandwidth between its corners is not covered (the loop is not multi-affine in it): the corners
    are checks there.

    Returns
    -------
    dict
        ``corners`` {label: {actuators, spectral_radius, checks}}, ``worst`` {check: {passed, value, limit,
        corner}} (a failed corner's value furthest past its limit, else the one closest to it),
        ``all_passed``, ``covers``.
    """
    rows: dict[str, dict[str, Any]] = {}
    for label, act in corners:
        corner = replace(spec, plant_actuator=act)
        c = certificates(corner, K, L, C_t, R, omega, lags)
        chk = checks(corner, c, authority)
        if delay_range is not None and act.actuator_delay == delay_range[0] and c["stable"]:
            need = delay_range[1] - delay_range[0] + spec.requirements.delay
            extra = c["margins"]["extra_delay_s"]
            chk["flying_delay_range_covered"] = {"passed": bool(extra >= need), "value": extra, "limit": need}
        rows[label] = {"actuators": c["actuators"], "spectral_radius": c["spectral_radius"], "checks": chk}
    worst: dict[str, dict[str, Any]] = {}
    for label, row in rows.items():
        for name, chk in row["checks"].items():
            # signed distance to the limit: negative when failed, so the smallest is the worst corner
            gap = abs(chk["value"] - chk["limit"]) * (1.0 if chk["passed"] else -1.0)
            if name not in worst or gap < worst[name]["gap"]:
                worst[name] = {**chk, "corner": label, "gap": gap}
    for w in worst.values():
        del w["gap"]
    return {
        "corners": rows,
        "worst": worst,
        "all_passed": all(w["passed"] for w in worst.values()),
        "covers": (
            "the actuator corners at the nominal airframe; the delay range exactly at each servo corner where "
            "flying_delay_range_covered passed; the servo bandwidth between its corners: checked at them only"
        ),
    }
