"""PNG figure of ``heli-lmi compare``: every design's tracking and commands on one scenario, overlaid."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from heli_lmi_ros.analysis.compare import Entry
from heli_lmi_ros.figures.canvas import save_figure, time_axes


def overlay_figure(
    entries: dict[str, Entry], scenario: str, tracked: Sequence[str], inputs: Sequence[str], path: Path
) -> Path:
    """Tracking (p rows) and commands (m rows) of every design on one scenario, overlaid."""
    rows = len(tracked) + len(inputs)
    fig, ax = time_axes(rows, f"designs compared on scenario {scenario}", width=8, row_height=1.6)
    drawn_ref = False
    for k, (name, e) in enumerate(entries.items()):
        if not e.runs:
            continue
        res = e.runs[scenario]
        for j, ch in enumerate(tracked):
            if not drawn_ref:
                ax[j].plot(res.t, res.r[:, j], "k--", lw=1, label="reference r")
            ax[j].plot(res.t, res.x[:, res.tracked_index[j]], f"C{k}", lw=1, label=name)
            ax[j].set_ylabel(ch)
        for i, u in enumerate(inputs):
            ax[len(tracked) + i].plot(res.t, res.raw[:, i], f"C{k}", lw=1)
            ax[len(tracked) + i].set_ylabel(f"u_{u}")
        drawn_ref = True
    ax[0].legend(loc="lower right", fontsize=7, ncol=3)
    return save_figure(fig, ax, path)
