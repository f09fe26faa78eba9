"""Message conversion with rosbags' classes: CDR round trips, layouts, rejections."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from heli_lmi_ros.messages import (
    MessageError,
    MsgFactory,
    euler_to_quaternion,
    flapping_to_ab,
    gains_from_msg,
    measured_state,
    odometry_to_state,
    quaternion_to_euler,
    vector_from_msg,
)
from heli_lmi_ros.model import INPUT_NAMES, STATE_NAMES
from heli_lmi_ros.recording import TYPESTORE

F = MsgFactory.rosbags()


def _cdr(msg):
    return TYPESTORE.deserialize_cdr(TYPESTORE.serialize_cdr(msg, msg.__msgtype__), msg.__msgtype__)


def test_quaternion_closed_form_matches_scipy(rng):
    for phi, theta, psi in rng.uniform(-1.5, 1.5, (200, 3)):
        q = np.array(euler_to_quaternion(phi, theta, psi))
        ref = Rotation.from_euler("ZYX", [psi, theta, phi]).as_quat()
        assert min(np.abs(q - ref).max(), np.abs(q + ref).max()) < 1e-15
        np.testing.assert_allclose(quaternion_to_euler(*q), [phi, theta, psi], atol=1e-12)


def test_odometry_round_trip_through_cdr(rng):
    x = rng.normal(0, 0.3, 11)
    msg = _cdr(F.odometry(x, 1_500_000_123))
    y, stamp = odometry_to_state(msg)
    assert stamp == 1_500_000_123 and msg.header.frame_id == "odom_ned" and msg.child_frame_id == "base_link_frd"
    keep = [i for i, n in enumerate(STATE_NAMES) if n not in ("a", "b")]
    np.testing.assert_allclose(y[keep], x[keep], atol=1e-14)
    assert y[6] == y[7] == 0.0
    assert np.array_equal(measured_state(x), y)  # the embedded loop's shortcut is bit-identical


def test_flapping_and_vectors_round_trip():
    ab, stamp = flapping_to_ab(_cdr(F.flapping(np.array([0.01, -0.02]), 42)))
    assert ab.tolist() == [0.01, -0.02] and stamp == 42
    msg = _cdr(F.vector_msg(np.array([1.0, 2.0, 3.0, 4.0]), "reference", ["u", "v", "w", "psi"]))
    assert msg.layout.dim[0].label == "reference:u,v,w,psi" and msg.layout.dim[0].size == 4
    assert vector_from_msg(msg, "reference", ["u", "v", "w", "psi"]).tolist() == [1.0, 2.0, 3.0, 4.0]


def test_gains_round_trip(rng):
    K, L = rng.normal(size=(4, 15)), rng.normal(size=(4, 4))
    names = [*STATE_NAMES, "int_u", "int_v", "int_w", "int_psi"]
    msg = _cdr(F.gains(K, L, INPUT_NAMES, names, ["u", "v", "w", "psi"]))
    assert [d.size for d in msg.layout.dim] == [4, 19] and [d.stride for d in msg.layout.dim] == [76, 19]
    K2, L2, tracked = gains_from_msg(msg, INPUT_NAMES, STATE_NAMES)
    assert np.array_equal(K2, K) and np.array_equal(L2, L) and tracked == ["u", "v", "w", "psi"]


def test_unlabelled_arrays_are_accepted_by_size():
    cls = F.cls("std_msgs/msg/Float64MultiArray")
    layout = F.cls("std_msgs/msg/MultiArrayLayout")(dim=[], data_offset=0)
    msg = cls(layout=layout, data=np.array([0.1, 0.2, 0.3, 0.4]))
    assert vector_from_msg(msg, "setpoint", ["u", "v", "w", "psi"]).tolist() == [0.1, 0.2, 0.3, 0.4]


@pytest.mark.parametrize(
    ("msg", "reason"),
    [
        (F.vector_msg(np.zeros(3), "reference", ["u", "v", "w"]), "reference_layout_mismatch"),
        (F.vector_msg(np.zeros(4), "cmd", ["u", "v", "w", "psi"]), "reference_layout_mismatch"),
        (F.vector_msg(np.array([0, 0, math.nan, 0]), "reference", ["u", "v", "w", "psi"]), "reference_non_finite"),
    ],
)
def test_bad_vectors(msg, reason):
    with pytest.raises(MessageError, match=reason):
        vector_from_msg(msg, "reference", ["u", "v", "w", "psi"])


def test_bad_odometry():
    msg = F.odometry(np.zeros(11), 0)
    msg.pose.pose.orientation.w = 0.5
    with pytest.raises(MessageError, match="odom_quaternion_not_unit"):
        odometry_to_state(msg)
    msg = F.odometry(np.zeros(11), 0)
    msg.twist.twist.linear.x = math.inf
    with pytest.raises(MessageError, match="odom_non_finite"):
        odometry_to_state(msg)


def test_bad_gains(rng):
    names = [*STATE_NAMES, "int_u", "int_v", "int_w", "int_psi"]
    msg = F.gains(rng.normal(size=(4, 15)), rng.normal(size=(4, 4)), INPUT_NAMES, names, ["u", "v", "w", "psi"])
    wrong_rows = F.gains(np.zeros((4, 15)), np.zeros((4, 4)), ["a", "b", "c", "d"], names, ["u", "v", "w", "psi"])
    with pytest.raises(MessageError, match="gains_layout_mismatch"):
        gains_from_msg(wrong_rows, INPUT_NAMES, STATE_NAMES)
    msg.data = msg.data[:-1]
    with pytest.raises(MessageError, match="gains_wrong_size"):
        gains_from_msg(msg, INPUT_NAMES, STATE_NAMES)


def test_diagnostics_serialise():
    msg = _cdr(F.diagnostics(7, [(2, "heli_lmi_ros: controller", "stale", {"commands": 3})]))
    assert (
        msg.status[0].level == 2 and msg.status[0].values[0].key == "commands" and msg.status[0].values[0].value == "3"
    )
