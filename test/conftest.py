"""Shared fixtures: the default model and one synthesis per mode, computed once per session."""

from __future__ import annotations

import numpy as np
import pytest

from heli_lmi_ros.model.actuators import IDEAL_PARAMS
from heli_lmi_ros.model.hover import HeliModel, load_model
from heli_lmi_ros.pipeline import Design, build_design, run_synthesis
from heli_lmi_ros.settings import validate


@pytest.fixture(scope="session")
def model() -> HeliModel:
    return load_model()


@pytest.fixture(scope="session")
def certified() -> tuple[Design, object, dict]:
    """The H-inf SDP design on the ideal loop (no servos, no delay)."""
    design = build_design(validate({"design": "hinf", **IDEAL_PARAMS}))
    gains, certs = run_synthesis(design)
    assert gains.ok, gains.reason
    return design, gains, certs


@pytest.fixture(scope="session")
def tracking() -> tuple[Design, object, dict]:
    """The continuous tracking design (certified mode, ``design: tracking``) on the ideal loop."""
    design = build_design(validate(IDEAL_PARAMS))
    gains, certs = run_synthesis(design, arbitrary_references=False)
    assert gains.ok, gains.reason
    return design, gains, certs


@pytest.fixture(scope="session")
def flying() -> tuple[Design, object, dict]:
    """The default design: the sampled tracking design on the loop that flies (servos, 40 ms, 100 Hz)."""
    design = build_design(validate({}))
    gains, certs = run_synthesis(design, arbitrary_references=False)
    assert gains.ok, gains.reason
    return design, gains, certs


@pytest.fixture(scope="session")
def paper_tau1() -> tuple[Design, object, dict]:
    design = build_design(validate({"mode": "paper", "tau1": 1.0, **IDEAL_PARAMS}))
    gains, certs = run_synthesis(design, arbitrary_references=False)
    assert gains.ok, gains.reason
    return design, gains, certs


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


#: The session syntheses above: a test that uses one waits for SDP solves.
SYNTHESIS_FIXTURES = frozenset({"certified", "tracking", "flying", "paper_tau1"})
#: Modules whose tests solve SDPs, run whole syntheses through the CLI, or launch ROS.
SLOW_MODULES = (
    "test_synthesis",
    "test_robust_design",
    "test_robust_certify",
    "test_tracking_design",
    "test_compare",
    "test_cli",
    "test_flying",
    "test_gains_file",
    "test_lqi",
    "test_verify",
    "test_launch_",
)


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "slow: solves SDPs or launches ROS; the quick tier is -m 'not slow'")


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        module = getattr(getattr(item, "module", None), "__name__", "")  # launch_testing's items have none
        if SYNTHESIS_FIXTURES & set(getattr(item, "fixturenames", ())) or module.startswith(SLOW_MODULES):
            item.add_marker(pytest.mark.slow)
