"""Message conversion with rosbags' classes: CDR round trips, layouts, rejections."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from heli_lmi_ros.bag.messages import (
    MessageError,
    MsgFactory,
    flapping_to_ab,
    gains_from_msg,
    measured_state,
    odometry_to_state,
    vector_from_msg,
)
from heli_lmi_ros.bag.recording import TYPESTORE
from heli_lmi_ros.core.frames import (
    body_convention,
    convert_attitude,
    euler_to_quaternion,
    quaternion_to_euler,
    world_convention,
)
from heli_lmi_ros.model.hover import INPUT_NAMES, STATE_NAMES, load_model
from heli_lmi_ros.runtime.controller import Controller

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
    K2, L2, tracked, lags = gains_from_msg(msg, INPUT_NAMES, STATE_NAMES)
    assert lags == (0,)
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


# -- axis conventions ----------------------------------------------------------------------------
_BODY = [STATE_NAMES.index(n) for n in ("u", "v", "w", "p", "q", "r")]
_EULER = [STATE_NAMES.index(n) for n in ("phi", "theta", "psi")]
_states = st.lists(st.floats(-2.0, 2.0), min_size=11, max_size=11).map(np.array)
_attitudes = st.tuples(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))


def _angle_diff(a, b):
    return np.abs((np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi)


@given(_states, _attitudes)
def test_both_conventions_give_the_same_state(x, att):
    x[_EULER] = att
    ned, enu = _cdr(F.odometry(x, 5)), _cdr(F.odometry(x, 5, convention="enu"))
    assert (enu.header.frame_id, enu.child_frame_id) == ("odom", "base_link")
    y_ned, _ = odometry_to_state(ned)
    y_enu, _ = odometry_to_state(enu)
    # Body vectors: sign flips only, so bit-identical; angles: two exact half-turn products, a few ulps.
    assert np.array_equal(y_ned[_BODY], y_enu[_BODY])
    assert _angle_diff(y_ned[_EULER], y_enu[_EULER]).max() < 1e-12
    # Mixed conventions (ENU world with an FRD body, NED world with a FLU body) read the same state too.
    q = ned.pose.pose.orientation
    for world, body in (("odom_enu", "base_link_frd"), ("map_ned", "heli2/base_link_flu")):
        m = _cdr(F.odometry(x, 5))
        qq = convert_attitude([q.x, q.y, q.z, q.w], world.endswith("enu"), body.endswith("flu"))
        m.pose.pose.orientation.x, m.pose.pose.orientation.y, m.pose.pose.orientation.z = qq[:3]
        m.pose.pose.orientation.w = qq[3]
        if body.endswith("flu"):
            t = m.twist.twist
            t.linear.y, t.linear.z, t.angular.y, t.angular.z = -t.linear.y, -t.linear.z, -t.angular.y, -t.angular.z
        m.header.frame_id, m.child_frame_id = world, body
        y, _ = odometry_to_state(m)
        assert np.array_equal(y[_BODY], y_ned[_BODY]) and _angle_diff(y[_EULER], y_ned[_EULER]).max() < 1e-12


_MODEL = load_model()


@settings(deadline=None, max_examples=50)
@given(_states, _attitudes)
def test_both_conventions_give_the_same_command(x, att):
    x[_EULER] = att
    K = np.random.default_rng(1).normal(size=(4, 15))
    cmds = []
    for convention in ("ned", "enu"):
        ctrl = Controller(_MODEL, 0.01)
        ctrl.set_gains(K, np.zeros((4, 4)), ["u", "v", "w", "psi"])
        ctrl.update_state(odometry_to_state(_cdr(F.odometry(x, 0, convention=convention)))[0], 0.0)
        ctrl.update_flapping(flapping_to_ab(_cdr(F.flapping(x[6:8], 0, convention=convention)))[0], 0.0)
        cmds.append(ctrl.step(0.0).raw)
    # psi may come back shifted by 2 pi; the integrators are zero, so K's psi column scales a 1e-12 error
    psi = STATE_NAMES.index("psi")
    shift = np.round((cmds[1] - cmds[0]) / (2 * np.pi * K[:, psi]))
    assert np.abs(cmds[1] - cmds[0] - shift * 2 * np.pi * K[:, psi]).max() < 1e-11 * np.abs(K).sum()


def test_rep103_frames_mean_what_they_say():
    # Level, nose East in ENU/FLU (identity quaternion), flying forward, left and up at 1 m/s:
    # in NED/FRD that is psi = +90 deg, u = 1, v = -1 (right is negative), w = -1 (down is negative).
    m = _cdr(F.odometry(np.zeros(11), 0, convention="enu"))
    m.pose.pose.orientation.x = m.pose.pose.orientation.y = m.pose.pose.orientation.z = 0.0
    m.pose.pose.orientation.w = 1.0
    m.twist.twist.linear.x = m.twist.twist.linear.y = m.twist.twist.linear.z = 1.0
    m.twist.twist.angular.y = 0.5  # pitch rate about the left axis: nose down, q = -0.5 in FRD
    y, _ = odometry_to_state(m)
    assert y[STATE_NAMES.index("psi")] == pytest.approx(math.pi / 2, abs=1e-15)
    assert y[STATE_NAMES.index("phi")] == pytest.approx(0.0, abs=1e-15)
    assert y[STATE_NAMES.index("theta")] == pytest.approx(0.0, abs=1e-15)
    assert [y[STATE_NAMES.index(n)] for n in ("u", "v", "w", "q")] == [1.0, -1.0, -1.0, -0.5]
    ab, _ = flapping_to_ab(_cdr(F.flapping(np.array([0.01, -0.02]), 0, convention="enu")))
    assert ab.tolist() == [0.01, -0.02]
    assert F.flapping(np.array([0.01, -0.02]), 0, convention="enu").vector.x == -0.01


@pytest.mark.parametrize(
    ("world", "body"),
    [("", "base_link_frd"), ("odom_ned", ""), ("odom_xyz", "base_link"), ("odom", "base_footprint"), ("NED", "FRD")],
)
def test_unknown_frames_are_refused(world, body):
    msg = F.odometry(np.zeros(11), 0)
    msg.header.frame_id, msg.child_frame_id = world, body
    with pytest.raises(MessageError, match="odom_unknown_frame"):
        odometry_to_state(msg)
    flap = F.flapping(np.zeros(2), 0)
    flap.header.frame_id = "imu_link"
    with pytest.raises(MessageError, match="flapping_unknown_frame"):
        flapping_to_ab(flap)


@given(st.text(max_size=20))
def test_frame_rule(frame):
    leaf = frame.rsplit("/", 1)[-1]
    w = world_convention(frame)
    assert w == (
        "ned"
        if leaf.endswith("_ned")
        else "enu"
        if leaf.endswith("_enu") or leaf in ("map", "odom", "earth", "world")
        else None
    )
    b = body_convention(frame)
    assert b == ("frd" if leaf.endswith("_frd") else "flu" if leaf.endswith("_flu") or leaf == "base_link" else None)


def test_set_data_keeps_the_layout():
    msg = F.vector_msg(np.zeros(4), "cmd", INPUT_NAMES)
    out = _cdr(F.set_data(msg, np.array([0.1, -0.2, 0.3, -0.4])))
    assert vector_from_msg(out, "cmd", INPUT_NAMES).tolist() == [0.1, -0.2, 0.3, -0.4]
