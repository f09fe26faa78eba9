"""Per-vertex certificates and the common-Lyapunov (quadratic stability) check."""

from __future__ import annotations

import numpy as np
import pytest

from heli_lmi_ros.certify.continuous import closed_loop
from heli_lmi_ros.certify.vertices import augmented, certify_vertices, common_lyapunov, vertex_system
from heli_lmi_ros.core.augmentation import augment
from heli_lmi_ros.model.uncertainty import from_params
from heli_lmi_ros.settings import validate


def test_vertex_system_is_the_augmentation_of_the_vertex_model(certified):
    design = certified[0]
    uset = from_params(validate({"uncertainty_bounds": [0.2]}), design.model)
    v = uset.vertices()[37]
    ref = augment(v, design.system.tracked)
    sys_v = vertex_system(design.system, v)
    for name in ("A_a", "B1", "B2", "C", "D1", "D2", "C_t"):
        np.testing.assert_array_equal(getattr(sys_v, name), getattr(ref, name), err_msg=name)
    A_a, B2 = augmented(design.system, np.stack([v.A, design.model.A]), np.stack([v.B, design.model.B]))
    np.testing.assert_array_equal(A_a[0], ref.A_a)
    np.testing.assert_array_equal(A_a[1], design.system.A_a)
    np.testing.assert_array_equal(B2[1], design.system.B2)


def test_a_single_vertex_reproduces_the_nominal_certificates(certified):
    design, gains, certs = certified
    (v,) = from_params(validate({}), design.model).vertices()
    rep = certify_vertices(design.system, gains.K, gains.L, design.R, design.omega, [v], gains.gamma)
    row = rep["vertices"][0]
    assert row["max_real_eig"] == pytest.approx(certs["max_real_eig"], rel=1e-12)
    assert row["hinf_norm"] == pytest.approx(certs["hinf_norm"], rel=1e-12)
    assert row["step_set_bound"] == pytest.approx(certs["step_set_bound"], rel=1e-12)
    assert rep["quadratic_stability"]["holds"] and rep["all_passed"]
    # one vertex: bisection approaches the vertex's own decay rate from below
    qs = rep["quadratic_stability"]
    assert 0.9 * -certs["max_real_eig"] < qs["decay_rate"] <= -certs["max_real_eig"] * (1 + 1e-9)


def test_the_worst_vertex_decides_and_one_failing_vertex_fails_all(certified):
    design, gains, _ = certified
    uset = from_params(
        validate({"uncertainty_groups": ["cyclic:Alon,Blat", "heave:Zw,Zcol"], "uncertainty_bounds": [0.3]}),
        design.model,
    )
    verts = uset.vertices()
    rep = certify_vertices(design.system, gains.K, gains.L, design.R, design.omega, verts)
    rows = rep["vertices"]
    assert rep["vertex_count"] == 4
    for key, value in (("hinf_norm", lambda r: r["hinf_norm"]), ("step_set_bound", lambda r: max(r["step_set_bound"]))):
        w = rep["worst"][key]
        assert w["value"] == max(value(r) for r in rows) and rows[w["vertex"]]["name"] == w["name"]
    assert rep["all_passed"] == (all(r["passed"] for r in rows) and rep["quadratic_stability"]["holds"])
    # A gamma below the smallest vertex norm fails every vertex, and so the set.
    tight = min(r["hinf_norm"] for r in rows) * 0.99
    rep2 = certify_vertices(design.system, gains.K, gains.L, design.R, design.omega, verts, tight)
    assert not rep2["all_passed"] and not any(r["passed"] for r in rep2["vertices"])


def test_hurwitz_vertices_without_a_common_lyapunov_matrix():
    # Both vertices are Hurwitz (eigenvalues -0.1 +- 1j), but their midpoint has eigenvalue
    # -0.1 + (3 - 1/3)/2 > 0: no quadratic Lyapunov function can serve the hull.
    a, eps = 3.0, 0.1
    A1 = np.array([[-eps, a], [-1 / a, -eps]])
    A2 = np.array([[-eps, -1 / a], [a, -eps]])
    assert np.linalg.eigvals(A1).real.max() < 0 and np.linalg.eigvals(A2).real.max() < 0
    assert np.linalg.eigvals((A1 + A2) / 2).real.max() > 0
    assert not common_lyapunov([A1, A2])["holds"]
    # normal vertices with A + A^T = -2 eps I: P = 5 I is the solution, decay rate exactly eps
    ok = common_lyapunov([np.array([[-eps, 1.0], [-1.0, -eps]]), np.array([[-eps, -2.0], [2.0, -eps]])], iterations=0)
    assert ok["holds"] and ok["decay_rate"] == pytest.approx(eps, rel=1e-5)


def test_common_lyapunov_of_the_robust_set(certified):
    design, gains, _ = certified
    uset = from_params(validate({"uncertainty_bounds": [0.2]}), design.model)
    A_cl = [closed_loop(vertex_system(design.system, v), gains.K, gains.L).A for v in uset.vertices()]
    first = common_lyapunov(A_cl, iterations=0)
    qs = common_lyapunov(A_cl, iterations=3)
    assert first["holds"] and qs["holds"], qs["reason"]
    slowest = -max(np.linalg.eigvals(A).real.max() for A in A_cl)
    assert qs["decay_rate_upper"] == pytest.approx(slowest, rel=1e-12)
    # bisection only keeps a better re-checked P, never more than the slowest vertex allows
    assert first["decay_rate"] <= qs["decay_rate"] <= slowest * (1 + 1e-9)
