"""LQI baseline: Riccati residual, stabilising solution, tuning to a given step-set worst case."""

from __future__ import annotations

import numpy as np
import pytest

from heli_lmi_ros.certify.continuous import step_set_worst_case
from heli_lmi_ros.design.lqi import lqi_gain, tuned_lqi
from heli_lmi_ros.errors import SynthesisError


@pytest.mark.parametrize("weight", [1.0, 100.0, 1e4])
def test_are_solution_satisfies_the_riccati_equation(certified, weight):
    sys = certified[0].system
    K, P = lqi_gain(sys, weight)
    Q = np.diag(np.concatenate([np.full(sys.n, 1e-3), np.full(sys.p, weight)]))
    res = sys.A_a.T @ P + P @ sys.A_a - P @ sys.B2 @ sys.B2.T @ P + Q
    scale = np.linalg.norm(sys.A_a.T @ P, 2) + np.linalg.norm(P @ sys.B2, 2) ** 2 + np.linalg.norm(Q, 2)
    assert np.abs(res).max() <= 1e-10 * scale
    assert np.allclose(P, P.T) and np.linalg.eigvalsh(P).min() > 0.0
    assert np.linalg.eigvals(sys.A_a + sys.B2 @ K).real.max() < 0.0  # the stabilising solution


def test_tuned_to_the_requested_worst_case(certified):
    design = certified[0]
    lqi = tuned_lqi(design.system, design.R, design.omega, 0.5)
    assert lqi.step_set_bound.max() == pytest.approx(0.5, rel=1e-3) and not lqi.L.any()
    again = step_set_worst_case(design.system, lqi.K, lqi.L, design.R, design.omega).bound
    assert np.array_equal(again, lqi.step_set_bound)
    with pytest.raises(SynthesisError, match="outside"):
        tuned_lqi(design.system, design.R, design.omega, 50.0)
