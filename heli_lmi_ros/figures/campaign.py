"""PNG figure of a Monte-Carlo campaign: histograms of the figures of merit and the tracking envelope."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from heli_lmi_ros.core.augmentation import TrackingSystem
from heli_lmi_ros.figures.canvas import new_figure, save_figure
from heli_lmi_ros.sim.campaign import LoopSpec


def write_campaign_figure(
    result: Mapping[str, Any], nominal: Mapping[str, Any], spec: LoopSpec, system: TrackingSystem, path: Path
) -> Path:
    """Histograms of ``int e^2/c^2``, ``peak |e|/c``, ``peak |u|`` and the stability figure (top); x_t's envelope.

    The stability panel is ``max Re(eig)`` of the linear models' closed loops, or, for a campaign of nonlinear
    helicopters (``result["diverged"]``), the count of runs that diverged or had no trim; the histograms then
    hold the runs that flew (the others' figures are inf).
    """
    cols = max(4, system.p)
    nonlinear = "diverged" in result
    unstable = result["diverged"] if nonlinear else result["max_real_eig"] >= 0
    flew = ~unstable if nonlinear else np.ones(unstable.size, dtype=bool)
    title = (
        f"Campaign: {unstable.size} {'nonlinear helicopters' if nonlinear else 'models'}, "
        f"{int(unstable.sum())} {'diverged' if nonlinear else 'unstable'}, "
        f"{int((result['saturated_fraction'][flew] > 0).sum())} saturated"
    )
    fig, ax = new_figure(2, cols, (3.2 * cols, 6.4), title)
    panels = (
        ("ise", system.tracked, "int (e/c)^2 dt [s]"),
        ("peak_error", system.tracked, "peak |e|/c"),
        ("peak_u", system.input_names, "peak |u| (limit 1)"),
    )
    for k, (key, names, label) in enumerate(panels):
        for j, name in enumerate(names):
            ax[0, k].hist(result[key][flew, j], bins=40, histtype="step", label=name)
        ax[0, k].set_xlabel(label)
        ax[0, k].legend(fontsize=7)
    if nonlinear:
        ax[0, 3].bar(["flew", "diverged or untrimmable"], [int(flew.sum()), int(unstable.sum())], color=["C2", "C3"])
        ax[0, 3].set_ylabel("runs")
    else:
        ax[0, 3].hist(result["max_real_eig"], bins=40, color="C4")
        ax[0, 3].set_xlabel("max Re(eig) of the closed loop [1/s]")
    t = np.arange(spec.r.shape[0]) * spec.dt_c
    for j, name in enumerate(system.tracked):
        a = ax[1, j]
        a.fill_between(t, result["envelope_min"][:, j], result["envelope_max"][:, j], color="C1", alpha=0.35)
        a.plot(t, nominal["envelope_sum"][:, j], "C1", lw=1, label="nominal model")
        a.plot(t, spec.r[:, j], "k--", lw=0.8, label="reference r")
        a.set_xlabel("t [s]")
        a.set_ylabel(name)
    ax[1, 0].legend(fontsize=7, loc="lower right")
    for a in ax[0, 4:]:
        a.set_visible(False)
    for a in ax[1, system.p :]:
        a.set_visible(False)
    return save_figure(fig, ax, path, dpi=100, time_axis=False)
