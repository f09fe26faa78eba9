"""Figures outside pyplot: no global figure registry, no backend switch in the caller's process."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def new_figure(
    rows: int, cols: int, figsize: tuple[float, float], title: str, **subplots: Any
) -> tuple[Any, np.ndarray]:
    """Return a ``matplotlib.figure.Figure`` with its title and a (rows, cols) grid of axes, always 2-D.

    ``savefig`` renders a PNG with Agg whatever backend the caller's process uses, and the figure is freed
    with its last reference (pyplot would keep it until closed, and its import costs a second or two).
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    ax = fig.subplots(rows, cols, squeeze=False, **subplots)
    fig.suptitle(title)
    return fig, ax


def time_axes(rows: int, title: str, width: float = 7.0, row_height: float = 1.9) -> tuple[Any, np.ndarray]:
    """Return a figure with a column of ``rows`` axes sharing the time axis: (figure, axes of shape (rows,))."""
    fig, ax = new_figure(rows, 1, (width, row_height * rows + 0.6), title, sharex=True)
    return fig, ax[:, 0]


def save_figure(fig: Any, ax: np.ndarray, path: str | Path, dpi: int = 110, time_axis: bool = True) -> Path:
    """Grid every axis (label the last row's time axis), lay out, write the PNG at ``path``; return the path."""
    ax = np.asarray(ax)
    if time_axis:
        ax.reshape(-1)[-1].set_xlabel("t [s]")
    for a in ax.ravel():
        a.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    return Path(path)
