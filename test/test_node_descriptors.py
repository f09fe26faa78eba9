"""The parameter descriptors the nodes declare: every spec's range as rcl_interfaces carries it.

A ROS client (``ros2 param describe``, rqt) reads the range from the descriptor; rclpy refuses a value outside it
before the node's own check.  Skipped, with the reason, where rclpy or the colcon-installed package are missing.
"""

from __future__ import annotations

import pytest
from ros_env import require_ros

require_ros()

from heli_lmi_ros.nodes.common import descriptor, spec_descriptor  # noqa: E402
from heli_lmi_ros.settings import SPECS, ParamSpec  # noqa: E402

INT64 = (-(2**63), 2**63 - 1)


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.name)
def test_every_scalar_range_is_in_its_descriptor(spec):
    d = descriptor(spec.name, read_only=True)
    assert d.read_only and d.description == spec.description and d.additional_constraints == spec.range_text()
    number = isinstance(spec.default, (int, float)) and not isinstance(spec.default, bool)
    if not number or (spec.low is None and spec.high is None):
        assert list(d.floating_point_range) == [] and list(d.integer_range) == []
    elif isinstance(spec.default, float):
        if spec.low is not None and spec.high is not None:
            (r,) = d.floating_point_range
            assert (r.from_value, r.to_value, r.step) == (spec.low, spec.high, 0.0)
    else:
        (r,) = d.integer_range
        assert (r.from_value, r.to_value, r.step) == (spec.low, spec.high, 1)


@pytest.mark.parametrize(("low", "high", "expected"), [(0, None, (0, INT64[1])), (None, 5, (INT64[0], 5))])
def test_an_integer_range_open_at_one_end_is_closed_by_int64(low, high, expected):
    (r,) = spec_descriptor(ParamSpec("n", 1, "a count", low=low, high=high)).integer_range
    assert (r.from_value, r.to_value) == expected
