"""The SDPs: an analytic optimum, the default model in both modes, failures told apart, determinism."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from models import no_controls, scalar_tracking_system

from heli_lmi_ros.certify.continuous import closed_loop, hinf_norm
from heli_lmi_ros.core.augmentation import TrackingSystem, augment
from heli_lmi_ros.design.hinf import SynthesisConfig, output_scale, synthesize
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.actuators import IDEAL_PARAMS
from heli_lmi_ros.model.hover import parse_model
from heli_lmi_ros.pipeline import build_design, run_synthesis
from heli_lmi_ros.settings import validate


def integrator_system(b: float = 2.0) -> TrackingSystem:
    """x' = b u tracking r, z = r - x (no integral weight): inf ||T_rz|| = 1, reached by u = k (r - x)."""
    return scalar_tracking_system(np.array([[0.0, 0.0], [-1.0, 0.0]]), b, integral_weight=0.0)


@pytest.mark.parametrize("mode", ["certified", "paper"])
def test_integrator_reaches_the_analytic_optimum(mode):
    sys = integrator_system()
    cfg = SynthesisConfig(mode=mode, R=np.eye(1), tau1=0.5 if mode == "paper" else None, invariant_scale=1.0)
    g = synthesize(sys, cfg)
    assert g.ok, g.reason
    h, _ = hinf_norm(closed_loop(sys, g.K, g.L))
    # D1 = 1 and D2 = 0 give ||T_rz||_inf >= 1 for any K, L; the optimum 1 is approached.
    assert h >= 1.0 - 1e-9
    assert g.gamma < 1.01
    if mode == "certified":
        assert g.gamma >= h * (1 - 1e-6)


def test_certified_default_model(certified):
    design, gains, c = certified
    assert gains.mode == "certified" and gains.ok and gains.status == "certified"
    assert all(v["passed"] for v in c["checks"].values()) and all(v["passed"] for v in c["lmi_checks"].values())
    assert set(c["checks"]) == {
        "hurwitz",
        "gamma_upper_bound",
        "step_set_saturation_free",
        "ellipsoid_invariant",
        "ellipsoid_saturation_free",
    }
    assert c["hurwitz"] and c["gamma_is_upper_bound"]
    assert gains.gamma >= c["hinf_norm"] * (1 - 1e-6)
    assert abs(c["hinf_norm"] - c["hinf_sweep"]) <= 1e-4 * c["hinf_norm"]
    assert c["step_set_saturation_free"] and max(c["step_set_bound"]) <= 1.0
    # The SDP's own ellipsoid is invariant for its (scaled) reference set, re-checked from scratch.
    assert c["ellipsoid_invariant"] and max(c["ellipsoid_bound"]) <= 1.0 + 1e-6
    assert gains.tau1 is not None and design.config.tau1_range[0] <= gains.tau1 <= design.config.tau1_range[1]


def test_paper_mode_solves_and_its_gamma_bounds_only_a_looser_gain(paper_tau1):
    design, gains, c = paper_tau1
    assert c["hurwitz"]
    # Eq. 23 gives V' + z^T z < (gamma^2 + tau2 lambda_max(R)) r^T r: that, not gamma, bounds the gain.
    loose = math.sqrt(gains.gamma**2 + gains.tau2 * np.linalg.eigvalsh(design.R).max())
    assert c["hinf_norm"] <= loose * (1 + 1e-6)
    # Eq. 24 covers x^T P x + r^T R r <= 1, not the product of both sets: the sqrt(2) flaw.
    assert max(c["ellipsoid_bound"]) > 1.0 and max(c["ellipsoid_bound"]) <= math.sqrt(2) * (1 + 1e-6)
    # Paper mode stays "optimal" (verified point, Hurwitz) and names the paper claim that fails.
    assert gains.status == "optimal" and not c["checks"]["ellipsoid_saturation_free"]["passed"]
    assert "ellipsoid_saturation_free" in gains.reason


def test_huge_reference_set_is_not_passed_off_as_a_result():
    """Issue 7 section 1: these bounds gave status optimal with gamma = 0 while ||T_rz|| = 1.26."""
    design = build_design(
        validate({**IDEAL_PARAMS, "reference_bounds": [1000.0, 1000.0, 1000.0, 100.0], "invariant_scale": 1.0})
    )
    g, c = run_synthesis(design, arbitrary_references=False)
    assert not g.ok and g.status in ("infeasible", "numerical_failure", "uncertified") and g.reason
    if c is not None:  # gains came back: then the certificates must have named what failed
        assert any(not v["passed"] for v in c["checks"].values())


def test_tau1_search_from_1e_6_brackets_the_feasible_region():
    """Issue 7 section 6: the old golden section slid to the infeasible low end and gave up after 96 s."""
    design = build_design(validate({**IDEAL_PARAMS, "tau1_min": 1e-6, "tau1_max": 1.0}))
    g = synthesize(design.system, design.config)
    assert g.ok, g.reason
    assert 0.1 < g.tau1 <= 1.0 and g.gamma < 1.2  # under heavy load the budget may stop the refinement early
    assert g.solve_time_s <= design.config.time_budget_s * 1.2  # the budget is respected (one solve of slack)


def test_integral_weight_10_gets_a_verified_answer():
    """Issue 8 item 4: W_i = 10 failed at every tau1 after about 110 s."""
    design = build_design(validate({**IDEAL_PARAMS, "integral_weight": [10.0]}))
    g, c = run_synthesis(design, arbitrary_references=False)
    assert g.status in ("certified", "infeasible"), g.reason
    if g.ok:
        assert all(v["passed"] for v in c["checks"].values())


def test_scaled_output_keeps_the_analytic_optimum():
    """z scaled by 100: the SDP is solved for z / 100 and gamma reported for z, optimum 100 (from 1)."""
    sys = integrator_system()
    big = replace(sys, C=100.0 * sys.C, D1=100.0 * sys.D1)
    g = synthesize(big, SynthesisConfig(mode="certified", R=np.eye(1), invariant_scale=1.0))
    assert g.ok, g.reason
    assert g.report["output_scale"] == 100.0
    h, _ = hinf_norm(closed_loop(big, g.K, g.L))
    assert h >= 100.0 * (1 - 1e-9) and h * (1 - 1e-6) <= g.gamma < 101.0


def test_unit_weights_are_solved_unscaled(certified):
    design, gains, _ = certified
    assert output_scale(design.system) == 1.0 and gains.report["output_scale"] == 1.0


@pytest.mark.parametrize("weight", ["error_weight", "integral_weight"])
def test_weight_100_is_certified(weight):
    """Issue 8 item 4: W_e = 100 was reported infeasible, W_i = 100 infeasible or a numerical failure."""
    design = build_design(validate({**IDEAL_PARAMS, "design": "hinf", weight: [100.0]}))
    g, c = run_synthesis(design, arbitrary_references=False)
    assert g.status == "certified", g.reason
    assert all(v["passed"] for v in c["checks"].values())
    assert g.report["output_scale"] == 100.0 and g.gamma >= c["hinf_norm"] * (1 - 1e-6)


def test_paper_mode_at_tau1_14_fails_with_a_reason():
    design = build_design(validate({**IDEAL_PARAMS, "mode": "paper", "tau1": 14.0}))
    g = synthesize(design.system, design.config)
    assert g.status in ("infeasible", "numerical_failure") and g.K is None
    assert "tau1=14" in g.reason and g.solver_status


def test_unstabilisable_plant_is_infeasible():
    sys = augment(parse_model(no_controls(), "no_controls.yaml"))
    g = synthesize(sys, SynthesisConfig(mode="certified", tau1=1.0))
    assert g.status == "infeasible" and g.K is None and "not stabilisable" in g.reason


def test_deterministic(certified):
    # with a budget no machine reaches, the search is a function of its inputs alone (under load the 15 s
    # default can stop it at another tau1: tau1_search_cut_by_budget says so)
    cfg = replace(certified[0].config, time_budget_s=1e4)
    a, b = (synthesize(certified[0].system, cfg) for _ in range(2))
    assert a.ok and not a.report["tau1_search_cut_by_budget"]
    assert np.array_equal(a.K, b.K) and np.array_equal(a.L, b.L) and a.gamma == b.gamma


def test_a_search_cut_by_the_budget_keeps_its_best_point_and_says_so(certified, monkeypatch):
    from heli_lmi_ros.design import hinf as synthesis

    check_time = synthesis._Search.check_time

    def out_after_four(self):  # the budget, deterministically: four solves, then out of time
        if self.solves >= 4:
            raise synthesis._OutOfTimeError
        check_time(self)

    monkeypatch.setattr(synthesis._Search, "check_time", out_after_four)
    g = synthesize(certified[0].system, certified[0].config)
    tried = [gamma for _, gamma in g.report["tau1_search"]]
    assert g.ok and g.report["tau1_search_cut_by_budget"] and len(tried) == 4
    assert g.gamma == min(tried)  # the best of the four


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"mode": "robust"}, "'mode' must be one of"),
        ({"R": np.eye(3)}, "'R' must be a 4x4 matrix"),
        ({"R": -np.eye(4)}, "'R' must be positive definite"),
        ({"R": np.array([[1, 2, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])}, "symmetric"),
        ({"tau1": -1.0}, "'tau1' must be a finite number > 0"),
        ({"mode": "paper"}, "'tau1' is required in paper mode"),
        ({"invariant_scale": 0.0}, "'invariant_scale' must be in (0, 1]"),
        ({"lambda_split": 1.0}, "'lambda_split' must be in (0, 1)"),
        ({"solver": "NOPE"}, "'solver' 'NOPE' is not installed"),
    ],
)
def test_bad_synthesis_config(kwargs, needle):
    sys = integrator_system()
    R = kwargs.pop("R", None)
    cfg = SynthesisConfig(**kwargs) if R is None else SynthesisConfig(R=R, **kwargs)
    with pytest.raises(ConfigError) as exc:
        cfg.validated(4)
    assert needle in str(exc.value)
    _ = sys
