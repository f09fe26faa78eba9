"""Model loading, matrix assembly against the data README, and validation errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.model.hover import INPUT_NAMES, PARAMETER_KEYS, STATE_NAMES, build_matrices, load_model, parse_model
from heli_lmi_ros.paths import config_file


def test_matrices_follow_the_mettler_rows(model):
    A, B, p = model.A, model.B, model.params
    i = {n: k for k, n in enumerate(STATE_NAMES)}
    assert A.shape == (11, 11) and B.shape == (11, 4)
    assert A[i["u"], i["theta"]] == -model.g and A[i["v"], i["phi"]] == model.g
    # Flapping rows are stored in Mettler form and divided by tau_f (data README section 2).
    assert A[i["a"], i["a"]] == pytest.approx(-1.0 / p["tau_f"])
    assert A[i["a"], i["b"]] == pytest.approx(p["Ab"] / p["tau_f"])
    assert B[i["a"], INPUT_NAMES.index("lon")] == pytest.approx(p["Alon"] / p["tau_f"])
    assert B[i["r"], INPUT_NAMES.index("ped")] == p["Nped"]
    assert A[i["psi"], i["r"]] == 1.0 and A[i["a"], i["q"]] == -1.0


def test_eigenvalues_match_the_data_readme(model):
    # data README section 6, printed to 2-3 decimals: the tolerance is that rounding.
    expected = [-5.07 + 19.62j, -4.93 + 13.68j, -1.420, -0.827, -0.066 + 0.298j, -0.017 + 0.242j, 0.0]
    ev = np.linalg.eigvals(model.A)
    for e in expected:
        assert np.min(np.abs(ev - e)) < 0.006, e


def test_pbh_controllability_margin(model):
    # data README section 6: min sigma[A - lambda I, B] = 0.97 over the eigenvalues.
    n = model.A.shape[0]
    margins = [
        np.linalg.svd(np.hstack([model.A - lam * np.eye(n), model.B]), compute_uv=False)[-1]
        for lam in np.linalg.eigvals(model.A)
    ]
    assert min(margins) == pytest.approx(0.97, abs=0.005)


def _data():
    return yaml.safe_load(config_file("raptor90se_hover.yaml").read_text())


@pytest.mark.parametrize(
    ("mutate", "needle"),
    [
        (lambda d: d["parameters"].pop("Zw"), "missing parameter(s) ['Zw']"),
        (lambda d: d["parameters"].update(Zq={"value": 1.0}), "unknown parameter(s) ['Zq']"),
        (lambda d: d["parameters"]["Xu"].update(value="fast"), "'parameters.Xu' must be a finite number"),
        (lambda d: d["parameters"]["Lb"].update(value=math.nan), "'parameters.Lb' must be a finite number"),
        (lambda d: d["parameters"]["Ma"].update(value=math.inf), "'parameters.Ma' must be a finite number"),
        (lambda d: d["parameters"]["tau_f"].update(value=0.0), "tau_f' must be > 0"),
        (lambda d: d.update(g=-9.81), "'g' must be > 0"),
        (lambda d: d.update(colour="red"), "unknown top-level key(s) ['colour']"),
    ],
)
def test_bad_model_names_the_field_and_the_file(mutate, needle):
    data = _data()
    mutate(data)
    with pytest.raises(ConfigError) as exc:
        parse_model(data, "my_model.yaml")
    assert needle in str(exc.value) and "my_model.yaml" in str(exc.value)


def test_bad_model_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read model file"):
        load_model(tmp_path / "absent.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("parameters: [unclosed")
    with pytest.raises(ConfigError, match=r"bad\.yaml: not valid YAML"):
        load_model(bad)
    bad.write_text("- a list")
    with pytest.raises(ConfigError) as exc:
        load_model(bad)
    assert str(exc.value) == f"{bad}: a model file must be a mapping, got list"
    with pytest.raises(ConfigError, match=r"^<model>: a model file must be a mapping, got str$"):
        parse_model("text")


def test_every_parameter_has_a_source():
    params = _data()["parameters"]
    assert set(params) == set(PARAMETER_KEYS)
    assert all(isinstance(v, dict) and v.get("source") for v in params.values())


@pytest.mark.parametrize(
    ("mutate", "needle"),
    [
        (lambda d: d.update(parameters=[1, 2]), "missing mapping 'parameters'"),
        (lambda d: d.pop("parameters"), "missing mapping 'parameters'"),
        (lambda d: d.update(g="9.81"), "'g' must be a finite number, got '9.81'"),
        (lambda d: d.update(g=True), "'g' must be a finite number, got True"),
        (lambda d: d.update(g=0.0), "'g' must be > 0 m/s^2, got 0.0"),
        (lambda d: d["parameters"]["Zw"].update(value=True), "'parameters.Zw' must be a finite number, got True"),
        (lambda d: d["parameters"]["Zw"].pop("value"), "'parameters.Zw' must be a finite number, got None"),
        (lambda d: d["parameters"]["tau_f"].update(value=-0.1), "parameters.'tau_f' must be > 0 s, got -0.1"),
    ],
)
def test_more_bad_models(mutate, needle):
    data = _data()
    mutate(data)
    with pytest.raises(ConfigError) as exc:
        parse_model(data, "my_model.yaml")
    assert str(exc.value).startswith("my_model.yaml: ") and needle in str(exc.value)


def test_plain_numbers_name_and_default_gravity():
    data = _data()
    data["parameters"] = {k: v["value"] for k, v in data["parameters"].items()}  # bare numbers are accepted
    data["parameters"]["Xu"] = -1  # an int too
    data.pop("g")
    data.pop("model")
    m = parse_model(data, "/tmp/some_heli.yaml")
    assert m.name == "some_heli" and m.g == 9.81 and m.params["Xu"] == -1.0 and isinstance(m.params["Xu"], float)
    assert m.A[0, 2] == -9.81
    data["model"] = "named"
    assert parse_model(data).name == "named"
    data["g"] = 0.5  # any positive gravity
    assert parse_model(data).g == 0.5


def test_every_matrix_entry(rng):
    """Each entry of A, B (paper eq. 27-28, flapping rows / tau_f) from random derivatives; all others zero."""
    p = {k: float(v) for k, v in zip(PARAMETER_KEYS, rng.uniform(0.5, 2.0, len(PARAMETER_KEYS)), strict=True)}
    g, tf = 9.7, p["tau_f"]
    A, B = build_matrices(p, g)
    i = {n: k for k, n in enumerate(STATE_NAMES)}
    j = {n: k for k, n in enumerate(INPUT_NAMES)}
    a_entries = {
        ("u", "u"): p["Xu"], ("u", "theta"): -g, ("u", "a"): p["Xa"],
        ("v", "v"): p["Yv"], ("v", "phi"): g, ("v", "b"): p["Yb"],
        ("theta", "q"): 1.0, ("phi", "p"): 1.0,
        ("q", "u"): p["Mu"], ("q", "v"): p["Mv"], ("q", "a"): p["Ma"], ("q", "w"): p["Mw"],
        ("p", "u"): p["Lu"], ("p", "v"): p["Lv"], ("p", "b"): p["Lb"], ("p", "w"): p["Lw"],
        ("a", "q"): -1.0, ("a", "a"): -1.0 / tf, ("a", "b"): p["Ab"] / tf,
        ("b", "p"): -1.0, ("b", "a"): p["Ba"] / tf, ("b", "b"): -1.0 / tf,
        ("w", "a"): p["Za"], ("w", "b"): p["Zb"], ("w", "w"): p["Zw"], ("w", "r"): p["Zr"],
        ("r", "v"): p["Nv"], ("r", "p"): p["Np"], ("r", "w"): p["Nw"], ("r", "r"): p["Nr"],
        ("psi", "r"): 1.0,
    }  # fmt: skip
    b_entries = {
        ("a", "lon"): p["Alon"] / tf, ("a", "lat"): p["Alat"] / tf,
        ("b", "lon"): p["Blon"] / tf, ("b", "lat"): p["Blat"] / tf,
        ("w", "col"): p["Zcol"], ("r", "col"): p["Ncol"], ("r", "ped"): p["Nped"],
    }  # fmt: skip
    A_ref, B_ref = np.zeros((11, 11)), np.zeros((11, 4))
    for (row, col), v in a_entries.items():
        A_ref[i[row], i[col]] = v
    for (row, col), v in b_entries.items():
        B_ref[i[row], j[col]] = v
    np.testing.assert_array_equal(A, A_ref)
    np.testing.assert_array_equal(B, B_ref)
