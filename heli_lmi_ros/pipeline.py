"""From validated parameters to a certified controller: model, augmentation, SDP, certificates.

Every design is certified on the loop that flies (:mod:`heli_lmi_ros.certify.flying`: servos, delays, the sampled
rate, margins) besides its own claims.  With a non-ideal actuator model the tracking design itself is made on
that loop (:func:`heli_lmi_ros.certify.sampled.design_system`); with ideal actuators and no delay the continuous
design of eq. 2-5 is unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from heli_lmi_ros.certify import flying, sampled
from heli_lmi_ros.certify.continuous import HINF_RTOL, certify, closed_loop, failed_checks
from heli_lmi_ros.core.augmentation import TrackingSystem, augment
from heli_lmi_ros.core.reference import omega_vector
from heli_lmi_ros.design.hinf import SynthesisConfig, synthesize
from heli_lmi_ros.design.margin_search import margin_weight, meets_margins
from heli_lmi_ros.design.result import Status, SynthesisResult
from heli_lmi_ros.design.robust_checks import robust_certificates, vertex_systems
from heli_lmi_ros.design.tracking import SampledStateFeedback, TrackingConfig, synthesize_tracking
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model import uncertainty
from heli_lmi_ros.model.actuators import EXACT, ActuatorUncertainty
from heli_lmi_ros.model.actuators import from_params as actuator_from_params
from heli_lmi_ros.model.actuators import uncertainty_from_params as actuator_uncertainty
from heli_lmi_ros.model.hover import HeliModel
from heli_lmi_ros.model.trim import design_model_from_params
from heli_lmi_ros.settings import per_reference, reference_R


@dataclass(frozen=True)
class Design:
    """Everything a synthesis run depends on.

    Attributes
    ----------
    model : HeliModel
    system : TrackingSystem
    config : SynthesisConfig
    R : ndarray, shape (p, p)
        Reference set of eq. 7.
    omega : ndarray, shape (p,)
        Reference-model bandwidths, rad/s.
    tracking : TrackingConfig or None
        Certified mode with ``design: tracking`` or ``robust``: the tracking design's settings (None: the H-inf SDP).
    vertices : tuple of HeliModel
        ``design: robust``: the vertex models of the uncertainty set (empty: nominal design).
    loop : FlyingSpec or None
        The loop that flies (actuators, rate, margin requirements); None: the design model's loop only.
    actuator_uncertainty : ActuatorUncertainty
        The actuator's uncertain groups: the loop that flies is certified at their corners too.
    """

    model: HeliModel
    system: TrackingSystem
    config: SynthesisConfig
    R: np.ndarray
    omega: np.ndarray
    tracking: TrackingConfig | None = None
    vertices: tuple[HeliModel, ...] = ()
    loop: flying.FlyingSpec | None = None
    actuator_uncertainty: ActuatorUncertainty = EXACT

    @property
    def sampled(self) -> bool:
        """The design model is the sampled loop that flies (the gains weigh its servo and delay states)."""
        return self.system.Ts > 0.0


#: Search range and start of the sampled design's integral weight q (:func:`margin_weight`).
SAMPLED_INTEGRAL_RANGE, SAMPLED_INITIAL_WEIGHT = (0.01, 100.0), 3.0


def build_design(p: Mapping[str, Any]) -> Design:
    """Build the design problem from parameters already checked by :func:`settings.validate`."""
    model = design_model_from_params(p)
    n_ref, m = len(p["tracked_states"]), model.B.shape[1]
    # settings allow one value or one per channel; per_reference broadcasts, the cores check sizes
    weights = (
        per_reference(p["error_weight"], n_ref),
        per_reference(p["integral_weight"], n_ref),
        per_reference(p["control_weight"], m),
    )
    actuator = actuator_from_params(p, m)
    Ts = 1.0 / p["control_rate"]
    on_flying_loop = p["mode"] == "certified" and p["design"] == "tracking" and not actuator.is_ideal
    if p["mode"] == "certified" and p["design"] == "robust" and not actuator.is_ideal:
        raise ConfigError(
            "design 'robust' is made on the ideal loop only: set servo_omega: [0.0], actuator_delay: 0.0 and "
            "computation_delay: 0.0 (its certificates then still cover the sampled loop at control_rate)"
        )
    if on_flying_loop:
        system = sampled.design_system(model, actuator, Ts, tuple(p["tracked_states"]), *weights)
    else:
        system = augment(model, p["tracked_states"], *weights)
    requirements = flying.MarginRequirements(
        p["margin_gain_db"], p["margin_phase_deg"], p["margin_disk_gain_db"], p["margin_delay"]
    )
    spec = flying.FlyingSpec(model, actuator, Ts, requirements, replica=on_flying_loop)
    R = reference_R(p)
    config = SynthesisConfig(
        mode=p["mode"],
        R=R,
        tau1=p["tau1"] if p["tau1"] > 0.0 else None,
        tau1_range=(p["tau1_min"], p["tau1_max"]),
        invariant_scale=p["invariant_scale"],
        lambda_split=p["lambda_split"],
        solver=p["solver"],
        fallback_solvers=("CLARABEL",) if p["solver"] == "SCS" else ("SCS",),
    )
    tracking = (
        TrackingConfig(
            authority_margin=p["authority_margin"], weight_search=p["integral_weight_search"], solver=config.solver
        )
        if p["mode"] == "certified" and p["design"] in ("tracking", "robust")
        else None
    )
    if on_flying_loop:
        tracking = replace(
            tracking,
            control_weight=per_reference(p["sampled_control_weight"], m),
            integral_range=SAMPLED_INTEGRAL_RANGE,
            initial_weight=SAMPLED_INITIAL_WEIGHT,
            lags=tuple(dict.fromkeys(round(t / Ts) for t in p["feedforward_lags"])),  # in periods, merged
        )
    robust = p["mode"] == "certified" and p["design"] == "robust"
    vertices = tuple(uncertainty.from_params(p, model).vertices()) if robust else ()
    omega = omega_vector(per_reference(p["reference_omega"], n_ref), n_ref)
    return Design(model, system, config, R, omega, tracking, vertices, spec, actuator_uncertainty(p))


def assess(gains: SynthesisResult, certificates: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Each guarantee the design states, re-computed: ``{name: {passed, value, limit}}``.

    The checks are :mod:`heli_lmi_ros.certify.continuous`'s.

    The H-inf and paper SDPs state an L2-gain level and saturation-free steps: ``gamma_upper_bound``
    compares gamma with ``||T_rz||inf (1 + 2 HINF_RTOL)``, the largest value the true norm can take
    given the Hamiltonian iteration's relative accuracy.  The tracking design states no gamma (its
    ``gamma`` is the computed norm) but a decay rate and the step-set worst case within
    ``authority_margin``.
    """
    c = certificates

    def check(value: float, limit: float, strict: bool = False) -> dict[str, Any]:
        passed = value < limit if strict else value <= limit
        return {"passed": bool(passed), "value": float(value), "limit": float(limit)}

    checks = {"hurwitz": check(c["max_real_eig"], 0.0, strict=True)}
    if gains.design in ("tracking", "robust", "lqi"):
        # max Re(eig) <= -alpha is the decay-rate claim of the stage-1 LMI (the LQI claims alpha = 0)
        checks["decay_rate"] = check(c["max_real_eig"], -gains.decay_rate)
        checks["step_set_within_authority"] = check(max(c["step_set_bound"]), gains.authority_margin)
    else:
        checks["gamma_upper_bound"] = check(c["hinf_norm"] * (1.0 + 2.0 * HINF_RTOL), float(gains.gamma))
        checks["step_set_saturation_free"] = check(max(c["step_set_bound"]), 1.0)
    if "ellipsoid_invariance_margin" in c:
        checks["ellipsoid_invariant"] = check(c["ellipsoid_invariance_margin"], 0.0, strict=True)
        checks["ellipsoid_saturation_free"] = check(max(c["ellipsoid_bound"]), 1.0)
    return checks


def run_synthesis(design: Design, arbitrary_references: bool = True) -> tuple[SynthesisResult, dict[str, Any] | None]:
    """Solve the SDP, verify its point, compute every certificate from K and L, and decide the status.

    Certified mode: "certified" only when every check of :func:`assess` passed, otherwise
    "uncertified" with the failed checks in ``reason`` (``SynthesisResult.ok`` is then False: nothing to
    publish).  Paper mode: "optimal" (verified point, Hurwitz); the paper claims that fail are
    named in ``reason``.  The checks are in ``certificates["checks"]``.

    ``design: robust``: also every certificate at every vertex (``certificates["vertex_certificates"]``,
    :func:`robust_design.robust_certificates`); a failed vertex check makes the status "uncertified".

    Returns
    -------
    gains : SynthesisResult
    certificates : dict or None
        None when synthesis gave no point.
    """
    if design.tracking is not None and design.sampled:
        gains = flying_tracking(design)
    elif design.tracking is not None:
        vertices = vertex_systems(design.system, design.vertices)
        gains = synthesize_tracking(design.system, design.R, design.omega, design.tracking, vertices)
    else:
        gains = synthesize(design.system, design.config)
    if not gains.ok:
        return gains, None
    return certify_gains(design, gains, arbitrary_references)


#: Rounds of :func:`flying_tracking`: each scales the stage-1 control weights by WEIGHT_FACTOR.
WEIGHT_ROUNDS, WEIGHT_FACTOR = 4, 1.5


def flying_tracking(design: Design) -> SynthesisResult:
    """Run the tracking design on the sampled loop that flies: margins first, then the tracking.

    Stage 1 (:class:`tracking_design.SampledStateFeedback`, the Riccati optimum of the stage-1 cost on the
    sampled design model, servo and delay states included) takes the largest integral weight whose
    gains meet the margin requirements (:func:`margin_weight`, judged by :func:`meets_margins`); stage 2
    is the FIR feedforward under the authority cones, stage 3 holds the loop's rigorous step-set bound
    (servo outputs between samples included) to ``authority_margin`` and the servo rates to their limits.
    Where no integral weight meets the margins, the control weights rise by WEIGHT_FACTOR and the search
    runs again (at most WEIGHT_ROUNDS);
    after the last round the smallest integral weight is taken.  The certificates then decide, as for any
    design, and name the margins that fail.
    """
    spec, sys, cfg = design.loop, design.system, design.tracking
    C_t = sys.C_t[:, : spec.model.A.shape[0]]

    limited = spec.actuator.rate_limit > 0.0

    def bound(s: TrackingSystem, K: np.ndarray, L: np.ndarray) -> float:
        ss = sampled.step_set(spec.loop(K, L, C_t, lags=cfg.lags), design.R, design.omega, C_t)
        used = float(ss.bound.max())
        if limited.any():  # a servo rate limit, as a share of the authority: stage 3 tightens for both
            rate = float((ss.servo_rate[limited] / spec.actuator.rate_limit[limited]).max())
            used = max(used, cfg.authority_margin * rate)
        return used

    def stage1(lmi: SampledStateFeedback) -> tuple[float, np.ndarray, Any, str, int] | None:
        return margin_weight(lmi, lambda K: meets_margins(spec, K, C_t), cfg.initial_weight, cfg.integral_range)

    def smallest(lmi: SampledStateFeedback) -> tuple[float, np.ndarray, Any, str, int] | None:
        q = cfg.integral_range[0]
        K, P, status = lmi.solve(q)
        return None if K is None else (q, K, P, status, 1)

    w = np.asarray(cfg.control_weight, dtype=float)
    history = []
    for _ in range(WEIGHT_ROUNDS):
        gains = synthesize_tracking(
            sys, design.R, design.omega, replace(cfg, control_weight=w), step_bound=bound, stage1=stage1
        )
        history.append({"control_weight": w.tolist(), "found": gains.ok})
        if gains.ok or not gains.stage1_failed:
            break
        w = w * WEIGHT_FACTOR
    else:  # no weight met the margins: the gentlest gains, for the certificates to report how far they fall short
        w = w / WEIGHT_FACTOR
        gains = synthesize_tracking(
            sys, design.R, design.omega, replace(cfg, control_weight=w), step_bound=bound, stage1=smallest
        )
        gains = gains.reported(
            margin_search="no integral weight met the margin estimates: the smallest in range is used"
        )
    gains = gains.reported(control_weight=history[-1]["control_weight"], control_weight_search=history)
    return replace(gains, lags=cfg.lags)


def certify_gains(
    design: Design, gains: SynthesisResult, arbitrary_references: bool = True
) -> tuple[SynthesisResult, dict[str, Any]]:
    """Every certificate of ``gains.K``, ``gains.L`` on the design's loop and on the loop that flies, and the status.

    Returns the result with its status decided (:func:`decide_status`) and the certificates.  Also the
    entry point for gains made elsewhere (a gains file): ``gains`` then carries the design's claims
    (``design``, ``decay_rate``, ``authority_margin``) and, for the H-inf and paper designs, its ``gamma``
    and ``X``.  A sampled design's own certificates are those of the loop that
    flies (:func:`sampled_certificates`); any other design keeps its continuous ones (:func:`certify.certify`).
    """
    sys = design.system
    C_t = sys.C_t[:, : design.model.A.shape[0]]
    flown = flying.certificates(design.loop, gains.K, gains.L, C_t, design.R, design.omega, gains.lags)
    if design.sampled:
        certificates = sampled_certificates(design, gains, flown)
        if gains.gamma is None:  # the tracking design's gamma is the computed norm
            gains = replace(gains, gamma=certificates["hinf_norm"])
    else:
        R_inv = design.R / design.config.invariant_scale**2 if design.config.mode == "certified" else design.R
        claimed_gamma = None if design.tracking is not None else gains.gamma  # the tracking design's is computed
        certificates = certify(
            sys, gains.K, gains.L, design.R, design.omega, claimed_gamma, gains.P, R_inv, arbitrary_references
        )
    certificates["flying_loop"] = flown
    certificates["margins"] = flown.get("margins")  # at the top too, where a reviewer looks first (None: unstable)
    unc = design.actuator_uncertainty
    if unc.count:
        certificates["actuator_corners"] = flying.corner_certificates(
            design.loop,
            unc.corners(design.loop.actuator),
            unc.delay_range,
            gains.K,
            gains.L,
            C_t,
            design.R,
            design.omega,
            gains.lags,
            _authority(gains),
        )
    failed_vertices: list[str] = []
    if design.vertices:  # design: robust; the status decision takes the failed vertex checks too
        certificates["vertex_certificates"], failed_vertices = robust_certificates(
            sys,
            gains.K,
            gains.L,
            design.R,
            design.omega,
            design.vertices,
            design.tracking,
            gains.report.get("stage1_X"),
        )
    return decide_status(gains, certificates, failed_vertices, design), certificates


def sampled_certificates(design: Design, gains: SynthesisResult, flown: dict[str, Any]) -> dict[str, Any]:
    """Compute the certificate fields of :func:`certify.certify` for a sampled design from its loop that flies.

    ``max_real_eig`` is the continuous-time equivalent ``ln(rho) / Ts`` of the spectral radius rho, so the
    decay-rate claim reads the same; the H-inf norm is the sampled design model's (:func:`sampled.fir_hinf_norm`).
    """
    Ts = design.system.Ts
    ev = np.linalg.eigvals(closed_loop(design.system, gains.K, gains.L[:, : design.system.p]).A)
    stable = flown["stable"]
    hinf, w_h, method = sampled.fir_hinf_norm(design.system, gains.K, gains.L, gains.lags)
    m = gains.K.shape[0]
    return {
        "hurwitz": stable,
        "max_real_eig": -flown["decay_rate"] if stable else math.log(max(flown["spectral_radius"], 1.0)) / Ts,
        "decay_rate": flown["decay_rate"],
        "spectral_radius": flown["spectral_radius"],
        "eigenvalues_z": [[float(e.real), float(e.imag)] for e in sorted(ev, key=lambda e: (abs(e), e.imag))],
        "hinf_norm": hinf,
        "hinf_omega": w_h,
        "hinf_method": method,
        "gamma_is_upper_bound": None,
        "step_set_bound": flown.get("step_set_bound", [math.inf] * m),
        "step_set_inter_sample": "rigorous (servo outputs between samples)",
        "step_set_saturation_free": bool(stable and max(flown["step_set_bound"]) <= 1.0),
    }


def _authority(gains: SynthesisResult) -> float:
    """Return the limit of the flying loop's step-set bound: the tracking designs' margin, else 1 (saturation-free)."""
    return gains.authority_margin if gains.design in ("tracking", "robust", "lqi") else 1.0


def decide_status(
    gains: SynthesisResult,
    certificates: dict[str, Any],
    failed_vertices: Sequence[str] = (),
    design: Design | None = None,
) -> SynthesisResult:
    """Return ``gains`` with the status and reason :func:`assess` decides; adds the checks to ``certificates``.

    ``failed_vertices`` names the vertex checks that failed (robust design), each with its vertex.  With
    ``design``, the checks of the loop that flies (:func:`flying.checks`) count too, and a reason names the
    rate and the delay they failed at.
    """
    certificates["checks"] = checks = assess(gains, certificates)
    certificates["lmi_checks"] = None if gains.lmi_checks is None else dict(gains.lmi_checks)
    flown: dict[str, dict[str, Any]] = {}
    if design is not None and "flying_loop" in certificates:
        flown = flying.checks(design.loop, certificates["flying_loop"], _authority(gains))
        certificates["flying_checks"] = flown
    failed = ", ".join([*failed_checks(checks), *(f"vertex {v}" for v in failed_vertices)])
    failed_flying = ", ".join(failed_checks(flown))
    where = ""
    if failed_flying:
        spec = design.loop
        where = (
            f"not certified on the loop that flies at {1.0 / spec.Ts:g} Hz with {spec.actuator.delay * 1e3:.4g} ms "
            f"of delay: {failed_flying}"
        )
    corners = certificates.get("actuator_corners")
    if corners is not None and not corners["all_passed"]:  # the worst corner of each failed check, named as a vertex
        named = {k: {**w, "vertex": f"corner {w['corner']}"} for k, w in corners["worst"].items()}
        at = "not certified at the actuator corners (nominal airframe): " + ", ".join(failed_checks(named))
        where = "; ".join(t for t in (where, at) if t)
    if gains.mode == "certified":
        status = Status.UNCERTIFIED if failed or where else Status.CERTIFIED
        reason = "; ".join(t for t in (f"certificate(s) failed: {failed}" if failed else "", where) if t)
        return replace(gains, status=status, reason=reason)
    if failed or where:
        reason = f"paper claim(s) not confirmed by the certificates: {failed}" if failed else ""
        return replace(gains, reason="; ".join(t for t in (reason, where) if t))
    return gains
