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
