"""From validated parameters to a certified controller: model, augmentation, SDP, certificates."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from heli_lmi_ros import uncertainty
from heli_lmi_ros.certify import HINF_RTOL, certify, failed_checks
from heli_lmi_ros.model import HeliModel, load_model
from heli_lmi_ros.reference import omega_vector
from heli_lmi_ros.robust_design import robust_certificates, vertex_systems
from heli_lmi_ros.settings import per_reference, reference_R
from heli_lmi_ros.synthesis import Gains, SynthesisConfig, synthesize
from heli_lmi_ros.tracking import TrackingSystem, augment
from heli_lmi_ros.tracking_design import TrackingConfig, synthesize_tracking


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
    """

    model: HeliModel
    system: TrackingSystem
    config: SynthesisConfig
    R: np.ndarray
    omega: np.ndarray
    tracking: TrackingConfig | None = None
    vertices: tuple[HeliModel, ...] = ()


def build_design(p: Mapping[str, Any]) -> Design:
    """Build the design problem from parameters already checked by :func:`settings.validate`."""
    model = load_model(p["model_file"] or None)
    n_ref, m = len(p["tracked_states"]), model.B.shape[1]
    # settings allow one value or one per channel; per_reference broadcasts, the cores check sizes
    system = augment(
        model,
        p["tracked_states"],
        per_reference(p["error_weight"], n_ref),
        per_reference(p["integral_weight"], n_ref),
        per_reference(p["control_weight"], m),
    )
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
    robust = p["mode"] == "certified" and p["design"] == "robust"
    vertices = tuple(uncertainty.from_params(p, model).vertices()) if robust else ()
    omega = omega_vector(per_reference(p["reference_omega"], n_ref), n_ref)
    return Design(model, system, config, R, omega, tracking, vertices)


def assess(gains: Gains, certificates: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Each guarantee the design states, re-computed by :mod:`heli_lmi_ros.certify`: ``{name: {passed, value, limit}}``.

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
    claims = gains.extra
    if claims.get("design") in ("tracking", "robust"):
        # max Re(eig) <= -alpha is the decay-rate claim of the stage-1 LMI
        checks["decay_rate"] = check(c["max_real_eig"], -claims["decay_rate"])
        checks["step_set_within_authority"] = check(max(c["step_set_bound"]), claims["authority_margin"])
    else:
        checks["gamma_upper_bound"] = check(c["hinf_norm"] * (1.0 + 2.0 * HINF_RTOL), float(gains.gamma))
        checks["step_set_saturation_free"] = check(max(c["step_set_bound"]), 1.0)
    if "ellipsoid_invariance_margin" in c:
        checks["ellipsoid_invariant"] = check(c["ellipsoid_invariance_margin"], 0.0, strict=True)
        checks["ellipsoid_saturation_free"] = check(max(c["ellipsoid_bound"]), 1.0)
    return checks


def run_synthesis(design: Design, arbitrary_references: bool = True) -> tuple[Gains, dict[str, Any] | None]:
    """Solve the SDP, verify its point, compute every certificate from K and L, and decide the status.

    Certified mode: "certified" only when every check of :func:`assess` passed, otherwise
    "uncertified" with the failed checks in ``reason`` (``Gains.ok`` is then False: nothing to
    publish).  Paper mode: "optimal" (verified point, Hurwitz); the paper claims that fail are
    named in ``reason``.  The checks are in ``certificates["checks"]``.

    ``design: robust``: also every certificate at every vertex (``certificates["vertex_certificates"]``,
    :func:`robust_design.robust_certificates`); a failed vertex check makes the status "uncertified".

    Returns
    -------
    gains : Gains
    certificates : dict or None
        None when synthesis gave no point.
    """
    if design.tracking is not None:
        vertices = vertex_systems(design.system, design.vertices)
        gains = synthesize_tracking(design.system, design.R, design.omega, design.tracking, vertices)
    else:
        gains = synthesize(design.system, design.config)
    if not gains.ok:
        return gains, None
    return gains, certify_gains(design, gains, arbitrary_references)


def certify_gains(design: Design, gains: Gains, arbitrary_references: bool = True) -> dict[str, Any]:
    """Every certificate of ``gains.K``, ``gains.L`` on the design's loop; sets the status (see run_synthesis).

    Also the entry point for gains made elsewhere (a gains file): ``gains`` then carries the design's
    claims in ``extra`` (``design``, ``decay_rate``, ``authority_margin``) and, for the H-inf and paper
    designs, its ``gamma`` and ``X``.
    """
    R_inv = design.R / design.config.invariant_scale**2 if design.config.mode == "certified" else design.R
    claimed_gamma = None if design.tracking is not None else gains.gamma  # the tracking design's gamma is computed
    certificates = certify(
        design.system, gains.K, gains.L, design.R, design.omega, claimed_gamma, gains.P, R_inv, arbitrary_references
    )
    failed_vertices: list[str] = []
    if design.vertices:  # design: robust; the status decision takes the failed vertex checks too
        certificates["vertex_certificates"], failed_vertices = robust_certificates(
            design.system, gains.K, gains.L, design.R, design.omega, design.vertices, design.tracking
        )
    decide_status(gains, certificates, failed_vertices)
    return certificates


def decide_status(gains: Gains, certificates: dict[str, Any], failed_vertices: Sequence[str] = ()) -> None:
    """Set ``gains.status``/``reason`` and ``certificates["checks"]`` from :func:`assess` (see run_synthesis).

    ``failed_vertices`` names the vertex checks that failed (robust design), each with its vertex.
    """
    certificates["checks"] = checks = assess(gains, certificates)
    certificates["lmi_checks"] = gains.extra.get("lmi_checks")
    failed = ", ".join([*failed_checks(checks), *(f"vertex {v}" for v in failed_vertices)])
    if gains.mode == "certified":
        gains.status = "uncertified" if failed else "certified"
        gains.reason = f"certificate(s) failed: {failed}" if failed else ""
    elif failed:
        gains.reason = f"paper claim(s) not confirmed by the certificates: {failed}"
