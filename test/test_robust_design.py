"""Robust tracking design: one K, L for every vertex of an uncertainty set (design: robust)."""

from __future__ import annotations

import numpy as np
import pytest

from heli_lmi_ros import pipeline as design_mod
from heli_lmi_ros.design.robust_checks import decay_lmi_eigs, robust_certificates, vertex_systems
from heli_lmi_ros.design.tracking import feedforward, grid_peak, stacked_maps
from heli_lmi_ros.model.actuators import IDEAL_PARAMS
from heli_lmi_ros.model.uncertainty import from_params
from heli_lmi_ros.pipeline import build_design, run_synthesis
from heli_lmi_ros.settings import validate

#: +-40 % on the cyclic control derivatives: 2 vertices; the nominal default gains saturate at cyclic = 0.6.
CYCLIC = {"uncertainty_groups": ["cyclic:Alon,Alat,Blon,Blat"], "uncertainty_bounds": [0.4]}


@pytest.fixture(scope="module")
def robust():
    design = build_design(validate({**IDEAL_PARAMS, "design": "robust", **CYCLIC}))
    gains, certs = run_synthesis(design, arbitrary_references=False)
    assert gains.ok, gains.reason
    return design, gains, certs


def test_robust_gains_pass_at_every_vertex_where_the_nominal_gains_saturate(robust, tracking):
    design, gains, certs = robust
    assert len(design.vertices) == 2 and gains.design == "robust"
    vc = certs["vertex_certificates"]
    assert vc["all_passed"] and all(c["passed"] for c in vc["checks"].values())
    # the design's own target, by the rigorous bound, at both vertices and the nominal model
    assert max(max(r["step_set_bound"]) for r in vc["vertices"]) <= gains.authority_margin
    assert max(certs["step_set_bound"]) <= gains.authority_margin
    d0, g0, _ = tracking
    _, failed = robust_certificates(d0.system, g0.K, g0.L, d0.R, d0.omega, design.vertices, d0.tracking)
    assert [f.split(" ")[0] for f in failed] == ["vertices_step_set_saturation_free"]
    assert "cyclic=0.6" in failed[0]


def test_stage2_imposes_the_cones_of_every_vertex(robust):
    design, gains, _ = robust
    systems = [design.system, *vertex_systems(design.system, design.vertices)]
    own = [stacked_maps([s], gains.K, design.R, design.omega, design.tracking) for s in systems]
    m, u_max = design.system.m, 0.6

    def peaks(L):
        return np.array([grid_peak(maps, L, m).max() for maps in own])

    L, _, status = feedforward(stacked_maps(systems, gains.K, design.R, design.omega, design.tracking), m, u_max)
    assert status == "optimal" and peaks(L).max() <= u_max * (1 + 1e-6)
    L0, _, _ = feedforward(own[0], m, u_max)  # the nominal model's cones only
    assert peaks(L0)[0] <= u_max * (1 + 1e-6) and peaks(L0).max() > 1.1 * u_max


def test_the_common_X_satisfies_every_vertex_lmi(robust):
    design, gains, _ = robust
    X = gains.report["stage1_X"]
    assert np.linalg.eigvalsh(X).min() > 0.0
    systems = vertex_systems(design.system, design.vertices)
    eigs = decay_lmi_eigs(X, gains.K, design.R, systems, design.tracking)
    assert eigs.max() < 0.0
    # the LMI is affine in (A_a, B2): it then holds on the hull, so every convex combination decays at >= alpha
    alpha = design.tracking.decay_rate
    for w in np.linspace(0.0, 1.0, 7):
        A = w * systems[0].A_a + (1 - w) * systems[1].A_a + (w * systems[0].B2 + (1 - w) * systems[1].B2) @ gains.K
        assert np.linalg.eigvals(A).real.max() <= -alpha * (1 - 1e-6)


def test_the_lmi_recheck_detects_a_vertex_the_X_was_not_designed_for(robust, tracking):
    design = robust[0]
    d0, g0, _ = tracking
    # the nominal design's X (one LMI, at the nominal model) against the +-40 % vertices
    X0 = g0.report["stage1_X"]
    eigs = decay_lmi_eigs(X0, g0.K, d0.R, vertex_systems(d0.system, design.vertices), d0.tracking)
    assert eigs.max() > 0.0


def test_one_vertex_reduces_to_the_nominal_design(tracking):
    design = build_design(
        validate({**IDEAL_PARAMS, "design": "robust"})
    )  # bounds 0: the only vertex is the nominal model
    assert len(design.vertices) == 1
    gains, certs = run_synthesis(design, arbitrary_references=False)
    _, g0, c0 = tracking
    assert gains.ok and gains.design == "robust"
    np.testing.assert_allclose(gains.K, g0.K, rtol=1e-6, atol=1e-8 * np.abs(g0.K).max())
    np.testing.assert_allclose(gains.L, g0.L, rtol=1e-6, atol=1e-8 * np.abs(g0.L).max())
    row = certs["vertex_certificates"]["vertices"][0]
    assert row["step_set_bound"] == pytest.approx(c0["step_set_bound"], rel=1e-6)


def test_a_failed_vertex_check_makes_the_design_uncertified(monkeypatch, tracking):
    _, g0, _ = tracking
    design = build_design(validate({**IDEAL_PARAMS, "design": "robust", **CYCLIC}))
    # the nominal gains in place of the robust synthesis: they saturate at the cyclic = 0.6 vertex
    monkeypatch.setattr(design_mod, "synthesize_tracking", lambda *a, **k: type(g0)(**vars(g0)))
    gains, certs = run_synthesis(design, arbitrary_references=False)
    assert gains.status == "uncertified" and not gains.ok
    assert "vertices_step_set_saturation_free" in gains.reason and "cyclic=0.6" in gains.reason
    assert not certs["vertex_certificates"]["checks"]["vertices_step_set_saturation_free"]["passed"]


def test_design_robust_uses_the_configured_set(model):
    params = validate({**IDEAL_PARAMS, "design": "robust", "uncertainty_bounds": [0.2]})
    design = build_design(params)
    assert [v.name for v in design.vertices] == [v.name for v in from_params(params, model).vertices()]
    assert len(design.vertices) == 64
    assert (
        build_design(validate({**IDEAL_PARAMS, "uncertainty_bounds": [0.2]})).vertices == ()
    )  # design: tracking stays nominal
