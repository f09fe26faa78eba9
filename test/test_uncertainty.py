"""Uncertainty sets: refused bounds, vertex enumeration, samples inside the vertex hull (an LP), seeding."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st
from scipy.optimize import linprog

from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.actuators import ActuatorUncertainty
from heli_lmi_ros.model.actuators import from_params as actuator_from_params
from heli_lmi_ros.model.hover import PARAMETER_KEYS, parse_model
from heli_lmi_ros.model.uncertainty import (
    DEFAULT_GROUPS,
    MAX_VERTICES,
    Group,
    from_params,
    parse_groups,
    sample_rng,
    uncertainty_set,
)
from heli_lmi_ros.paths import config_file
from heli_lmi_ros.settings import load_config, validate

ROBUST = config_file("heli_lmi_robust.yaml")


@pytest.mark.parametrize(
    ("values", "needle"),
    [
        ({"uncertainty_bounds": [-0.1]}, "'uncertainty_bounds' must be a list of numbers in [0.0, 1.0]"),
        ({"uncertainty_bounds": [float("nan")]}, "'uncertainty_bounds' must be a list of numbers"),
        ({"uncertainty_bounds": [1.0]}, "'uncertainty_bounds' of group 'force' must be a relative bound in [0, 1)"),
        ({"uncertainty_bounds": [0.1, 0.2]}, "'uncertainty_bounds' must have 1 or 6 (= len(uncertainty_groups))"),
        ({"uncertainty_groups": ["a:Xu,Qq"]}, "group 'a': unknown parameter 'Qq'; allowed: ['Xu'"),
        ({"uncertainty_groups": ["a:Xu", "b:Yv,Xu"]}, "parameter 'Xu' is in both 'a' and 'b'"),
        ({"uncertainty_groups": ["a:Xu", "a:Yv"]}, "group name 'a' twice"),
        ({"uncertainty_groups": ["Xu,Yv"]}, "entry 'Xu,Yv' must be 'name:Key1,Key2,...'"),
        ({"uncertainty_groups": ["rotor:tau_f,Ab,Ba"]}, "tau_f may not share a factor with ['Ab', 'Ba']"),
        ({"uncertainty_groups": [1]}, "'uncertainty_groups' must be a list of strings"),
    ],
)
def test_bad_sets_are_refused_naming_the_field_and_range(values, needle):
    with pytest.raises(ConfigError) as exc:
        validate(values, "robust.yaml")
    assert needle in str(exc.value) and "robust.yaml" in str(exc.value)


def test_too_many_vertices_are_refused_with_the_count(model):
    keys = ("Xu", "Yv", "Zw", "Nr", "Lb", "Ma", "Nped", "Lu", "Mv")
    groups = [Group(f"g{k}", (key,), 0.1) for k, key in enumerate(keys)]
    with pytest.raises(
        ConfigError, match=r"has 512 vertices \(1 model file\(s\) x 2\^9 uncertain groups\); at most 256"
    ):
        uncertainty_set(model, groups)
    assert uncertainty_set(model, groups[:8]).vertex_count == MAX_VERTICES


def test_robust_config_spans_64_distinct_vertices_around_the_default(model):
    uset = from_params(load_config(ROBUST), model)
    assert [g.name for g in uset.groups] == [e.split(":")[0] for e in DEFAULT_GROUPS]
    delta = {g.name: g.delta for g in uset.groups}
    assert delta == {**{g.name: 0.2 for g in uset.groups}, "cyclic": 0.1}  # the stated set
    cyclic = {k for g in uset.groups if g.name == "cyclic" for k in g.keys}
    verts = uset.vertices()
    assert len(verts) == 64
    flat = np.array([np.concatenate([v.A.ravel(), v.B.ravel()]) for v in verts])
    assert len(np.unique(flat, axis=0)) == 64
    # every non-zero derivative moves by exactly its group's bound (cyclic +-10 %, the rest +-20 %), tau_f via 1/tau_f
    for v in verts:
        for key, p0 in model.params.items():
            d = 0.1 if key in cyclic else 0.2
            ratio = 1.0 / (v.params[key] / p0) if key == "tau_f" else v.params[key] / p0 if p0 else 1.0
            assert ratio == pytest.approx(1.0 - d) or ratio == pytest.approx(1.0 + d) or p0 == 0.0, key
    a = model.state_names.index("a")
    assert sorted({v.A[a, a] for v in verts}) == pytest.approx([-12.0, -8.0])  # -1/tau_f = -(1 +- 0.2) / 0.1


def test_no_bound_is_the_nominal_model(model):
    uset = from_params(validate({}), model)
    (v,) = uset.vertices()
    assert np.array_equal(v.A, model.A) and np.array_equal(v.B, model.B)


def _in_hull(vertices: np.ndarray, point: np.ndarray) -> bool:
    """Is ``point`` a convex combination of the rows of ``vertices``?  (LP feasibility, HiGHS)."""
    nv = vertices.shape[0]
    scale = np.abs(vertices).max(axis=0) + 1.0  # column scaling for the LP's tolerances
    A_eq = np.vstack([(vertices / scale).T, np.ones((1, nv))])
    b_eq = np.concatenate([point / scale, [1.0]])
    res = linprog(np.zeros(nv), A_eq=A_eq, b_eq=b_eq, bounds=(0, None), method="highs")
    return res.status == 0


def _flat(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    return np.concatenate([A.ravel(), B.ravel()])


def test_samples_lie_in_the_convex_hull_of_the_vertices(model):
    uset = from_params(load_config(ROBUST), model)
    V = np.array([_flat(v.A, v.B) for v in uset.vertices()])
    for i in range(25):
        assert _in_hull(V, _flat(*uset.sample(i, seed=3))), i
    # a model just outside the box is not in the hull (the LP can fail)
    outside = uset.model_at(model, np.array([1.0, 1.0, 1.25, 1.0, 1.0, 1.0]), "out")
    assert not _in_hull(V, _flat(outside.A, outside.B))


def test_a_factor_shared_by_tau_f_and_ab_would_leave_the_hull(model):
    # Why such a group is refused: Ab/tau_f is quadratic in the shared factor, and the centre model
    # (factor 1) is outside the hull of the two vertex models.
    uset = uncertainty_set(model, [Group("rotor", ("tau_f", "Ab"), 0.2)])
    V = np.array([_flat(v.A, v.B) for v in uset.vertices()])
    assert not _in_hull(V, _flat(model.A, model.B))
    assert _in_hull(V, 0.5 * V[0] + 0.5 * V[1])


def test_several_model_files_span_one_polytope(model, tmp_path):
    data = yaml.safe_load(config_file("raptor90se_hover.yaml").read_text())
    data["parameters"]["Xu"]["value"] = -0.2  # a second operating point
    data["parameters"]["Mu"]["value"] = 0.3
    second = tmp_path / "cruise.yaml"
    second.write_text(yaml.safe_dump(data))
    params = validate(
        {
            "uncertainty_groups": ["cyclic:Alon,Blat"],
            "uncertainty_bounds": [0.1],
            "uncertainty_model_files": [str(second), ""],
        }
    )
    uset = from_params(params, model)
    assert uset.vertex_count == 4
    V = np.array([_flat(v.A, v.B) for v in uset.vertices()])
    other = parse_model(data, "cruise")
    for i in range(10):
        assert _in_hull(V, _flat(*uset.sample(i, seed=1))), i
    assert _in_hull(V, _flat(other.A, other.B)) and _in_hull(V, _flat(model.A, model.B))
    with pytest.raises(
        ConfigError, match=r"^a sample of several model files is a mix of \(A, B\) without a parameter set$"
    ):
        uset.sample_model(0, 1)


def test_samples_depend_on_seed_and_index_only(model):
    uset = from_params(load_config(ROBUST), model)
    forward = [uset.sample(i, 5)[0] for i in range(4)]
    backward = [uset.sample(i, 5)[0] for i in reversed(range(4))][::-1]
    assert all(np.array_equal(a, b) for a, b in zip(forward, backward, strict=True))
    assert not np.array_equal(uset.sample(0, 5)[0], uset.sample(0, 6)[0])
    assert not np.array_equal(forward[0], forward[1])
    assert np.array_equal(uset.sample_model(2, 5).A, forward[2])


def test_parse_groups_broadcasts_one_bound_and_keeps_exact_groups():
    groups = parse_groups(["a:Xu", "b:Yv,Yb", " "], [0.3])
    assert [(g.name, g.keys, g.delta) for g in groups] == [("a", ("Xu",), 0.3), ("b", ("Yv", "Yb"), 0.3)]


@given(
    st.lists(st.sampled_from(PARAMETER_KEYS), min_size=1, max_size=12, unique=True),
    st.integers(min_value=1, max_value=4),
    st.floats(min_value=0.0, max_value=1.0, exclude_max=True),
)
def test_any_partition_of_keys_parses_unless_tau_f_shares_a_divided_key(keys, parts, delta):
    chunks = [keys[i::parts] for i in range(parts) if keys[i::parts]]
    entries = [f"g{i}:" + ",".join(chunk) for i, chunk in enumerate(chunks)]
    clash = any("tau_f" in c and {"Ab", "Ba", "Alon", "Alat", "Blon", "Blat"} & set(c) for c in chunks)
    if clash:
        with pytest.raises(ConfigError, match="tau_f may not share a factor"):
            parse_groups(entries, [delta])
        return
    groups = parse_groups(entries, [delta])
    assert [list(g.keys) for g in groups] == chunks and all(g.delta == delta for g in groups)


@given(st.text(alphabet="abcdefghijklmnopqrstuvwxyzXYZ_", min_size=1, max_size=8))
def test_any_unknown_key_is_refused(key):
    if key in PARAMETER_KEYS:
        return
    with pytest.raises(ConfigError, match=f"unknown parameter '{key}'"):
        parse_groups([f"g:Xu,{key}"], [0.1])


def test_vertex_models_are_named_by_file_and_corner_in_product_order(model):
    uset = uncertainty_set(
        model, [Group("cyclic", ("Alon", "Blat"), 0.3), Group("off", ("Xu",), 0.0), Group("heave", ("Zw",), 0.25)]
    )
    assert [g.name for g in uset.groups] == ["cyclic", "heave"]  # a zero bound is no uncertain group
    verts = uset.vertices()
    assert [v.name for v in verts] == [
        "raptor90se_hover@cyclic=0.7,heave=0.75",
        "raptor90se_hover@cyclic=0.7,heave=1.25",
        "raptor90se_hover@cyclic=1.3,heave=0.75",
        "raptor90se_hover@cyclic=1.3,heave=1.25",
    ]
    for v, (s_c, s_h) in zip(verts, [(0.7, 0.75), (0.7, 1.25), (1.3, 0.75), (1.3, 1.25)], strict=True):
        expected = {**model.params, "Alon": model.params["Alon"] * s_c, "Blat": model.params["Blat"] * s_c}
        expected["Zw"] = model.params["Zw"] * s_h
        assert v.params == expected and v.g == model.g
        ref = parse_model(_model_data(expected), "ref")  # the model file's own construction of (A, B)
        assert np.array_equal(v.A, ref.A) and np.array_equal(v.B, ref.B)


def _model_data(params: dict[str, float]) -> dict:
    data = yaml.safe_load(config_file("raptor90se_hover.yaml").read_text())
    for key, value in params.items():
        data["parameters"][key]["value"] = value
    return data


def test_tau_f_is_scaled_through_its_inverse(model):
    uset = uncertainty_set(model, [Group("lag", ("tau_f",), 0.2)])
    lo, hi = uset.vertices()
    assert lo.params["tau_f"] == model.params["tau_f"] / 0.8 and hi.params["tau_f"] == model.params["tau_f"] / 1.2
    assert {k: v for k, v in lo.params.items() if k != "tau_f"} == {
        k: v for k, v in model.params.items() if k != "tau_f"
    }


def test_sample_factors_fill_the_box_and_one_file_has_weight_one(model):
    uset = uncertainty_set(model, [Group("a", ("Xu",), 0.1), Group("b", ("Yv",), 0.4)])
    draws = [uset.sample_factors(np.random.default_rng(k)) for k in range(200)]
    f = np.array([d[1] for d in draws])
    assert all(d[0].tolist() == [1.0] for d in draws)
    # uniform on [1 - delta, 1 + delta] per group: inside, and reaching both outer quarters
    for j, delta in enumerate((0.1, 0.4)):
        assert f[:, j].min() >= 1.0 - delta and f[:, j].max() <= 1.0 + delta
        assert f[:, j].min() < 1.0 - delta / 2 and f[:, j].max() > 1.0 + delta / 2
    A, B = uset.sample(3, seed=9)
    m = uset.sample_model(3, seed=9)
    assert np.array_equal(A, m.A) and np.array_equal(B, m.B) and m.name == "raptor90se_hover#sample3"
    assert m.params["Xu"] != model.params["Xu"] and m.params["Yv"] != model.params["Yv"]


def test_several_files_draw_weights_on_the_simplex(model):
    other = parse_model(_model_data({"Xu": -0.2}), "other")
    uset = uncertainty_set(model, [Group("a", ("Yv",), 0.2)], [other])
    w = np.array([uset.sample_factors(np.random.default_rng(k))[0] for k in range(100)])
    assert w.shape == (100, 2) and np.all(w >= 0.0) and np.allclose(w.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    assert w[:, 0].min() < 0.25 and w[:, 0].max() > 0.75  # uniform on the simplex, not one corner
    xu = model.state_names.index("u")
    # the A[u, u] entry is Xu, a mix of -0.2 and the nominal's, per the draw's weights
    for i in range(5):
        A, _ = uset.sample(i, seed=2)
        lo, hi = sorted([model.params["Xu"], -0.2])
        assert lo - 1e-12 <= A[xu, xu] <= hi + 1e-12
    assert len({float(uset.sample(i, seed=2)[0][xu, xu]) for i in range(5)}) == 5


@pytest.mark.parametrize(
    ("entries", "needle"),
    [
        (["Xu"], "entry 'Xu' must be 'name:Key1,Key2,...'"),
        ([":Xu"], "entry ':Xu' must be 'name:Key1,Key2,...'"),
        (["a:"], "entry 'a:' must be 'name:Key1,Key2,...'"),
        (["a: , "], "entry 'a: , ' must be 'name:Key1,Key2,...'"),
        (["a:b:Xu"], "group 'a': unknown parameter 'b:Xu'"),  # the name ends at the first colon
    ],
)
def test_malformed_entries_are_refused(entries, needle):
    with pytest.raises(ConfigError) as exc:
        parse_groups(entries, [0.1])
    assert needle in str(exc.value)


@pytest.mark.parametrize("delta", [1.0, -1e-12, float("nan"), float("inf"), "0.1", None])
def test_bounds_outside_zero_one_are_refused(delta):
    with pytest.raises(ConfigError, match=r"^'uncertainty_bounds' of group 'a' must be a relative bound in \[0, 1\)"):
        parse_groups(["a:Xu"], [delta])


def test_names_and_keys_are_stripped_and_bounds_given_per_group():
    groups = parse_groups([" a : Xu , Yv ", "b:Zw"], [0.0, 0.5])
    assert [(g.name, g.keys, g.delta) for g in groups] == [("a", ("Xu", "Yv"), 0.0), ("b", ("Zw",), 0.5)]
    assert isinstance(parse_groups(["a:Xu"], [0])[0].delta, float)
    with pytest.raises(
        ConfigError, match=r"^'uncertainty_bounds' must have 1 or 2 \(= len\(uncertainty_groups\)\) entries, got 3$"
    ):
        parse_groups(["a:Xu", "b:Yv"], [0.1, 0.2, 0.3])


def test_tau_f_may_share_a_factor_with_a_key_it_does_not_divide():
    (g,) = parse_groups(["rotor:tau_f,Xu"], [0.1])
    assert g.keys == ("tau_f", "Xu")
    with pytest.raises(ConfigError) as exc:
        parse_groups(["rotor:Blat,tau_f,Alon"], [0.1])
    assert str(exc.value) == (
        "'uncertainty_groups' group 'rotor': tau_f may not share a factor with ['Alon', 'Blat'] (entries "
        "Alon/tau_f would be quadratic in it, not multi-affine); put tau_f in its own group"
    )


def test_two_files_count_twice_towards_the_vertex_limit(model):
    other = parse_model(_model_data({"Xu": -0.2}), "other")
    keys = ("Xu", "Yv", "Zw", "Nr", "Lb", "Ma", "Nped", "Lu")
    groups = [Group(f"g{k}", (key,), 0.1) for k, key in enumerate(keys)]
    assert uncertainty_set(model, groups[:7], [other]).vertex_count == 256
    with pytest.raises(ConfigError) as exc:
        uncertainty_set(model, groups, [other])
    assert str(exc.value) == (
        "the uncertainty set has 512 vertices (2 model file(s) x 2^8 uncertain groups); at most 256 are allowed: "
        "merge groups or drop model files"
    )


def test_from_params_loads_the_model_file_when_no_nominal_is_given(model, tmp_path):
    path = tmp_path / "m.yaml"
    path.write_text(yaml.safe_dump(_model_data({"Xu": -0.3})))
    uset = from_params(validate({"model_file": str(path), "uncertainty_groups": ["a:Yv"], "uncertainty_bounds": [0.1]}))
    assert uset.nominals[0].params["Xu"] == -0.3 and [g.name for g in uset.groups] == ["a"]
    (default,) = from_params(validate({})).nominals
    assert np.array_equal(default.A, model.A)


ACTUATOR_SET = {"uncertainty_bounds": [0.2], "uncertainty_servo_omega": 0.2, "uncertainty_actuator_delay": [0.02, 0.05]}


@pytest.mark.parametrize(
    ("values", "needle"),
    [
        ({"uncertainty_servo_omega": 1.0}, "'uncertainty_servo_omega' must be a relative bound in [0, 1)"),
        ({"uncertainty_servo_omega": -0.1}, "'uncertainty_servo_omega' must be a number in [0.0, 1.0]"),
        ({"uncertainty_servo_omega": 0.1, "servo_omega": [0.0]}, "'uncertainty_servo_omega' must be 0 without servos"),
        ({"uncertainty_actuator_delay": [0.04, 0.05]}, "0 <= lo <= actuator_delay (0.03) <= hi and lo < hi"),
        ({"uncertainty_actuator_delay": [0.02, 0.025]}, "0 <= lo <= actuator_delay (0.03) <= hi and lo < hi"),
        ({"uncertainty_actuator_delay": [0.03, 0.03]}, "must be [0.0, 0.0] (exact) or a range [lo, hi]"),
        (
            {"uncertainty_actuator_delay": [0.02]},
            "'uncertainty_actuator_delay' must be a list of numbers in [0.0, 0.5]",
        ),
        (
            {"uncertainty_actuator_delay": [0.02, 0.6]},
            "'uncertainty_actuator_delay' must be a list of numbers in [0.0, 0.5]",
        ),
    ],
)
def test_bad_actuator_groups_are_refused_naming_the_field_and_range(values, needle):
    with pytest.raises(ConfigError) as exc:
        validate(values, "actuator.yaml")
    assert needle in str(exc.value) and "actuator.yaml" in str(exc.value)


def test_actuator_groups_count_as_groups_of_the_set(model):
    """Each doubles the vertex count (towards MAX_VERTICES), and is described with its range."""
    uset = from_params(validate(ACTUATOR_SET), model)
    assert uset.vertex_count == 2 ** (6 + 2) == MAX_VERTICES
    assert len(uset.vertices()) == 2**6  # the model vertices; the actuator's corners are the flying loop's
    assert uset.actuator.describe() == {"servo_omega_factor": [0.8, 1.2], "actuator_delay": [0.02, 0.05]}
    groups = parse_groups(["a:Xu", "b:Yv", "c:Zw", "d:Nr", "e:Lb", "f:Ma", "g:Nped"], [0.1])
    with pytest.raises(ConfigError, match=r"has 512 vertices \(1 model file\(s\) x 2\^9 uncertain groups, 2 of the"):
        uncertainty_set(model, groups, (), uset.actuator)
    assert from_params(validate({}), model).actuator.count == 0


def test_a_samples_actuator_is_drawn_after_its_model_factors(model):
    """Sample i's model is the same with the actuator groups on; its actuator continues the same generator."""
    on = from_params(validate(ACTUATOR_SET), model)
    off = from_params(validate({"uncertainty_bounds": [0.2]}), model)
    nominal = actuator_from_params(validate({}), 4)
    draws = []
    for i in range(50):
        np.testing.assert_array_equal(on.sample(i, 3)[0], off.sample(i, 3)[0])
        rng = sample_rng(3, i)
        rng.uniform(size=6)  # the six model factors
        s, d = rng.uniform([0.8, 0.02], [1.2, 0.05])
        act = on.sample_actuator(i, 3, nominal)
        np.testing.assert_array_equal(act.omega, nominal.omega * s)
        assert act.actuator_delay == d and act.computation_delay == nominal.computation_delay
        np.testing.assert_array_equal(act.damping, nominal.damping)
        draws.append((s, d))
    s, d = np.array(draws).T
    assert 0.8 <= s.min() < 0.85 and 1.15 < s.max() <= 1.2 and 0.02 <= d.min() < 0.025 and 0.045 < d.max() <= 0.05


def test_actuator_corners_are_the_box_corners_in_product_order():
    nominal = actuator_from_params(validate({}), 4)
    unc = ActuatorUncertainty(0.1, (0.02, 0.05))
    corners = unc.corners(nominal)
    assert [label for label, _ in corners] == [
        "servo_omega_factor=0.9,actuator_delay=0.02",
        "servo_omega_factor=0.9,actuator_delay=0.05",
        "servo_omega_factor=1.1,actuator_delay=0.02",
        "servo_omega_factor=1.1,actuator_delay=0.05",
    ]
    for (_, act), (s, d) in zip(corners, [(0.9, 0.02), (0.9, 0.05), (1.1, 0.02), (1.1, 0.05)], strict=True):
        np.testing.assert_array_equal(act.omega, nominal.omega * s)
        assert act.actuator_delay == d
    assert ActuatorUncertainty().corners(nominal) == []
    assert ActuatorUncertainty(0.0, (0.0, 0.04)).count == 1


@pytest.mark.parametrize(
    "values",
    [
        {"uncertainty_actuator_delay": [0.0, 0.04]},  # lo at 0
        {"uncertainty_actuator_delay": [0.03, 0.05]},  # lo at actuator_delay
        {"uncertainty_actuator_delay": [0.02, 0.03]},  # hi at actuator_delay
        {"uncertainty_servo_omega": 0.5, "servo_omega": [0.5]},  # a slow servo is a servo
        {"uncertainty_servo_omega": 0.1, "servo_omega": [0.0, 0.0, 0.0, 44.0]},  # one servo is enough
    ],
)
def test_actuator_groups_at_the_ends_of_their_ranges_are_accepted(values):
    unc = from_params(validate(values)).actuator
    assert unc.count == 1
    assert unc.describe() == (
        {"actuator_delay": values["uncertainty_actuator_delay"]}
        if "uncertainty_actuator_delay" in values
        else {"servo_omega_factor": [1.0 - values["uncertainty_servo_omega"], 1.0 + values["uncertainty_servo_omega"]]}
    )


def test_a_servo_factor_without_servos_is_refused_in_one_exact_line():
    with pytest.raises(ConfigError) as exc:
        validate({"uncertainty_servo_omega": 0.1, "servo_omega": [0.0]}, "a.yaml")
    assert str(exc.value) == "a.yaml: 'uncertainty_servo_omega' must be 0 without servos (every 'servo_omega' is 0)"


def test_one_actuator_group_leaves_the_other_fields_nominal():
    nominal = actuator_from_params(validate({}), 4)
    for _, act in ActuatorUncertainty(0.0, (0.02, 0.05)).corners(nominal):
        np.testing.assert_array_equal(act.omega, nominal.omega)
    for _, act in ActuatorUncertainty(0.3).corners(nominal):
        assert act.actuator_delay == nominal.actuator_delay
    assert ActuatorUncertainty().draw(np.random.default_rng(0), nominal) is nominal
