"""PNG figures of an embedded run, matching the paper's Fig. 3-6."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from heli_lmi_ros.figures.canvas import save_figure, time_axes
from heli_lmi_ros.model.hover import STATE_NAMES
from heli_lmi_ros.sim.embedded import RunResult

_UNITS = {"u": "m/s", "v": "m/s", "w": "m/s", "psi": "rad"}


def write_figures(res: RunResult, tracked: tuple[str, ...], input_names: tuple[str, ...], out: Path) -> list[Path]:
    """Write fig3_references.png, fig4_tracking.png, fig5_commands.png, fig6_attitude.png into ``out``."""
    paths = []
    fig, ax = time_axes(len(tracked), "Fig. 3 - reference trajectories from step targets")
    for j, name in enumerate(tracked):
        ax[j].plot(res.t, res.target[:, j], "k--", lw=1, label="step target")
        ax[j].plot(res.t, res.r[:, j], "C0", label="reference r")
        ax[j].set_ylabel(f"{name} [{_UNITS.get(name, '')}]")
    ax[0].legend(loc="lower right")
    paths.append(save_figure(fig, ax, out / "fig3_references.png"))

    fig, ax = time_axes(len(tracked), "Fig. 4 - reference tracking and error e = r - x_t (right axis)")
    for j, name in enumerate(tracked):
        y = res.x[:, res.tracked_index[j]]
        ax[j].plot(res.t, res.r[:, j], "k--", lw=1, label="reference r")
        ax[j].plot(res.t, y, "C1", label="helicopter")
        ax[j].set_ylabel(f"{name} [{_UNITS.get(name, '')}]")
        err = ax[j].twinx()
        err.plot(res.t, res.r[:, j] - y, "C3", lw=0.8, label="error e")
        err.set_ylabel("e", color="C3")
        err.tick_params(axis="y", colors="C3")
    ax[0].legend(loc="lower right")
    paths.append(save_figure(fig, ax, out / "fig4_tracking.png"))

    fig, ax = time_axes(len(input_names), "Fig. 5 - control inputs (limits +-1)")
    for i, name in enumerate(input_names):
        ax[i].plot(res.t, res.u[:, i], "C2")
        ax[i].axhline(1.0, color="r", lw=0.8, ls=":")
        ax[i].axhline(-1.0, color="r", lw=0.8, ls=":")
        peak = float(np.abs(res.raw[:, i]).max())
        ax[i].set_ylabel(f"u_{name}")
        ax[i].set_title(f"peak |u| = {peak:.3f}", fontsize=8, loc="right")
    paths.append(save_figure(fig, ax, out / "fig5_commands.png"))

    fig, ax = time_axes(2, "Fig. 6 - roll and pitch angles")
    for k, (state, name) in enumerate((("phi", "phi (roll)"), ("theta", "theta (pitch)"))):
        ax[k].plot(res.t, np.degrees(res.x[:, STATE_NAMES.index(state)]), "C3")
        ax[k].set_ylabel(f"{name} [deg]")
    paths.append(save_figure(fig, ax, out / "fig6_attitude.png"))
    return paths
