"""Model files the tests derive from the packaged one, small tracking systems, gains made without an SDP, law checks."""

from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.linalg import solve_discrete_are

from heli_lmi_ros import cli
from heli_lmi_ros.core.augmentation import TrackingSystem
from heli_lmi_ros.design.result import SynthesisResult
from heli_lmi_ros.paths import config_file
from heli_lmi_ros.pipeline import build_design
from heli_lmi_ros.runtime.law import ActuatorReplica, ControlLaw
from heli_lmi_ros.settings import validate
from heli_lmi_ros.sim.embedded import run_closed_loop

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


def assert_one_loop_step_is_batch_step(
    law: ControlLaw, rng: np.random.Generator, steps: int, replica: ActuatorReplica | None = None
) -> None:
    """Step one loop of ``law`` by ``step`` and by ``step_one`` from the same draws: every output bit for bit.

    States (11,) with every third step clipping and the eighth overflowing, references (u, v, w, psi) around the
    paper's steps; no warning in either path.  With ``replica``, also the replica follows the command without the
    law's input offsets.
    """
    batch, one = law.start(1), law.start(1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for k in range(steps):
            x = rng.normal(0.0, 0.5 if k % 3 else 5.0, 11)
            x[0] = 1e308 if k == 7 else x[0]
            r = np.r_[rng.uniform(2.0, 6.0), rng.uniform(0.0, 2.5, 2), rng.uniform(-4.0, 4.0)]
            law.receive(batch, r[None])
            law.receive(one, r[None])
            a, b = law.step(batch, x[None]), law.step_one(one, x)
            assert b.finite is bool(a.finite[0]) and b.saturated.dtype == bool
            for name in ("u", "raw", "saturated", "x", "eta", "trim"):
                np.testing.assert_array_equal(getattr(b, name), getattr(a, name)[0], err_msg=name)
            np.testing.assert_array_equal(one.xi, batch.xi)
            np.testing.assert_array_equal(one.eta, batch.eta)
            if replica is not None and a.finite[0]:
                np.testing.assert_allclose(batch.eta[0], replica.step(a.eta, a.u - a.trim)[0], rtol=0.0, atol=1e-15)


def assert_replays_exactly_and_not_without(
    tmp_path: Path, values: dict[str, Any], off: dict[str, Any], tol: float
) -> None:
    """Record a nonlinear run of ``values`` (DARE gains) and replay it from the same config: difference 0.

    Replayed with ``off`` set instead, the controller differs by more than ``tol``: the option reached the run.
    """
    config = tmp_path / "config.yaml"
    config.write_text(yaml.safe_dump({"/**": {"ros__parameters": values}}))
    params = validate(values)
    design = build_design(params)
    bag = tmp_path / "run"
    res = run_closed_loop(params, bag, design, (dare_result(design), {}))
    assert np.all(np.isfinite(res.x)) and res.summary["clipped_samples"] == 0
    assert cli.main(["replay", str(bag), "--config", str(config), "--plant", "nonlinear", "--tolerance", "0"]) == 0
    config.write_text(yaml.safe_dump({"/**": {"ros__parameters": {**values, **off}}}))
    assert cli.main(["replay", str(bag), "--config", str(config), "--plant", "nonlinear", "--tolerance", str(tol)]) == 1
