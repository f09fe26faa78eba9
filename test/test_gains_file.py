"""Gains files: the YAML a reviewer reads, the bit-exact round trip, each refusal in one line, synth --out.

Every test reuses the session's syntheses (conftest.py); loading never solves, so only the tests that
re-certify take about a second each.
"""

from __future__ import annotations

import copy
import dataclasses
import errno
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from models import write_no_controls

from heli_lmi_ros.cli import main
from heli_lmi_ros.design.result import SynthesisResult
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.gains_file import (
    KEYS,
    LAGS_KEY,
    check_document,
    claims_of,
    dump_yaml,
    gains_digest,
    load_gains_file,
    matrix_entries,
    matrix_from_entries,
    matrix_from_rows,
    matrix_rows,
    parse_yaml,
    plain,
    read_gains_file,
    reference_columns,
    write_gains_file,
)
from heli_lmi_ros.model import actuators
from heli_lmi_ros.model.actuators import IDEAL_PARAMS
from heli_lmi_ros.paths import config_file, write_new_file
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.settings import validate

#: The overrides conftest.py's session syntheses were built from.
OVERRIDES = {
    "tracking": IDEAL_PARAMS,
    "flying": {},
    "paper_tau1": {"mode": "paper", "tau1": 1.0, **IDEAL_PARAMS},
    "certified": {"design": "hinf", **IDEAL_PARAMS},
}
DEFAULTS = validate(IDEAL_PARAMS)  # the session's designs of the ideal loop (conftest.py)


@pytest.fixture(scope="module")
def written(tmp_path_factory, tracking):
    """The default (tracking) design's gains file."""
    design, gains, certs = tracking
    return write_gains_file(tmp_path_factory.mktemp("gains") / "tracking.yaml", design, gains, certs, DEFAULTS)


@pytest.fixture(scope="module")
def written_flying(tmp_path_factory, flying):
    """The default design's gains file: the sampled design of the loop that flies."""
    design, gains, certs = flying
    return write_gains_file(tmp_path_factory.mktemp("gains") / "flying.yaml", design, gains, certs, validate({}))


@pytest.fixture(scope="module")
def written_paper(tmp_path_factory, paper_tau1):
    design, gains, certs = paper_tau1
    params = validate(OVERRIDES["paper_tau1"])
    return write_gains_file(tmp_path_factory.mktemp("gains") / "paper.yaml", design, gains, certs, params)


def _doc(path):
    return yaml.safe_load(Path(path).read_text())


def _matrix(doc, key, rows):
    """A K or L of a document, in the file's own row and column order."""
    return np.array([list(doc[key][r].values()) for r in rows], dtype=float)


def _reseal(doc, design):
    """What someone who edits the numbers and recomputes the digest by hand would write."""
    s = design.system
    K, L = _matrix(doc, "K", s.input_names), _matrix(doc, "L", s.input_names)
    X = None if doc["X"] is None else np.array([doc["X"][r] for r in s.state_names])
    doc["gains_sha256"] = gains_digest(
        doc["mode"], K, L, X, doc["gamma"], doc["tau1"], doc["tau2"], doc["claims"], doc[LAGS_KEY]
    )
    return doc


def _edited(src, dst, change):
    doc = copy.deepcopy(_doc(src))
    change(doc)
    dst.write_text(dump_yaml(doc))
    return dst


def _one_line(msg, path):
    assert "\n" not in msg and f"gains file {path}" in msg, msg


def _refused(path, design, params, *needles):
    with pytest.raises(ConfigError) as exc:
        load_gains_file(path, design, params)
    msg = str(exc.value)
    _one_line(msg, path)
    for needle in needles:
        assert needle in msg, msg
    return msg


# --- round trip ----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("case", list(OVERRIDES))
def test_round_trip_gives_the_same_gains_and_certificates(case, request, tmp_path):
    design, gains, certs = request.getfixturevalue(case)
    params = validate(OVERRIDES[case])
    path = write_gains_file(tmp_path / "g.yaml", design, gains, certs, params)
    loaded, recomputed = load_gains_file(path, design, params)
    assert loaded.K.tobytes() == gains.K.tobytes() and loaded.L.tobytes() == gains.L.tobytes()
    assert (loaded.X is None and gains.X is None) or loaded.X.tobytes() == gains.X.tobytes()
    assert loaded.gamma == gains.gamma and loaded.mode == gains.mode
    assert loaded.ok and loaded.status == gains.status == ("optimal" if case == "paper_tau1" else "certified")
    assert loaded.lags == gains.lags  # (0,): u = K x_a + L r; the sampled design's FIR taps
    # every certificate was computed again, and agrees with the one recorded when the file was written
    assert recomputed["checks"] == certs["checks"]
    assert recomputed["hinf_norm"] == certs["hinf_norm"]
    assert recomputed["step_set_bound"] == certs["step_set_bound"]
    assert (gains.reason == "") == (loaded.reason == "")  # the paper design's unconfirmed claims stay named


def test_the_file_reads_well_in_a_diff(written, tracking, tmp_path):
    design, gains, certs = tracking
    text = written.read_text()
    assert "!!" not in text and "&id" not in text and "*id" not in text  # plain YAML: no tags, no aliases
    doc = yaml.safe_load(text)
    assert tuple(doc) == KEYS and doc["status"] == "certified" and doc["design"] == "tracking"
    assert doc[LAGS_KEY] == [0] and doc["control_rate"] == 100.0
    lines = text.splitlines()
    for name, columns in (("K", doc["state_names"]), ("L", doc["reference_names"])):
        # one gain per line, under its input, keyed by the state or reference it multiplies
        at = lines.index(f"{name}:") + 1
        for inp in doc["input_names"]:
            assert lines[at] == f"  {inp}:"
            for k, col in enumerate(columns):
                key, value = lines[at + 1 + k].split(": ")
                assert key == f"    {col}" and isinstance(yaml.safe_load(value), float)
            at += 1 + len(columns)
    assert doc["model"]["sha256"] and doc["actuators"]["sha256"] == actuators.from_params(DEFAULTS, 4).digest()
    assert doc["design_parameters"]["authority_margin"] == 0.8 and "certificates" in doc
    assert doc["claims"]["authority_margin"] == 0.8 and doc["claims"]["decay_rate"] == 1.0
    json.dumps(doc["certificates"])  # JSON-ready
    again = write_gains_file(tmp_path / "again.yaml", design, gains, certs, DEFAULTS)
    assert again.read_bytes() == written.read_bytes()  # nothing in it changes from run to run


def test_one_edited_gain_is_one_changed_line_that_names_it(written, tmp_path):
    edited = _edited(written, tmp_path / "e.yaml", lambda d: d["K"]["lat"].__setitem__("phi", 1.5))
    before = [line for line in written.read_text().splitlines() if not line.startswith("#")]  # the header
    after = edited.read_text().splitlines()
    changed = [(a, b) for a, b in zip(before, after, strict=True) if a != b]
    assert len(changed) == 1 and changed[0][1] == "    phi: 1.5"


_FLOATS = st.floats(allow_nan=False, allow_infinity=False, allow_subnormal=True)


@given(arrays(np.float64, st.tuples(st.integers(1, 6), st.integers(1, 9)), elements=_FLOATS))
def test_yaml_matrices_round_trip_bit_for_bit(M):
    rows, cols = [f"r{i}" for i in range(M.shape[0])], [f"c{j}" for j in range(M.shape[1])]
    text = dump_yaml({"M": matrix_entries(M, rows, cols), "X": matrix_rows(M, rows)})
    assert text.count("\n") == 2 + M.shape[0] * (1 + M.shape[1]) + M.shape[0]  # one entry / one row per line
    assert parse_yaml(text) == yaml.safe_load(text)  # libyaml's parser and PyYAML's agree
    doc = parse_yaml(text)
    back = matrix_from_entries(doc["M"], "M", rows, cols, "cols", "test")
    back_rows = matrix_from_rows(doc["X"], "X", rows, cols, "cols", "test")
    assert back.tobytes() == M.tobytes() == back_rows.tobytes()  # -0.0, subnormals, the largest floats
    assert gains_digest("paper", back, back, None, 1.0, None, None, {}) == gains_digest(
        "paper", M, M, None, 1.0, None, None, {}
    )


def test_records_become_plain_yaml_and_objects_are_no_claims():
    @dataclasses.dataclass
    class Result:
        margin: np.float64
        roots: np.ndarray

    value = {"r": Result(np.float64(6.5), np.array([1 + 2j])), 2: (np.bool_(True), Path("/x")), "n": None}
    assert plain(value, sort_keys=True) == {"2": [True, "/x"], "n": None, "r": {"margin": 6.5, "roots": [[1.0, 2.0]]}}
    assert yaml.safe_load(dump_yaml(plain(value))) == plain(value)
    gains = SynthesisResult(
        "optimal",
        "",
        "certified",
        design="tracking",
        report={"q": np.float64(2.0), "w": (1.0, 2), "obj": Path("/x"), "M": np.eye(2)},
    )
    assert claims_of(gains) == {"design": "tracking", "q": 2.0, "w": [1.0, 2]}


# --- refusals: one line naming the file and the field; no gains -------------------------------------------------


REFUSALS = {
    "missing key": (lambda d: d.pop("L"), "missing key(s) ['L']"),
    "unknown key": (lambda d: d.update(note="ok"), "unknown key(s) ['note']"),
    "wrong shape: a gain less": (
        lambda d: d["K"]["lon"].pop("psi"),
        "'K.lon' must have the 15 columns state_names",
        "missing ['psi'], unknown []",
    ),
    "wrong shape: a gain more": (
        lambda d: d["L"]["col"].update({"r": 0.0}),
        "'L.col' must have the 4 columns reference_names",
        "unknown ['r']",
    ),
    "wrong shape: a row less": (lambda d: d["L"].pop("ped"), "'L' must be 4 x 4", "missing rows ['ped']"),
    "wrong shape: rows as lists": (
        lambda d: d.update(K={r: list(v.values()) for r, v in d["K"].items()}),
        "'K.lon' must have the 15 columns state_names, a mapping of names to values; got a list",
    ),
    "not a matrix": (lambda d: d.update(K=[[0.0] * 15] * 4), "'K' must be 4 x 15", "got a list"),
    "NaN": (lambda d: d["K"]["lat"].__setitem__("phi", math.nan), "'K.lat.phi' must be a finite number, got nan"),
    "inf": (lambda d: d["L"]["col"].__setitem__("u", -math.inf), "'L.col.u' must be a finite number, got -inf"),
    "an int beyond the floats": (
        lambda d: d["L"]["col"].__setitem__("u", 10**400),
        "'L.col.u' must be a finite number, got 1000000000",
    ),
    "text for a number": (lambda d: d.update(gamma="small"), "'gamma' must be a finite number, got 'small'"),
    "edited number": (
        lambda d: d["K"]["lon"].__setitem__("u", d["K"]["lon"]["u"] * (1 + 1e-12)),
        "'gains_sha256' does not match K, L, X, gamma, tau1, tau2, mode, lags and claims",
    ),
    "swapped columns": (
        lambda d: d["K"].__setitem__("lon", {**d["K"]["lon"], "u": d["K"]["lon"]["v"], "v": d["K"]["lon"]["u"]}),
        "'gains_sha256' does not match",
    ),
    "edited claim": (lambda d: d["claims"].update(step_set_bound=0.5), "'gains_sha256' does not match"),
    "names": (lambda d: d.update(input_names=["a", "b", "c", "d"]), "'input_names' is ['a', 'b', 'c', 'd']"),
    "mode": (lambda d: d.update(mode="paper"), "'mode' is 'paper', the configured mode is 'certified'"),
    "design": (lambda d: d.update(design="hinf"), "'design' is 'hinf', the configured design is 'tracking'"),
    "X for the tracking design": (
        lambda d: d.update(X={n: [0.0] * 15 for n in d["state_names"]}),
        "'X' must be null for design 'tracking'",
    ),
    "lags not starting at 0": (lambda d: d.update(feedforward_lags=[1]), "'feedforward_lags' must be a strictly"),
    "lags not integers": (lambda d: d.update(feedforward_lags=[0, 1.0]), "got [0, 1.0]"),
    "lags other than configured": (
        lambda d: d.update(feedforward_lags=[0, 2]),
        "'feedforward_lags' is [0, 2], the configured design has [0]",
    ),
    "model digest": (lambda d: d["model"].update(sha256="0" * 64), "'model.sha256' is 000000000000..."),
    "control rate": (lambda d: d.update(control_rate=50.0), "'control_rate' is 50.0 Hz, the configured loop runs"),
    "not a gains file": (lambda d: d.update(format="something else"), "not a gains file: 'format' must be"),
}


@pytest.mark.parametrize("case", list(REFUSALS))
def test_each_bad_file_is_refused_in_one_line(case, written, tracking, tmp_path):
    change, *needles = REFUSALS[case]
    _refused(_edited(written, tmp_path / "bad.yaml", change), tracking[0], DEFAULTS, *needles)


def test_bad_yaml_and_unreadable_files(tracking, tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("format: heli_lmi_ros gains file 1\nK: [1.0, 2.0\n")
    _refused(bad, tracking[0], DEFAULTS, f"gains file {bad}:3:1: not valid YAML")
    _refused(tmp_path / "missing.yaml", tracking[0], DEFAULTS, "cannot read it (No such file or directory)")
    _refused(config_file("raptor90se_hover.yaml"), tracking[0], DEFAULTS, "not a gains file")
    (tmp_path / "bin.yaml").write_bytes(b"\xff\xfe\x00")
    _refused(tmp_path / "bin.yaml", tracking[0], DEFAULTS, "not a UTF-8 text file")


def test_a_file_made_for_another_model_is_refused(written, tmp_path):
    data = yaml.safe_load(config_file("raptor90se_hover.yaml").read_text())
    data["parameters"]["Xu"]["value"] *= 1.01  # one derivative, 1 %
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(data))
    params = validate({**IDEAL_PARAMS, "model_file": str(tmp_path / "m.yaml")})
    other = build_design(params)  # builds the problem; solves nothing
    _refused(written, other, params, "'model.sha256' is d", "the file was made for another one")


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        ({"servo_omega": [30.0, 36.0, 36.0, 44.0]}, "servo_omega [36.0, 36.0, 36.0, 44.0] in the file, [30.0, 36.0"),
        ({"servo_damping": [0.7]}, "servo_damping [0.5, 0.5, 0.5, 0.6] in the file, [0.7, 0.7, 0.7, 0.7]"),
        ({"servo_rate_limit": [5.0]}, "servo_rate_limit [0.0, 0.0, 0.0, 0.0] in the file, [5.0, 5.0"),
        ({"actuator_delay": 0.05}, "actuator_delay 0.03 in the file, 0.05 configured"),
        ({"control_rate": 50.0}, "computation_delay 0.01 in the file, 0.02 configured"),  # one control period
        ({"control_trigger": "state"}, "computation_delay 0.01 in the file, 0.0025 configured"),
    ],
)
def test_a_file_made_for_another_actuator_model_is_refused(written_flying, flying, overrides, needle):
    _refused(written_flying, flying[0], validate(overrides), "'actuators.sha256' is ", needle)


def test_a_file_made_at_another_control_rate_is_refused(written_flying, flying):
    # a fixed computation delay keeps the actuator model the same; the rate still differs
    params = validate({"computation_delay": 0.01, "control_rate": 50.0})
    _refused(written_flying, flying[0], params, "'control_rate' is 100.0 Hz, the configured loop runs at 50.0 Hz")


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        ({"authority_margin": 0.7}, "'claims.authority_margin' is 0.8, the configured design states 0.7"),
        ({"design": "hinf"}, "'design' is 'tracking', the configured design is 'hinf'"),
        ({"tracked_states": ["u", "v", "w"], "reference_bounds": [10.0]}, "'state_names' is ['u', 'v', 'theta'"),
    ],
)
def test_a_file_made_for_another_design_is_refused(written, overrides, needle):
    params = validate({**IDEAL_PARAMS, **overrides})
    _refused(written, build_design(params), params, needle)


# --- the parser under arbitrary edits: a one-line refusal, or exactly the sealed gains ---------------------------


@pytest.fixture(scope="module")
def original(written, tracking):
    """The default gains file as read back unedited."""
    return read_gains_file(written, tracking[0], DEFAULTS)


@pytest.fixture(scope="module")
def parsed(written):
    """The default gains file's parsed document."""
    return parse_yaml(written.read_text())


def _leaves(node, path=()):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(node, list) and node:
        for i, v in enumerate(node):
            yield from _leaves(v, (*path, i))
    yield path


_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**400), 10**400),
    st.floats(),
    st.text(max_size=8),
    st.lists(st.floats(), max_size=3),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_any_edit_is_refused_in_one_line_or_gives_exactly_the_sealed_gains(data, written, parsed, original, tracking):
    design, doc = tracking[0], copy.deepcopy(parsed)
    for _ in range(data.draw(st.integers(1, 3), label="edits")):
        # a top-level key first, so that the few sealed fields are hit as often as the many certificates
        key = data.draw(st.sampled_from([None, *KEYS]), label="key")
        if key is None:  # the whole document
            doc = data.draw(_VALUES, label="document")
            break
        if not isinstance(doc, dict):
            break
        where = data.draw(st.sampled_from(sorted(set(_leaves(doc.get(key), (key,))), key=repr)), label="where")
        value = data.draw(_VALUES, label="value")
        try:  # an earlier edit may have replaced the path's parents: then this edit falls away
            node = doc
            for k in where[:-1]:
                node = node[k]
            node[where[-1]] = value
        except (KeyError, IndexError, TypeError):
            pass
    try:  # the parsed document, as any YAML text gives it (the text itself: the test below)
        got = check_document(doc, design, DEFAULTS, written)
    except ConfigError as exc:
        _one_line(str(exc), written)
        event("refused")
        return
    event("accepted")
    # accepted: only unsealed records were edited (status, certificates, design_parameters, ...)
    assert got.K.tobytes() == original.K.tobytes() and got.L.tobytes() == original.L.tobytes()
    assert got.gamma == original.gamma and got.claims == original.claims and got.lags == original.lags


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_corrupted_text_is_refused_in_one_line_or_gives_exactly_the_sealed_gains(
    data, written, original, tracking, tmp_path
):
    design, text = tracking[0], written.read_text()
    at = data.draw(st.integers(0, len(text) - 1), label="at")
    cut = data.draw(st.integers(0, 20), label="cut")
    insert = data.draw(st.text(alphabet="0123456789.-e:[]{}, \n#'\"abnulfx&*!", max_size=6), label="insert")
    bad = tmp_path / "corrupt.yaml"
    bad.write_text(text[:at] + insert + text[at + cut :])
    try:
        got = read_gains_file(bad, design, DEFAULTS)
    except ConfigError as exc:
        _one_line(str(exc), bad)
        event("refused")
        return
    event("accepted")
    assert got.K.tobytes() == original.K.tobytes() and got.L.tobytes() == original.L.tobytes()


# --- the FIR reference feedforward of a sampled design: u = K x_a + sum_j L_j r_{k-lag_j} ------------------------


def _lagged(tracking, lags):
    design, gains, certs = tracking
    lagged = dataclasses.replace(design, tracking=dataclasses.replace(design.tracking, lags=lags))
    p = design.system.p
    blocks = [gains.L * (0.5**j) for j in range(len(lags))]  # any numbers: only the reading is under test
    fir = dataclasses.replace(gains, L=np.hstack(blocks), lags=lags)
    assert fir.L.shape == (4, p * len(lags))
    return lagged, fir, certs


def test_feedforward_lags_name_the_columns_of_l_and_round_trip(tracking, tmp_path):
    design, gains, certs = _lagged(tracking, (0, 1, 3))
    path = write_gains_file(tmp_path / "fir.yaml", design, gains, certs, DEFAULTS)
    doc = _doc(path)
    assert doc[LAGS_KEY] == [0, 1, 3]
    assert list(doc["L"]["lon"]) == [
        *("u", "v", "w", "psi"),
        *("u_k-1", "v_k-1", "w_k-1", "psi_k-1"),
        *("u_k-3", "v_k-3", "w_k-3", "psi_k-3"),
    ]
    assert list(doc["L"]["lon"]) == list(reference_columns(("u", "v", "w", "psi"), (0, 1, 3)))
    back = read_gains_file(path, design, DEFAULTS)
    assert back.lags == (0, 1, 3) and back.L.tobytes() == gains.L.tobytes()
    assert back.gains().lags == (0, 1, 3)
    # the same file, for a design with today's L r (or other lags): refused before any certificate
    _refused(path, tracking[0], DEFAULTS, "'feedforward_lags' is [0, 1, 3], the configured design has [0]")
    # lags edited to disagree with L's columns: L has the wrong shape for them
    bad = _edited(path, tmp_path / "bad.yaml", lambda d: d.update(feedforward_lags=[0, 1]))
    design01 = _lagged(tracking, (0, 1))[0]
    _refused(bad, design01, DEFAULTS, "'L.lon' must have the 8 columns reference_names for each of the lags [0, 1]")


def test_fir_gains_a_design_cannot_certify_are_refused_in_one_line(tracking, tmp_path):
    design, gains, certs = _lagged(tracking, (0, 2))
    path = write_gains_file(tmp_path / "fir.yaml", design, gains, certs, DEFAULTS)
    # today's certificates model L r only: (m, 2 p) is refused, not a traceback
    _refused(path, design, DEFAULTS, "the configured design cannot certify these gains")


def test_k_columns_come_from_the_design_not_the_model(tracking, tmp_path):
    design, gains, certs = tracking
    s = design.system
    names = (*s.state_names[:11], "servo_lon", "servo_lon_rate", *s.state_names[11:])  # a sampled design's replicas
    wider = dataclasses.replace(design, system=dataclasses.replace(s, state_names=names))
    K = np.hstack([gains.K[:, :11], np.ones((4, 2)), gains.K[:, 11:]])
    path = write_gains_file(tmp_path / "k.yaml", wider, dataclasses.replace(gains, K=K), certs, DEFAULTS)
    doc = _doc(path)
    assert doc["state_names"] == list(names) and list(doc["K"]["ped"]) == list(names)
    assert read_gains_file(path, wider, DEFAULTS).K.tobytes() == K.tobytes()
    _refused(path, design, DEFAULTS, "'state_names' is ['u', 'v'", "'servo_lon'")


# --- sealed again by hand: the certificates, computed anew, still refuse --------------------------------------------


def test_resealed_gains_that_break_a_certificate_are_not_usable(written, tracking, tmp_path):
    design = tracking[0]

    def double_l(doc):
        doc["L"] = {k: {c: 2.0 * v for c, v in row.items()} for k, row in doc["L"].items()}
        _reseal(doc, design)

    gains, certs = load_gains_file(_edited(written, tmp_path / "l2.yaml", double_l), design, DEFAULTS)
    assert not gains.ok and gains.status == "uncertified"
    assert gains.reason.startswith(f"gains file {tmp_path / 'l2.yaml'}: certificate(s) failed: step_set_within")
    assert not certs["checks"]["step_set_within_authority"]["passed"]


def test_resealed_paper_gains_must_still_stabilise(written_paper, paper_tau1, tmp_path):
    design = paper_tau1[0]

    def zero_k(doc):
        doc["K"] = {k: dict.fromkeys(row, 0.0) for k, row in doc["K"].items()}
        _reseal(doc, design)

    params = validate(OVERRIDES["paper_tau1"])
    gains, _ = load_gains_file(_edited(written_paper, tmp_path / "k0.yaml", zero_k), design, params)
    assert not gains.ok and "closed loop not Hurwitz" in gains.reason  # paper mode alone would keep "optimal"


def test_loading_solves_no_sdp(written, tracking, monkeypatch):
    import cvxpy

    def no_sdp(*_args, **_kw):
        raise AssertionError("an SDP was solved while loading a gains file")

    monkeypatch.setattr(cvxpy.Problem, "solve", no_sdp)
    gains, _ = load_gains_file(written, tracking[0], DEFAULTS)
    assert gains.ok


def test_reading_alone_checks_without_certifying(written, tracking):
    f = read_gains_file(written, tracking[0], DEFAULTS)
    assert f.gains().status == "optimal" and f.claims["authority_margin"] == 0.8 and f.certificates["hurwitz"]


def test_unusable_gains_are_not_written(tracking, tmp_path):
    design, gains, certs = tracking
    with pytest.raises(ValueError, match="only usable gains"):
        write_gains_file(tmp_path / "g.yaml", design, dataclasses.replace(gains, status="uncertified"), certs, DEFAULTS)
    with pytest.raises(ValueError, match="a 4 x 4 matrix expected"):  # L of two lags, the lags not stated
        write_gains_file(
            tmp_path / "g.yaml", design, dataclasses.replace(gains, L=np.hstack([gains.L] * 2)), certs, DEFAULTS
        )
    assert not (tmp_path / "g.yaml").exists()


# --- writing a file atomically ---------------------------------------------------------------------------------


def test_write_new_file_refuses_and_leaves_nothing(tmp_path, monkeypatch):
    target = tmp_path / "a" / "b" / "g.yaml"
    assert write_new_file(target, "one", "--out") == target and target.read_text() == "one"
    with pytest.raises(ConfigError, match="file exists; choose a new name or pass --force"):
        write_new_file(target, "two", "--out")
    assert write_new_file(target, "two", "--out", force=True) and target.read_text() == "two"
    with pytest.raises(ConfigError, match="exists and is a directory"):
        write_new_file(tmp_path / "a", "x", "--out", force=True)
    # a file that appears between the check and the write is not overwritten either
    import heli_lmi_ros.paths

    monkeypatch.setattr(heli_lmi_ros.paths, "check_new_file", lambda *a, **k: None)
    with pytest.raises(ConfigError, match="file exists"):
        write_new_file(target, "three", "--out")
    assert target.read_text() == "two" and sorted(p.name for p in target.parent.iterdir()) == ["g.yaml"]


def test_a_failed_write_leaves_no_file_and_no_new_directory(tmp_path, monkeypatch):
    def full(_fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(ConfigError, match=r"--out .*g.yaml: cannot write \(No space left on device\); nothing was"):
        write_new_file(tmp_path / "new" / "g.yaml", "text", "--out")
    assert list(tmp_path.iterdir()) == []


# --- heli-lmi synth --out / --gains-file: exit 0 ok, 1 certificate failed, 2 bad input ------------------------------


@pytest.fixture
def fast_synthesis(monkeypatch, flying):
    """synth with the session's default gains instead of a fresh solve (the file handling is under test)."""
    import heli_lmi_ros.pipeline

    monkeypatch.setattr(heli_lmi_ros.pipeline, "run_synthesis", lambda design, **_: flying[1:])


def _one_line_error(capsys, *needles):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, err


def test_synth_out_writes_a_file_that_loads(tmp_path, capsys, fast_synthesis, flying):
    out = tmp_path / "gains.yaml"
    assert main(["synth", "--out", str(out)]) == 0
    assert f"gains file: {out}" in capsys.readouterr().out
    gains, _ = load_gains_file(out, flying[0], validate({}))
    assert gains.ok and gains.K.tobytes() == flying[1].K.tobytes() and gains.lags == flying[1].lags
    first = out.read_bytes()
    assert main(["synth", "--out", str(out)]) == 2  # never overwrites unless forced
    _one_line_error(capsys, f"heli-lmi: error: --out {out}: file exists; choose a new name or pass --force")
    assert main(["synth", "--out", str(out), "--force"]) == 0 and out.read_bytes() == first
    capsys.readouterr()
    assert main(["synth", "--json", "--gains-file", str(out)]) == 0  # re-certified, nothing solved
    rep = json.loads(capsys.readouterr().out)  # --json: one object, nothing else on stdout
    assert rep["status"] == "certified" and rep["K"] == flying[1].K.tolist() and rep["solves"] == 0
    assert rep["certificates"]["flying_loop"]["margins"]  # every certificate synth gives, the margins too


@pytest.mark.parametrize(
    ("where", "needle"),
    [("dir", "exists and is a directory"), ("/proc/heli_lmi_gains.yaml", "cannot write")],
)
def test_synth_out_refuses_outputs_it_cannot_own(tmp_path, capsys, fast_synthesis, where, needle):
    out = tmp_path if where == "dir" else Path(where)
    assert main(["synth", "--out", str(out)]) == 2
    _one_line_error(capsys, f"heli-lmi: error: --out {out}: {needle}")
    assert list(tmp_path.iterdir()) == []


def test_synth_out_with_failed_certificates_exits_1_and_writes_nothing(tmp_path, capsys, monkeypatch, flying):
    import heli_lmi_ros.pipeline

    bad = dataclasses.replace(flying[1], status="uncertified", reason="certificate(s) failed: decay_rate")
    monkeypatch.setattr(heli_lmi_ros.pipeline, "run_synthesis", lambda design, **_: (bad, flying[2]))
    out = tmp_path / "gains.yaml"
    assert main(["synth", "--out", str(out)]) == 1
    _one_line_error(capsys, "heli-lmi: synthesis uncertified: certificate(s) failed", f"--out {out} not written")
    assert not out.exists()


def test_synth_gains_file_exit_codes(written_flying, flying, tmp_path, capsys):
    written = written_flying
    bad = _edited(written, tmp_path / "edited.yaml", lambda d: d["K"]["col"].__setitem__("theta", 0.0))
    assert main(["synth", "--gains-file", str(bad)]) == 2
    _one_line_error(capsys, f"heli-lmi: error: gains file {bad}: 'gains_sha256' does not match")

    def double_l(doc):
        doc["L"] = {k: {c: 2.0 * v for c, v in row.items()} for k, row in doc["L"].items()}
        _reseal(doc, flying[0])

    forged = _edited(written, tmp_path / "forged.yaml", double_l)
    assert main(["synth", "--gains-file", str(forged), "--out", str(tmp_path / "copy.yaml")]) == 1
    _one_line_error(capsys, f"heli-lmi: gains uncertified: gains file {forged}: certificate(s) failed")
    assert not (tmp_path / "copy.yaml").exists()


def test_synth_gains_file_for_another_model_exits_2(written_flying, tmp_path, capsys):
    written = written_flying
    model = write_no_controls(tmp_path)
    cfg = tmp_path / "c.yaml"
    cfg.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"model_file": str(model)}}}))
    assert main(["synth", "--config", str(cfg), "--gains-file", str(written)]) == 2
    _one_line_error(capsys, "'model.sha256'", "the file was made for another one")
