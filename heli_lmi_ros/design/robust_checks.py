"""Robust tracking design: one K, L for every model of an uncertainty polytope, and its vertex checks.

The stages of :mod:`heli_lmi_ros.design.tracking`, run over the vertex systems ``(A_a,v, B2_v)``
of :mod:`heli_lmi_ros.model.uncertainty` (``synthesize_tracking(..., vertices=...)``):

1. **K**: the H2/decay LMI with one common ``X = P^-1`` and ``W = K X`` for all vertices,
   ``He((A_a,v + alpha I) X + B2_v W) + B_w B_w^T < 0`` for each v.  Affine in (A_a, B2), so it holds on
   the convex hull, which contains every model of the set: quadratic stability with decay rate alpha.
2. **L**: the nominal tracking cost (``int ||R^1/2 E(t; L) R^-1/2||_F^2 dt`` of the nominal model)
   under the authority cones ``||h_i,v(t_k; L) R^-1/2|| <= u_max`` of the nominal model and of every
   vertex (each vertex's own step response, affine in L), generated as needed.
3. **q**: the search of the nominal design on the worst least-squares peak over those systems.

Tracking is optimised nominally; the worst vertex's tracking cost is reported.  The saturation
guarantee is shown at the vertices and the nominal model (the step response is not affine in (A, B),
so the interior is checked by the Monte-Carlo campaign, not claimed).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from heli_lmi_ros.certify.continuous import failed_checks
from heli_lmi_ros.certify.vertices import certify_vertices, vertex_system
from heli_lmi_ros.core.augmentation import TrackingSystem
from heli_lmi_ros.core.linalg import inverse_sqrt, spd_inverse
from heli_lmi_ros.design.tracking import TrackingConfig, lmi_eigs, step_responses
from heli_lmi_ros.model.hover import HeliModel


def vertex_systems(system: TrackingSystem, vertices: Sequence[HeliModel]) -> list[TrackingSystem]:
    """Return the tracking system of each vertex model (weights and tracked states of ``system``)."""
    return [vertex_system(system, v) for v in vertices]


def decay_lmi_eigs(
    X: np.ndarray, K: np.ndarray, R: np.ndarray, systems: Sequence[TrackingSystem], cfg: TrackingConfig
) -> np.ndarray:
    """Largest eigenvalue of the stage-1 LMIs (:func:`design.tracking.vertex_lmis`) per system, shape (S,).

    Evaluated in numpy at ``W = K X`` (the congruence of eq. 20-22), for every system at once: all
    negative, with X > 0, re-proves the decay-rate LMI of every vertex for the one common X.
    """
    Bw = systems[0].B1 @ inverse_sqrt(R)
    return lmi_eigs(np.array([s.A_a for s in systems]), np.array([s.B2 for s in systems]), X, K, Bw, cfg)


def tracking_costs(
    systems: Sequence[TrackingSystem],
    K: np.ndarray,
    L: np.ndarray,
    R: np.ndarray,
    omega: np.ndarray,
    cfg: TrackingConfig,
) -> np.ndarray:
    """Stage-2 tracking cost ``int_0^T ||R^1/2 E(t; L) R^-1/2||_F^2 dt`` (s) of each system, shape (S,)."""
    return step_responses(systems, K, L, R, omega, cfg)[0]


def vertex_checks(vc: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Return the per-vertex guarantees of :func:`robust_certify.certify_vertices` as checks at their worst vertex.

    Returns
    -------
    dict
        ``{name: {passed, value, limit, vertex}}`` (the form of the nominal checks): every vertex
        Hurwitz, ``||T_rz||_inf`` finite, step-set worst ``|u_i| <= 1``, and a re-checked common
        Lyapunov matrix (value: its proven decay rate, 1/s).
    """
    w = vc["worst"]
    qs = vc["quadratic_stability"]

    def check(key: str, passed: bool, limit: float) -> dict[str, Any]:
        return {"passed": bool(passed), "value": float(w[key]["value"]), "limit": limit, "vertex": w[key]["name"]}

    return {
        "vertices_hurwitz": check("max_real_eig", w["max_real_eig"]["value"] < 0.0, 0.0),
        "vertices_hinf_finite": check("hinf_norm", math.isfinite(w["hinf_norm"]["value"]), math.inf),
        "vertices_step_set_saturation_free": check("step_set_bound", w["step_set_bound"]["value"] <= 1.0, 1.0),
        "quadratic_stability": {
            "passed": bool(qs["holds"]),
            "value": float(qs["decay_rate"] or 0.0),
            "limit": 0.0,
            "vertex": "all (common P)",
        },
    }


def robust_certificates(
    system: TrackingSystem,
    K: np.ndarray,
    L: np.ndarray,
    R: np.ndarray,
    omega: np.ndarray,
    vertices: Sequence[HeliModel],
    cfg: TrackingConfig,
    X: np.ndarray | None = None,
) -> tuple[dict[str, Any], list[str]]:
    """Every certificate at every vertex, the checks at the worst vertex, and the failed ones.

    ``X``: the design's stage-1 ``X = P^-1``, whose P is the first common Lyapunov matrix tried (re-checked
    at every vertex in numpy; :func:`robust_certify.common_lyapunov`).

    Returns
    -------
    certificates : dict
        :func:`certify_vertices`'s result plus ``checks`` (:func:`vertex_checks`) and
        ``tracking_cost`` (nominal, worst vertex and its name; the stage-2 cost, s).
    failed : list of str
        The failed checks (empty: every vertex passed).
    """
    vc = certify_vertices(system, K, L, R, omega, vertices, lyapunov_candidate=None if X is None else spd_inverse(X))
    vc["checks"] = checks = vertex_checks(vc)
    costs = tracking_costs([system, *vertex_systems(system, vertices)], K, L, R, omega, cfg)
    k = int(np.argmax(costs[1:]))
    vc["tracking_cost"] = {"nominal": costs[0], "worst_vertex": costs[1 + k], "worst_vertex_name": vertices[k].name}
    return vc, failed_checks(checks)
