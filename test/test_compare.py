"""heli-lmi compare: JSON contract, the LQI baseline at equal worst case, bad input before synthesis."""

from __future__ import annotations

import json

import pytest

from heli_lmi_ros.analysis.compare import DESIGNS, SCATTER_SAMPLES
from heli_lmi_ros.cli import main

FIELDS = {
    "status",
    "reason",
    "note",
    "synthesis_time_s",
    "gamma",
    "tau1",
    "hinf_norm",
    "decay_rate",
    "step_set_bound",
    "scatter_stable_fraction",
    "scatter_max_real_eig",
    "flying_loop",
    "scenarios",
}
CHANNEL = {"overshoot_pct", "settling_time_s", "final_error", "ise_norm_s", "peak_error_norm", "lag_s"}


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    capsys_out = out / "stdout.json"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["compare", "--json", "--out", str(out)])
    capsys_out.write_text(buf.getvalue())
    return code, json.loads(buf.getvalue()), out


def test_json_contract(compared):
    code, rep, out = compared
    assert code == 0 and rep["status"] == "ok" and list(rep["designs"]) == list(DESIGNS)
    for name, d in rep["designs"].items():
        assert FIELDS <= set(d), name
        assert d["flying_loop"]["spectral_radius"] > 0.0
        if name in ("paper", "hinf"):  # designs of the ideal loop, on the loop that flies
            assert "not certified on the loop that flies at 100 Hz with 40 ms of delay" in d["reason"], name
        if d["status"] not in ("certified", "optimal"):
            assert d["scenarios"] == {}  # gains that are not usable are not flown
            continue
        assert list(d["scenarios"]) == ["paper"], name
        sc = d["scenarios"]["paper"]
        if not d["flying_loop"]["stable"]:  # paper mode's verified point is flown, and diverges into the limits
            assert d["flying_loop"]["spectral_radius"] > 1.0 and sc["clipped_samples"] > 0
            continue
        assert set(sc["tracking"]) == {"u", "v", "w", "psi"} and all(CHANNEL <= set(m) for m in sc["tracking"].values())
        assert set(sc["peak_abs_command"]) == set(d["step_set_bound"]) == {"lon", "lat", "col", "ped"}
        # every run stays inside its own rigorous step-set bound (the paper step is on the edge of E(R))
        assert all(sc["peak_abs_command"][k] <= d["step_set_bound"][k] * 1.02 for k in d["step_set_bound"])
        assert 0.0 <= d["scatter_stable_fraction"] <= 1.0
    assert rep["designs"]["tracking"]["status"] == "certified"
    assert rep["designs"]["tracking"]["flying_loop"]["failed_checks"] == []
    assert [p.endswith("compare_0.png") for p in rep["figures"]] == [True] and (out / "compare_0.png").exists()


def test_lqi_is_tuned_to_the_same_loop_and_tracks_worse(compared):
    _, rep, _ = compared
    tr, lqi = rep["designs"]["tracking"], rep["designs"]["lqi"]
    assert lqi["flying_loop"]["failed_checks"] == []  # the same margins, the same authority
    assert max(lqi["step_set_bound"].values()) <= 0.8
    assert lqi["gamma"] == lqi["hinf_norm"] and "the largest meeting the margins and authority" in lqi["note"]
    for ch, m in tr["scenarios"]["paper"]["tracking"].items():
        assert m["ise_norm_s"] <= 0.5 * lqi["scenarios"]["paper"]["tracking"][ch]["ise_norm_s"], ch
    assert SCATTER_SAMPLES == 500


def test_bad_scenario_is_refused_before_synthesis(tmp_path, capsys):
    bad = tmp_path / "s.yaml"
    bad.write_text("duration: 5\nsteps: [{t: 1, target: [1, 2]}]\n")
    assert main(["compare", "--scenario", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "steps[0].target must be a list of 4" in err and err.strip().count("\n") == 0
