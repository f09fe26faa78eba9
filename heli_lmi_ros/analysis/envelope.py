"""Where the hover design stops being valid: steps along each axis of E(R), scaled past its boundary.

The certificates hold for steps inside the reference ellipsoid ``E(R) = {c : c^T R c <= 1}`` (eq. 7) on the
linear model. The envelope flies single steps ``s b_j e_j`` to the ellipsoid's boundary along each of its axes
(R is diagonal, so its axes are the tracked channels and ``b_j`` their semi-axes) scaled by s, on the linear and
the nonlinear plant with the same gains, and reports per step the worst tracking error in units of the
semi-axes, the largest command and the share of the run spent clipped. On the linear plant every figure is
linear in s until a command clips; where the nonlinear plant's figures leave that line, the hover model no
longer describes the helicopter.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from heli_lmi_ros.core.reference import Scenario
from heli_lmi_ros.design.result import SynthesisResult
from heli_lmi_ros.errors import ConfigError
from heli_lmi_ros.pipeline import Design
from heli_lmi_ros.settings import validate
from heli_lmi_ros.sim.embedded import run_closed_loop

#: Scales of the boundary step: inside E(R) (s <= 1, the certified set), then past it.
SCALES = (0.25, 0.5, 1.0, 1.5, 2.0, 3.0)
#: When the step is taken, s (the vehicle at rest in hover before it).
STEP_TIME = 1.0


@dataclass(frozen=True)
class EnvelopePoint:
    """One step of the envelope.

    Attributes
    ----------
    plant : str
        'linear' or 'nonlinear'.
    axis : str
        The tracked channel stepped.
    scale : float
        s: the step is ``s b_j`` on that channel.
    peak_error : float
        ``max_t max_i |r_i - x_i| / b_i``: the worst tracking error over every channel, in semi-axes of E(R).
    peak_command : float
        ``max_t max_i |K x_a + L r|_i``, unclipped.
    saturated_fraction : float
        Share of the control instants with a clipped channel.
    finite : bool
        The run stayed finite (a diverged run's figures are inf).
    """

    plant: str
    axis: str
    scale: float
    peak_error: float
    peak_command: float
    saturated_fraction: float
    finite: bool


def boundary_steps(b: np.ndarray) -> np.ndarray:
    """The boundary points ``b_j e_j`` of E(R) along its axes, one row each, (p, p)."""
    return np.diag(b)


def envelope(
    params: Mapping[str, Any],
    design: Design,
    gains: tuple[SynthesisResult, dict[str, Any]],
    scales: Sequence[float] = SCALES,
    plants: Sequence[str] = ("linear", "nonlinear"),
) -> list[EnvelopePoint]:
    """Fly every boundary step at every scale on every plant with the same gains.

    Parameters
    ----------
    params : mapping
        Validated parameters; ``reference_bounds`` gives the semi-axes b, ``duration`` each run's length, s.
    design, gains
        The design and its (gains, certificates), flown as they are.
    scales : sequence of float
        Positive scales s of the boundary step.
    plants : sequence of str
        Plant models to fly ('linear', 'nonlinear').

    Raises
    ------
    ConfigError
        A scale is not a finite positive number, or the run is too short to take the step.
    """
    if not all(np.isfinite(s) and s > 0.0 for s in scales):
        raise ConfigError(f"envelope scales must be finite numbers > 0, got {list(scales)}")
    if params["duration"] <= STEP_TIME:
        raise ConfigError(f"'duration' must be > {STEP_TIME} s for an envelope (the step is at {STEP_TIME} s)")
    b = 1.0 / np.sqrt(np.diag(design.R))  # R = diag(1 / b^2) (eq. 25)
    names = design.system.tracked
    points = []
    for plant in plants:
        run_params = validate({**params, "plant_model": plant})
        for j, step in enumerate(boundary_steps(b)):
            for s in scales:
                scenario = Scenario(np.array([STEP_TIME]), (s * step)[None], float(params["duration"]))
                with np.errstate(all="ignore"):  # a diverging nonlinear run is a result, not a warning
                    res = run_closed_loop(run_params, None, design, gains, scenario=scenario)
                    e = np.abs(res.r - res.x[:, res.tracked_index]) / b
                finite = bool(np.isfinite(res.x).all() and np.isfinite(res.raw).all())
                sat = np.abs(res.raw) > 1.0
                points.append(
                    EnvelopePoint(
                        plant,
                        names[j],
                        float(s),
                        float(e.max()) if finite else float("inf"),
                        float(np.abs(res.raw).max()) if finite else float("inf"),
                        float(sat.any(axis=1).mean()),
                        finite,
                    )
                )
    return points
