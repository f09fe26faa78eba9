"""The tracking design's last stage: the feedforward is tightened until the rigorous step-set bound meets the margin.

Stage 1 is given (``stage1``: a hand-set stabilising K on the one-state plant of test_robust_vertices), so
only the small stage-2 cone programs are solved.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_robust_vertices import OMEGA, _system

from heli_lmi_ros.certify.continuous import step_set_worst_case
from heli_lmi_ros.design.tracking import TrackingConfig, synthesize_tracking

pytestmark = pytest.mark.slow

K = np.array([[-2.0, 3.0]])  # s^2 + 2.5 s + 3 on x' = -0.5 x + u
R = np.array([[4.0]])
CFG = TrackingConfig(authority_margin=0.4)  # below the least-squares feedforward's 0.498: the cones bind


def _stage1(lmi):
    return 50.0, K, np.eye(2), "given", 0


def _rigorous(s, K_, L_) -> float:
    return float(step_set_worst_case(s, K_, L_, R, OMEGA).bound.max())


def test_a_bound_above_the_grid_peak_tightens_the_cones_until_it_meets_the_margin():
    # a bound 5 % above the continuous one (as a servo output's may be): the first feedforward, held to the
    # grid target 0.4 (1 - 2 %), misses the margin, the second meets it
    calls = []

    def bound(s, K_, L_):
        calls.append(1.05 * _rigorous(s, K_, L_))
        return calls[-1]

    res = synthesize_tracking(_system(-0.5, 1.0), R, OMEGA, CFG, step_bound=bound, stage1=_stage1)
    assert res.ok, res.reason
    assert res.report["feedforward_programs"] == 2 and calls[0] > 0.4 >= calls[1]
    assert res.report["step_set_bound"] == calls[1]
    assert 1.05 * _rigorous(_system(-0.5, 1.0), res.K, res.L) <= 0.4  # the referee, on the returned gains
    assert res.report["grid_u_max"] == pytest.approx(0.4 * 0.98 * 0.4 / calls[0] * (1 - 1e-3), rel=1e-12)


def test_a_bound_no_feedforward_lowers_fails_after_four_programs():
    res = synthesize_tracking(_system(-0.5, 1.0), R, OMEGA, CFG, step_bound=lambda s, K_, L_: 0.402, stage1=_stage1)
    assert not res.ok and res.K is None
    assert res.reason == "tracking design: rigorous step-set bound 0.402 > authority_margin after 4 tightenings"


def test_the_default_bound_is_the_rigorous_step_set_bound():
    res = synthesize_tracking(_system(-0.5, 1.0), R, OMEGA, CFG, stage1=_stage1)
    assert res.ok and res.report["step_set_bound"] == _rigorous(_system(-0.5, 1.0), res.K, res.L) <= 0.4
