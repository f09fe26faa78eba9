"""PNG figure of ``heli-lmi envelope``: peak error and command against the step's scale, per axis and plant."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from heli_lmi_ros.analysis.envelope import EnvelopePoint
from heli_lmi_ros.figures.canvas import new_figure, save_figure


def write_envelope_figure(points: Sequence[EnvelopePoint], path: str | Path) -> Path:
    """Write the figure: peak error in semi-axes of E(R) and peak ``|u|``, a column per axis, a line per plant."""
    axes = list(dict.fromkeys(p.axis for p in points))
    plants = list(dict.fromkeys(p.plant for p in points))
    title = "boundary steps of E(R) scaled by s: inside the certified set for s <= 1"
    fig, ax = new_figure(2, len(axes), (3.2 * len(axes), 5.5), title, sharex=True)
    for c, name in enumerate(axes):
        for k, plant in enumerate(plants):
            pts = [p for p in points if p.axis == name and p.plant == plant and p.finite]
            s = [p.scale for p in pts]
            ax[0, c].plot(s, [p.peak_error for p in pts], f"C{k}o-", lw=1, ms=3, label=plant)
            ax[1, c].plot(s, [p.peak_command for p in pts], f"C{k}o-", lw=1, ms=3, label=plant)
            lost = [p.scale for p in points if p.axis == name and p.plant == plant and not p.finite]
            for x in lost:  # diverged: marked on the axis
                ax[1, c].axvline(x, color=f"C{k}", ls=":", lw=1)
        for r in range(2):
            ax[r, c].axvline(1.0, color="k", lw=0.8, ls="--")
        ax[1, c].axhline(1.0, color="r", lw=0.8)
        ax[0, c].set_title(f"step on {name}")
        ax[1, c].set_xlabel("scale s")
    ax[0, 0].set_ylabel("peak |e| / b")
    ax[1, 0].set_ylabel("peak |u| (unclipped)")
    ax[0, 0].legend(fontsize=7)
    return save_figure(fig, ax, path, time_axis=False)
