"""From validated parameters to a certified controller: model, augmentation, SDP, certificates."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from heli_lmi_ros import uncertainty
from heli_lmi_ros.certify import certify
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
        TrackingConfig(authority_margin=p["authority_margin"], solver=config.solver)
        if p["mode"] == "certified" and p["design"] in ("tracking", "robust")
        else None
    )
    robust = p["mode"] == "certified" and p["design"] == "robust"
    vertices = tuple(uncertainty.from_params(p, model).vertices()) if robust else ()
    omega = omega_vector(per_reference(p["reference_omega"], n_ref), n_ref)
    return Design(model, system, config, R, omega, tracking, vertices)


def run_synthesis(design: Design, arbitrary_references: bool = True) -> tuple[Gains, dict[str, Any] | None]:
    """Solve the SDP and, when it succeeds, compute every certificate from K and L.

    ``design: robust``: also every certificate at every vertex (``certificates["vertex_certificates"]``,
    :func:`robust_design.robust_certificates`); a failed vertex check makes the status "uncertified".

    Returns
    -------
    gains : Gains
    certificates : dict or None
        None when synthesis failed.
    """
    if design.tracking is not None:
        vertices = vertex_systems(design.system, design.vertices)
        gains = synthesize_tracking(design.system, design.R, design.omega, design.tracking, vertices)
    else:
        gains = synthesize(design.system, design.config)
    if not gains.ok:
        return gains, None
    R_inv = design.R / design.config.invariant_scale**2 if design.config.mode == "certified" else design.R
    certificates = certify(
        design.system, gains.K, gains.L, design.R, design.omega, gains.gamma, gains.P, R_inv, arbitrary_references
    )
    if design.vertices:  # design: robust; the status decision takes the failed vertex checks too
        certificates["vertex_certificates"], failed = robust_certificates(
            design.system, gains.K, gains.L, design.R, design.omega, design.vertices, design.tracking
        )
        if failed:
            gains.status, gains.reason = "uncertified", "vertex certificate(s) failed: " + "; ".join(failed)
    return gains, certificates
