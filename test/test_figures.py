"""The figures are drawn outside pyplot: the caller's backend and figure registry stay untouched."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

from heli_lmi_ros.figures.canvas import new_figure, save_figure, time_axes

SCRIPT = """
import json, sys
import matplotlib
from heli_lmi_ros.figures.canvas import save_figure, time_axes
fig, ax = time_axes(2, "two rows")
ax[0].plot([0.0, 1.0], [0.0, 1.0])
save_figure(fig, ax, sys.argv[1])
print(json.dumps({"pyplot": "matplotlib.pyplot" in sys.modules, "backend": matplotlib.get_backend()}))
"""


def test_a_figure_leaves_the_callers_backend_and_pyplot_alone(tmp_path):
    path = tmp_path / "f.png"
    env = {**os.environ, "MPLBACKEND": "svg"}
    out = subprocess.run([sys.executable, "-c", SCRIPT, str(path)], env=env, capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == {"pyplot": False, "backend": "svg"}
    # a PNG (whatever the backend), of the figure's size: 7 x (1.9 * 2 + 0.6) in at 110 dpi
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert _png_shape(path) == (round(4.4 * 110), 7 * 110)


def test_save_grids_every_axis_and_labels_the_time_axis_once(tmp_path):
    fig, ax = time_axes(3, "three rows")
    save_figure(fig, ax, tmp_path / "t.png")
    assert [a.get_xlabel() for a in ax] == ["", "", "t [s]"]
    assert all(a.xaxis.get_gridlines()[0].get_visible() for a in ax)
    fig, grid = new_figure(2, 3, (6.0, 4.0), "grid")
    assert grid.shape == (2, 3)
    save_figure(fig, grid, tmp_path / "g.png", dpi=50, time_axis=False)
    assert all(a.get_xlabel() == "" for a in np.ravel(grid))
    assert _png_shape(tmp_path / "g.png") == (200, 300)


def _png_shape(path):
    """Return (rows, columns) of a PNG's pixels."""
    import matplotlib.image

    return matplotlib.image.imread(path).shape[:2]


def _campaign(nonlinear: bool, rng: np.random.Generator):
    """A synthetic campaign result of 30 samples, 4 tracked states and 4 inputs, 50 periods."""
    from types import SimpleNamespace

    N, p, k = 30, 4, 50
    result = {
        "ise": rng.random((N, p)),
        "peak_error": rng.random((N, p)),
        "peak_u": rng.random((N, p)),
        "saturated_fraction": np.where(np.arange(N) < 5, 0.1, 0.0),  # samples 0-4 saturate
        "envelope_min": -np.ones((k, p)),
        "envelope_max": np.ones((k, p)),
    }
    if nonlinear:  # samples 0-2 diverged: inf figures, as sim.campaign.evaluate_nonlinear leaves them
        result["diverged"] = np.arange(N) < 3
        for key in ("ise", "peak_error", "peak_u"):
            result[key][:3] = np.inf
        result["saturated_fraction"][:3] = 1.0
    else:
        result["max_real_eig"] = np.where(np.arange(N) < 2, 0.1, -1.0)
    spec = SimpleNamespace(r=np.zeros((k, p)), dt_c=0.01)
    system = SimpleNamespace(p=p, tracked=("u", "v", "w", "psi"), input_names=("lon", "lat", "col", "ped"))
    return result, {"envelope_sum": np.zeros((k, p))}, spec, system


def _drawn(monkeypatch) -> tuple[list[str], list[np.ndarray]]:
    """Record every figure title and histogram's data drawn from now on."""
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    titles, hists = [], []
    real_title, real_hist = Figure.suptitle, Axes.hist

    def title(fig, t, **kw):
        titles.append(t)
        return real_title(fig, t, **kw)

    def hist(ax, x, *a, **kw):
        hists.append(np.asarray(x))
        return real_hist(ax, x, *a, **kw)

    monkeypatch.setattr(Figure, "suptitle", title)
    monkeypatch.setattr(Axes, "hist", hist)
    return titles, hists


def test_a_campaign_figure_of_linear_models_counts_the_unstable_ones(tmp_path, monkeypatch):
    from heli_lmi_ros.figures.campaign import write_campaign_figure

    titles, hists = _drawn(monkeypatch)
    result, nominal, spec, system = _campaign(False, np.random.default_rng(0))
    path = write_campaign_figure(result, nominal, spec, system, tmp_path / "c.png")
    assert titles == ["Campaign: 30 models, 2 unstable, 5 saturated"]
    assert [h.shape for h in hists] == [(30,)] * 13  # 3 panels of 4 channels, and max Re(eig)
    assert _png_shape(path) == (640, 1280)


def test_a_campaign_figure_of_nonlinear_helicopters_leaves_the_diverged_runs_out(tmp_path, monkeypatch):
    from heli_lmi_ros.figures.campaign import write_campaign_figure

    titles, hists = _drawn(monkeypatch)
    result, nominal, spec, system = _campaign(True, np.random.default_rng(0))
    write_campaign_figure(result, nominal, spec, system, tmp_path / "c.png")
    # 3 diverged; of the 27 that flew, samples 3 and 4 saturated
    assert titles == ["Campaign: 30 nonlinear helicopters, 3 diverged, 2 saturated"]
    assert len(hists) == 12 and all(h.shape == (27,) and np.isfinite(h).all() for h in hists)
