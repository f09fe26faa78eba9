"""Uncertainty sets: refused bounds, vertex enumeration, samples inside the vertex hull (an LP), seeding."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st
from scipy.optimize import linprog

from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.hover import PARAMETER_KEYS, parse_model
from heli_lmi_ros.model.uncertainty import (
    DEFAULT_GROUPS,
    MAX_VERTICES,
    Group,
    from_params,
    parse_groups,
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
    groups = [Group(f"g{k}", (key,), 0.1) for k, key in enumerate(("Xu", "Yv", "Zw", "Nr", "Lb", "Ma", "Nped"))]
    with pytest.raises(
        ConfigError, match=r"has 128 vertices \(1 model file\(s\) x 2\^7 uncertain groups\); at most 64"
    ):
        uncertainty_set(model, groups)
    assert uncertainty_set(model, groups[:6]).vertex_count == MAX_VERTICES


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
    with pytest.raises(ConfigError, match="several model files"):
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
