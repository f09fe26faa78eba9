"""The envelope: boundary steps of E(R) scaled by s, judged by the superposition a linear loop obeys.

No SDP: DARE gains on the default loop that flies. From rest, a linear loop's response to a step s c is
s times its response to c until a command clips; the attitude round trip of the odometry (quaternion
and back) is the only non-linear operation in between, exact to round-off at these angles.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from models import dare_result

from heli_lmi_ros import cli
from heli_lmi_ros.analysis.envelope import boundary_steps, envelope
from heli_lmi_ros.core.reference import Scenario
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.settings import validate
from heli_lmi_ros.sim.embedded import run_closed_loop

#: Relative round-off of figures that superposition makes proportional (the attitude round trip's, ~1e-15
#: per sample, through a stable loop over 400 periods).
RTOL = 1e-9


@pytest.fixture(scope="module")
def flown():
    params = validate({"duration": 4.0, "sim_rate": 400.0})
    design = build_design(params)
    gains = (dare_result(design), {})
    return params, design, gains, envelope(params, design, gains, (0.25, 0.5), ("linear",))


def test_the_boundary_steps_are_on_the_ellipsoid():
    b = np.array([10.0, 4.0, 4.0, np.pi / 4])
    R = np.diag(1.0 / b**2)
    steps = boundary_steps(b)
    assert steps.shape == (4, 4)
    np.testing.assert_allclose(np.einsum("ij,jk,ik->i", steps, R, steps), 1.0, rtol=1e-15)
    assert (np.count_nonzero(steps, axis=1) == 1).all()  # one channel each: R's axes


def test_below_clipping_the_linear_loop_scales_with_the_step(flown):
    _, design, _, points = flown
    by = {(p.axis, p.scale): p for p in points}
    assert [p.axis for p in points[::2]] == list(design.system.tracked)
    for axis in design.system.tracked:
        small, double = by[axis, 0.25], by[axis, 0.5]
        assert small.saturated_fraction == double.saturated_fraction == 0.0 and small.finite
        np.testing.assert_allclose(double.peak_error, 2 * small.peak_error, rtol=RTOL)
        np.testing.assert_allclose(double.peak_command, 2 * small.peak_command, rtol=RTOL)
        assert small.peak_error > 0.0


@pytest.mark.slow
def test_superposition_predicts_where_a_command_first_clips(flying):
    """The default design: per axis, the scales that superposition of the 0.25 step puts at peak |u| = 0.8
    and 1.5 (small angles still: the DARE gains' weak channels would need steps of tens of m/s); 0.8 is
    flown unclipped and reached, 1.5 clips."""
    design, result, certs = flying
    params, gains = validate({"duration": 4.0, "sim_rate": 400.0}), (result, certs)
    points = envelope(params, design, gains, (0.25,), ("linear",))
    base = {p.axis: p.peak_command for p in points}
    scales = {axis: (0.25 * 0.8 / u, 0.25 * 1.5 / u) for axis, u in base.items()}
    flown_again = envelope(params, design, gains, sorted({s for pair in scales.values() for s in pair}), ("linear",))
    by = {(p.axis, p.scale): p for p in flown_again}
    for axis, (lo, hi) in scales.items():
        assert by[axis, lo].saturated_fraction == 0.0
        np.testing.assert_allclose(by[axis, lo].peak_command, 0.8, rtol=RTOL)
        assert by[axis, hi].saturated_fraction > 0.0 and by[axis, hi].peak_command > 1.0


def test_the_errors_are_in_semi_axes_of_the_ellipsoid(flown):
    """The figure is max |r_i - x_i| / b_i over channels and time, recomputed from the run itself."""
    params, design, gains, points = flown
    b = 1.0 / np.sqrt(np.diag(design.R))
    j = 1  # a step on v
    step = np.zeros(4)
    step[j] = 0.5 * b[j]
    res = run_closed_loop(params, None, design, gains, scenario=Scenario(np.array([1.0]), step[None], 4.0))
    expected = (np.abs(res.r - res.x[:, res.tracked_index]) / b).max()
    (point,) = [p for p in points if p.axis == design.system.tracked[j] and p.scale == 0.5]
    assert point.peak_error == expected
    assert np.abs(res.r - res.x[:, res.tracked_index]).max() != expected  # b is not 1


def test_the_nonlinear_plant_leaves_the_line(flown):
    params, design, gains, _ = flown
    pts = envelope(params, design, gains, (0.25, 0.5), ("nonlinear",))
    u = {p.scale: p for p in pts if p.axis == "u"}
    assert all(p.finite for p in pts)
    assert abs(u[0.5].peak_error / u[0.25].peak_error - 2.0) > 1e-3


@pytest.mark.parametrize("scales", [(0.0,), (-1.0,), (float("nan"),), (float("inf"),)])
def test_a_bad_scale_is_refused(flown, scales):
    params, design, gains, _ = flown
    with pytest.raises(ConfigError, match="envelope scales must be finite numbers > 0"):
        envelope(params, design, gains, scales, ("linear",))


def test_a_run_too_short_for_the_step_is_refused(flown):
    _, design, gains, _ = flown
    with pytest.raises(ConfigError, match=r"'duration' must be > 1\.0 s"):
        envelope(validate({"duration": 1.0}), design, gains, (1.0,), ("linear",))


def test_the_command_refuses_an_existing_figure_before_any_run(tmp_path, capsys):
    figure = tmp_path / "envelope.png"
    figure.write_bytes(b"kept")
    assert cli.main(["envelope", "--figure", str(figure)]) == cli.EXIT_BAD_INPUT
    assert "--figure" in capsys.readouterr().err and figure.read_bytes() == b"kept"


@pytest.mark.slow
def test_the_command_prints_every_point_and_writes_the_figure(tmp_path, capsys):
    config = tmp_path / "short.yaml"
    config.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"duration": 3.0, "sim_rate": 400.0}}}))
    figure = tmp_path / "envelope.png"
    argv = ["envelope", "--config", str(config), "--scales", "0.5", "2", "--plant", "linear", "--json"]
    assert cli.main([*argv, "--figure", str(figure)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["plants"] == ["linear"] and rep["scales"] == [0.5, 2.0]
    assert [(p["axis"], p["scale"]) for p in rep["points"]] == [
        (a, s) for a in ("u", "v", "w", "psi") for s in (0.5, 2.0)
    ]
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
