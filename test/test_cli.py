"""The heli-lmi command: JSON contract, exit codes and one-line reasons, simulate / replay / recover."""

from __future__ import annotations

import errno
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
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
    # gains of the 100 Hz loop's sampled design are refused by a 50 Hz controller: nothing to recompute
    assert main(["replay", str(out / "run"), "--config", _config(tmp_path, control_rate=50.0, sim_rate=500.0)]) == 2
    assert "no command could be recomputed (no valid /heli/gains" in capsys.readouterr().err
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


# --- bad outputs: one line, exit 2, nothing partial ----------------------------------------------------------------


@pytest.fixture
def fast_synthesis(monkeypatch, flying):
    """simulate with the session's default gains instead of a fresh design (the output handling is under test)."""
    import heli_lmi_ros.pipeline

    monkeypatch.setattr(heli_lmi_ros.pipeline, "run_synthesis", lambda design, **_: flying[1:])


def _one_line_error(capsys, *needles):
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("heli-lmi: error: ") and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, err


def _short(tmp_path):
    return _config(tmp_path, duration=1.5)


def test_simulate_refuses_outputs_it_cannot_own(tmp_path, capsys, fast_synthesis):
    cfg = _short(tmp_path)
    (tmp_path / "file").write_text("keep me")
    cases = [
        (tmp_path / "file", "exists and is not a directory"),
        (tmp_path / "file" / "out", "cannot create it (Not a directory)"),
        (Path("/proc/heli_lmi_out"), "cannot create it"),
    ]
    for out, needle in cases:
        assert main(["simulate", "--no-figures", "--config", cfg, "--out", str(out)]) == 2
        _one_line_error(capsys, f"--out {out}: {needle}")
    assert (tmp_path / "file").read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.yaml", "file"]  # no staging directory left


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only directory; the /proc case covers it")
def test_simulate_into_a_read_only_directory(tmp_path, capsys, fast_synthesis):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        assert main(["simulate", "--no-figures", "--config", _short(tmp_path), "--out", str(ro / "out")]) == 2
        _one_line_error(capsys, "Permission denied")
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o700)


def test_simulate_never_overwrites_unless_forced(tmp_path, capsys, fast_synthesis):
    cfg, out = _short(tmp_path), tmp_path / "out"
    out.mkdir()
    assert main(["simulate", "--no-figures", "--config", cfg, "--out", str(out)]) == 0  # an empty directory is new
    first = (out / "summary.json").read_text()
    assert main(["simulate", "--no-figures", "--config", cfg, "--out", str(out)]) == 2
    _one_line_error(capsys, "directory exists and is not empty; choose a new one or pass --force")
    assert (out / "summary.json").read_text() == first
    (out / "extra").write_text("old")
    assert main(["simulate", "--no-figures", "--force", "--config", cfg, "--out", str(out)]) == 0
    assert not (out / "extra").exists() and (out / "run" / "metadata.yaml").exists()
    assert json.loads((out / "summary.json").read_text())["bag"] == str(out / "run")  # the final path, not staging
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.yaml", "out"]


@pytest.mark.parametrize("where", ["bag", "summary"])
def test_a_write_failure_after_the_synthesis_leaves_nothing(tmp_path, capsys, monkeypatch, fast_synthesis, where):
    """A disk that fills up during the run or at summary.json: one line, exit 2, no --out directory."""

    def full(*_args, **_kw):
        raise OSError(errno.ENOSPC, "No space left on device", "summary.json")

    cfg = _short(tmp_path)
    if where == "bag":
        from rosbags.rosbag2 import Writer

        monkeypatch.setattr(Writer, "write", full)
    else:
        monkeypatch.setattr(Path, "write_text", full)
    out = tmp_path / "new" / "out"
    assert main(["simulate", "--no-figures", "--config", cfg, "--out", str(out)]) == 2
    _one_line_error(capsys, f"--out {out}: cannot write", "No space left on device", "nothing was kept")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.yaml"]  # not even the parent it created


def test_recover_bad_inputs_and_outputs(tmp_path, capsys):
    (tmp_path / "text.mcap").write_text("not a bag\n")
    assert main(["recover", str(tmp_path / "text.mcap"), str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "not an MCAP file")
    (tmp_path / "empty.mcap").write_bytes(b"")
    assert main(["recover", str(tmp_path / "empty.mcap"), str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "not an MCAP file (empty")
    assert main(["recover", str(tmp_path / "missing"), str(tmp_path / "o")]) == 2
    _one_line_error(capsys, "no such bag")
    assert not (tmp_path / "o").exists()


# --- replay verdicts -----------------------------------------------------------------------------------------------


@pytest.fixture
def short_run(tmp_path, fast_synthesis, capsys):
    out = tmp_path / "run_out"
    assert main(["simulate", "--no-figures", "--config", _short(tmp_path), "--out", str(out)]) == 0
    capsys.readouterr()
    return out / "run"


def _rewrite_commands(src, dst, change):
    """Copy a bag, passing each recorded command's values (k, data) through ``change``."""
    from heli_lmi_ros import topics
    from heli_lmi_ros.bag.recording import BagWriter, read_bag

    data = read_bag(src)
    with BagWriter(dst, topics.RUN_TOPICS) as bag:
        for topic, msgs in data.items():
            for k, (t, msg) in enumerate(msgs):
                if topic == topics.CMD.name:
                    msg.data = np.asarray(change(k, msg.data.copy()), dtype=np.float64)
                bag.write(topic, msg, t)
    return dst


@pytest.mark.parametrize("tol", ["nan", "-1", "inf", "abc"])
def test_replay_tolerance_is_validated(short_run, capsys, tol):
    assert main(["replay", str(short_run), f"--tolerance={tol}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--tolerance" in err


def test_replay_fails_when_a_recorded_command_differs(short_run, tmp_path, capsys):
    def nudge(k, u):
        if k == 77:
            u[2] -= 2e-6
        return u

    bag = _rewrite_commands(short_run, tmp_path / "nudged", nudge)
    assert main(["replay", str(bag)]) == 1
    assert "replay differs by 2e-06 > tolerance 1e-06" in capsys.readouterr().err
    assert main(["replay", str(bag), "--tolerance", "3e-6"]) == 0
    assert "at t = 0.770 s" in capsys.readouterr().out


def test_replay_fails_when_recorded_commands_cannot_be_compared(short_run, tmp_path, capsys):
    def poison(k, u):
        if k % 10 == 3:
            u[0] = math.nan
        return u

    bag = _rewrite_commands(short_run, tmp_path / "nan", poison)
    assert main(["replay", str(bag), "--tolerance", "1e9"]) == 1
    captured = capsys.readouterr()
    assert "not compared: cmd_non_finite 15" in captured.out
    # The controller stepped at every recorded command, readable or not: the others still agree exactly.
    assert "replayed 136 commands" in captured.out and "largest |recorded - recomputed| = 0 at" in captured.out
    assert "15 recorded command(s) could not be compared" in captured.err
