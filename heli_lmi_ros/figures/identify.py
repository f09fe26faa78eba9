"""PNG figure of ``heli-lmi identify``: measured odometry against the identified model's prediction."""

from __future__ import annotations

from pathlib import Path

from heli_lmi_ros.analysis.identify import MEASURED, Identification
from heli_lmi_ros.figures.canvas import save_figure, time_axes

_UNITS = {"u": "m/s", "v": "m/s", "w": "m/s", "p": "rad/s", "q": "rad/s", "r": "rad/s"}


def write_identify_figure(result: Identification, path: str | Path) -> Path:
    """Plot every measured channel (grey) and the prediction (blue) per segment, with each channel's VAF."""
    fig, ax = time_axes(
        len(MEASURED), "identify: measured (grey) and identified model (blue), per segment", width=10, row_height=1.4
    )
    for c, name in enumerate(MEASURED):
        for s in range(result.time.shape[0]):  # segments apart: each starts from its own fitted state
            ax[c].plot(result.time[s], result.measured[s, :, c], color="0.6", lw=0.8)
            ax[c].plot(result.time[s], result.predicted[s, :, c], "C0", lw=0.8)
            ax[c].axvline(result.time[s, 0], color="k", lw=0.4, ls=":")
        ax[c].set_ylabel(f"{name} [{_UNITS.get(name, 'rad')}]")
        ax[c].set_title(f"VAF {result.fit[name]['vaf_percent']:.1f} %", fontsize=8, loc="right")
    return save_figure(fig, ax, path)
