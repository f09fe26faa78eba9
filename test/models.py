"""Model files the tests derive from the packaged one, small tracking systems, and gains made without an SDP."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.linalg import solve_discrete_are

from heli_lmi_ros.core.augmentation import TrackingSystem
from heli_lmi_ros.design.result import SynthesisResult
from heli_lmi_ros.paths import config_file

#: Every control derivative: zeroing them leaves (A_a, B2) unstabilisable.
CONTROL_KEYS = ("Alon", "Blat", "Zcol", "Ncol", "Nped")


def model_with(values: dict[str, float]) -> dict[str, Any]:
    """The default model's mapping with the parameters ``values`` (key -> value) set."""
    data = yaml.safe_load(config_file("raptor90se_hover.yaml").read_text())
    for key, value in values.items():
        data["parameters"][key]["value"] = value
    return data


def write_model_with(values: dict[str, float], path: Path) -> str:
    """Write :func:`model_with` to ``path`` and return the path as a string (a ``model_file`` parameter)."""
    Path(path).write_text(yaml.safe_dump(model_with(values)))
    return str(path)


def no_controls() -> dict[str, Any]:
    """The default model's mapping with every control derivative set to 0."""
    return model_with(dict.fromkeys(CONTROL_KEYS, 0.0))


def write_no_controls(directory: Path) -> Path:
    """Write :func:`no_controls` to ``directory/no_controls.yaml`` and return the path."""
    path = Path(directory) / "no_controls.yaml"
    path.write_text(yaml.safe_dump(no_controls()))
    return path


def dare_gains(design: Any) -> np.ndarray:
    """Discrete LQR gains on a design's sampled model (Riccati, no SDP): a stable law, (m, n_a)."""
    sys = design.system
    Q = np.eye(sys.A_a.shape[0]) * 1e-3
    Q[-4:, -4:] = np.eye(4)
    R = np.eye(4) * 10.0
    P = solve_discrete_are(sys.A_a, sys.B2, Q, R)
    K = -np.linalg.solve(R + sys.B2.T @ P @ sys.B2, sys.B2.T @ P @ sys.A_a)
    assert np.abs(np.linalg.eigvals(sys.A_a + sys.B2 @ K)).max() < 1.0
    return K


def dare_result(design: Any) -> SynthesisResult:
    """:func:`dare_gains` as a design's result, no feedforward."""
    return SynthesisResult(
        status="optimal", reason="", mode="certified", K=dare_gains(design), L=np.zeros((4, 4)), gamma=math.inf
    )


def scalar_tracking_system(A_a: np.ndarray, b: float, integral_weight: float = 1.0) -> TrackingSystem:
    """Return one state x tracking r (eq. 2-3): ``x_a = [x; xi]``, ``B2 = [b; 0]``, ``z = [r - x; w xi]``."""
    return TrackingSystem(
        A_a=A_a,
        B1=np.array([[0.0], [1.0]]),
        B2=np.array([[b], [0.0]]),
        C=np.array([[-1.0, 0.0], [0.0, integral_weight]]),
        D1=np.array([[1.0], [0.0]]),
        D2=np.zeros((2, 1)),
        C_t=np.array([[1.0]]),
        tracked=("x",),
        state_names=("x", "int_x"),
        input_names=("u",),
    )
