"""The heli-lmi command: JSON contract, exit codes and one-line reasons, simulate / replay / recover."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest
import yaml
from models import write_no_controls

from heli_lmi_ros.cli import main

CONTRACT = {
    "status",
    "mode",
    "gamma",
    "tau1",
    "tau2",
    "K",
    "L",
    "P",
    "X",
    "A_a",
    "B1",
    "B2",
    "C",
    "D1",
    "D2",
    "R",
    "state_names",
    "input_names",
    "reference_names",
    "reference_omega",
    "solver",
    "solve_time_s",
    "certificates",
}


def test_synth_json_contract(capsys):
    assert main(["synth", "--mode", "paper", "--tau1", "1.0", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert CONTRACT <= set(rep)
    assert rep["status"] == "optimal" and rep["mode"] == "paper" and rep["tau1"] == 1.0
    assert len(rep["K"]) == 4 and len(rep["K"][0]) == 15 and len(rep["L"][0]) == 4
    assert rep["reference_names"] == ["u", "v", "w", "psi"] and rep["reference_omega"] == [2.0] * 4
    c = rep["certificates"]
    assert c["hurwitz"] and c["hinf_norm"] > 0 and len(c["step_set_bound"]) == 4


def _config(tmp_path, **params):
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": params}}))
    return str(path)


def test_bad_input_exits_2_with_the_field(tmp_path, capsys):
    assert main(["synth", "--config", _config(tmp_path, reference_bounds=[10, 4, 0, 1])]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "'reference_bounds'" in err and "c.yaml" in err
    assert main(["synth", "--config", str(tmp_path / "missing.yaml")]) == 2
    assert "cannot read config" in capsys.readouterr().err


def test_infeasible_exits_1_with_a_reason(tmp_path, capsys):
    model = write_no_controls(tmp_path)
    assert main(["synth", "--json", "--config", _config(tmp_path, model_file=str(model))]) == 1
    captured = capsys.readouterr()
    assert json.loads(captured.out)["status"] == "infeasible"
    assert "not stabilisable" in captured.err and captured.err.strip().count("\n") == 0


def test_simulate_replay_recover(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["simulate", "--out", str(out)]) == 0
    for name in ("fig3_references.png", "fig4_tracking.png", "fig5_commands.png", "fig6_attitude.png", "summary.json"):
        assert (out / name).stat().st_size > 1000 or name == "summary.json"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["clipped_samples"] == 0 and summary["certificates"]["step_set_saturation_free"]
    assert (out / "run" / "metadata.yaml").exists()
    assert main(["replay", str(out / "run")]) == 0
    assert "largest |recorded - recomputed| = 0" in capsys.readouterr().out
    assert main(["replay", str(out / "run"), "--config", _config(tmp_path, control_rate=50.0, sim_rate=500.0)]) == 1
    assert main(["simulate", "--out", str(out)]) == 2  # never overwrites a recording
    assert main(["recover", str(out / "run"), str(tmp_path / "rec")]) == 0
    assert main(["replay", str(tmp_path / "rec")]) == 0
    assert main(["replay", str(tmp_path / "nothing")]) == 2


@pytest.mark.skipif(shutil.which("heli-lmi") is None, reason="heli-lmi console script not installed")
def test_console_script():
    proc = subprocess.run(["heli-lmi", "synth", "--mode", "paper"], capture_output=True, text=True, check=False)
    assert proc.returncode == 2 and "'tau1' must be > 0 in paper mode" in proc.stderr


def test_module_entry():
    proc = subprocess.run(
        [sys.executable, "-m", "heli_lmi_ros.cli", "--help"], capture_output=True, text=True, check=False
    )
    assert proc.returncode == 0 and "synth" in proc.stdout
