"""heli-lmi campaign: JSON and files, exit codes and one-line reasons."""

from __future__ import annotations

import json

import cvxpy as cp
import numpy as np
import yaml

from heli_lmi_ros.cli import main
from heli_lmi_ros.model.actuators import IDEAL_PARAMS
from heli_lmi_ros.paths import config_file
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.settings import load_config
from heli_lmi_ros.sim.campaign import evaluate, prepare, run_campaign, summarise

ROBUST = str(config_file("heli_lmi_robust.yaml"))


def test_campaign_json_files_and_exit_status(tmp_path, capsys):
    # The robust set with the nominal design's gains: the 64-vertex robust synthesis takes minutes
    # (benchmarks/bench_robust.py), test_robust_design covers it on small sets.
    config = yaml.safe_load(open(ROBUST, encoding="utf-8"))
    config["/**"]["ros__parameters"]["design"] = "tracking"
    # at authority 0.96 the nominal design of the ideal loop tolerates 15.3 ms of extra delay, not 20
    config["/**"]["ros__parameters"]["margin_delay"] = 0.01
    nominal_gains = tmp_path / "robust_set_nominal_gains.yaml"
    nominal_gains.write_text(yaml.safe_dump(config))
    out = tmp_path / "camp"
    args = ["--samples", "7", "--seed", "3", "--batch", "3", "--json", "--out", str(out)]
    rc = main(["campaign", "--config", str(nominal_gains), *args])
    rep = json.loads(capsys.readouterr().out)
    assert rc == 0
    s = rep["summary"]
    assert rep["samples"] == s["samples"] == 7 and rep["seed"] == 3 and rep["vertex_count"] == 64
    assert set(rep["groups"]) == {"force", "moment", "rotor_lag", "rotor_coupling", "cyclic", "collective_pedal"}
    assert s["unstable"] == 0 and s["saturated"] == 0
    saved = json.loads((out / "campaign.json").read_text())
    per = saved["per_sample"]
    assert len(per["max_real_eig"]) == 7
    ise_u = np.array(per["ise"])[:, 0]
    assert s["ise"]["u"]["max"] == ise_u.max() and s["ise"]["u"]["median"] == np.median(ise_u)
    assert (out / "campaign.png").stat().st_size > 10_000


def test_uncertified_gains_fly_no_campaign(tmp_path, capsys):
    config = yaml.safe_load(open(ROBUST, encoding="utf-8"))
    config["/**"]["ros__parameters"]["design"] = "tracking"
    path = tmp_path / "strict.yaml"
    path.write_text(yaml.safe_dump(config))
    assert main(["campaign", "--config", str(path), "--samples", "3", "--no-figures"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "synthesis failed: uncertified: not certified on the loop that flies at 100 Hz with 0 ms of delay" in err
    assert "extra_delay_margin" in err


def test_bad_campaign_input_exits_2_with_the_reason(tmp_path, capsys):
    assert main(["campaign", "--samples", "0"]) == 2
    assert "--samples must be an integer >= 1, got 0" in capsys.readouterr().err
    assert main(["campaign", "--samples", "3", "--vertices"]) == 2  # the sampled design has no vertex certificates
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the vertex certificates are those of the ideal loop's designs" in err
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"uncertainty_groups": ["rotor:tau_f,Ab"]}}}))
    assert main(["campaign", "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "tau_f may not share a factor with ['Ab']" in err and str(bad) in err


def test_campaign_text_report_names_an_unstable_vertex(tmp_path, capsys):
    # +-95 % on the cyclic gains: the nominal default gains are unstable at cyclic = 0.05 (max Re 0.87 1/s),
    # whose ||T_rz||_inf and step-set bound are then infinite; the text report prints them (it once crashed)
    wide = tmp_path / "wide_cyclic.yaml"
    groups = {"uncertainty_groups": ["cyclic:Alon,Alat,Blon,Blat"], "uncertainty_bounds": [0.95], **IDEAL_PARAMS}
    wide.write_text(yaml.safe_dump({"/**": {"ros__parameters": groups}}))
    rc = main(["campaign", "--config", str(wide), "--samples", "5", "--seed", "1", "--vertices", "--no-figures"])
    out = capsys.readouterr().out
    assert rc == 1  # a failed vertex
    line = next(row for row in out.splitlines() if row.strip().startswith("vertices:"))
    assert "worst ||T_rz||_inf inf" in line and "worst step-set |u_i| inf" in line
    assert "all vertices passed: False" in line


def test_a_campaign_of_the_nominal_model_alone_is_refused(capsys):
    """The packaged defaults have no uncertainty: 200 copies of one model would say nothing, so none is run."""
    assert main(["campaign", "--samples", "200"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the uncertainty set is the nominal model alone" in err
    assert "set uncertainty_bounds, e.g. [0.2]" in err


def test_a_campaign_of_a_gains_file_flies_its_gains_without_solving(tmp_path, capsys, monkeypatch):
    """synth --out F, then campaign --gains F: no SDP is solved, and the samples fly exactly F's gains."""
    config = yaml.safe_load(open(ROBUST, encoding="utf-8"))
    config["/**"]["ros__parameters"].update({"design": "tracking", "margin_delay": 0.01})
    cfg = tmp_path / "nominal_gains.yaml"
    cfg.write_text(yaml.safe_dump(config))
    gains_file = tmp_path / "gains.yaml"
    assert main(["synth", "--config", str(cfg), "--json", "--out", str(gains_file)]) == 0
    rep = json.loads(capsys.readouterr().out)
    K, L = np.array(rep["K"]), np.array(rep["L"])

    def no_solve(*args, **kwargs):
        raise AssertionError("campaign --gains solved an SDP")

    monkeypatch.setattr(cp.Problem, "solve", no_solve)
    args = ["campaign", "--config", str(cfg), "--samples", "4", "--seed", "2", "--json", "--no-figures"]
    assert main([*args, "--gains", str(gains_file)]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["gains"] == str(gains_file) and got["summary"]["samples"] == 4
    # the referee: the same samples flown with the synthesis's own K and L, through the library
    params = load_config(cfg)
    design = build_design(params)
    task = prepare(params, design, K, L, seed=2)
    nominal = evaluate(task, design.model.A[None], design.model.B[None])
    ref = json.loads(json.dumps(summarise(run_campaign(task, 4, 4), design, nominal)))
    assert got["summary"]["ise"] == ref["ise"] and got["summary"]["peak_u"] == ref["peak_u"]
    # an edited gain is refused in one line, and no sample flies
    doc = yaml.safe_load(gains_file.read_text())
    doc["K"]["lat"]["phi"] += 0.01
    edited = tmp_path / "edited.yaml"
    edited.write_text(yaml.safe_dump(doc))
    assert main([*args, "--gains", str(edited)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'gains_sha256' does not match" in err
