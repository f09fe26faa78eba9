"""Odometry from its CDR bytes (controller_node's raw subscription), decoded by rosbags, against the message itself.

rosbags serialises a message (either byte order); the state of the bytes decoded must be the message's, bit for bit,
or be refused alike; bytes that are no Odometry are refused as malformed, never turned into a state.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_typestore

from heli_lmi_ros.bag.messages import MessageError, MsgFactory, odometry_from_cdr, odometry_to_state

F = MsgFactory.rosbags()
STORE = get_typestore(Stores.ROS2_JAZZY)
ODOM = "nav_msgs/msg/Odometry"
#: Frame ids of every length 0-11 before a suffix (CDR pads each string to the next 4, the pose to 8), non-ASCII too.
prefixes = st.text(alphabet="ab/é_", max_size=11)
world_suffixes = st.sampled_from(["_ned", "_enu", "odom", "map", "", "_xyz"])
body_suffixes = st.sampled_from(["_frd", "_flu", "base_link", "", "_up"])
values = st.floats(allow_nan=True, allow_infinity=True, width=64)


def _cdr(msg: object, little_endian: bool) -> bytes:
    return bytes(STORE.serialize_cdr(msg, ODOM, little_endian=little_endian))


def _decode(decoder: Callable[[Any], tuple[np.ndarray, int]], arg: Any) -> tuple[bytes, int] | str:
    """Return the decoded state's bytes and stamp, or the reason of the refusal."""
    try:
        x, stamp = decoder(arg)
    except MessageError as exc:
        return str(exc)
    return x.tobytes(), stamp


@given(
    st.lists(st.floats(-50.0, 50.0), min_size=11, max_size=11),
    st.sampled_from(["ned", "enu"]),
    st.integers(0, 2**31 - 1),
    st.integers(0, 999_999_999),
    prefixes,
    world_suffixes,
    prefixes,
    body_suffixes,
    st.booleans(),
)
def test_cdr_decode_is_the_message_decode(x, convention, sec, nanosec, world, ws, body, bs, little_endian):
    msg = F.odometry(np.array(x), sec * 1_000_000_000 + nanosec, convention=convention)
    msg.header.frame_id, msg.child_frame_id = world + ws, body + bs
    decoded = odometry_from_cdr(_cdr(msg, little_endian))
    assert _decode(odometry_to_state, decoded) == _decode(odometry_to_state, msg)
    assert (decoded.header.frame_id, decoded.child_frame_id) == (msg.header.frame_id, msg.child_frame_id)


@given(st.integers(0, 9), values, st.booleans())
def test_cdr_decode_refuses_a_bad_field_as_the_message_decode(field, value, little_endian):
    """A non-finite twist or orientation entry, or a quaternion off unit length, is refused with the same reason."""
    msg = F.odometry(np.zeros(11), 0)
    q, twist = msg.pose.pose.orientation, msg.twist.twist
    target, name = [(q, "x"), (q, "y"), (q, "z"), (q, "w")][field] if field < 4 else (None, None)
    if target is None:
        target, name = [twist.linear, twist.angular][(field - 4) // 3], "xyz"[(field - 4) % 3]
    setattr(target, name, value)
    expected = _decode(odometry_to_state, msg)
    assert _decode(odometry_to_state, odometry_from_cdr(_cdr(msg, little_endian))) == expected
    if not math.isfinite(value):
        assert expected == "odom_non_finite"


@pytest.mark.parametrize("little_endian", [True, False])
def test_every_truncation_is_refused_as_malformed(little_endian):
    data = _cdr(F.odometry(np.zeros(11), 0), little_endian)
    odometry_from_cdr(data)
    for cut in range(len(data)):
        with pytest.raises(MessageError, match=r"^odom_malformed$"):
            odometry_from_cdr(data[:cut])


@pytest.mark.parametrize(
    "edit",
    [
        lambda d: b"\x00\x07" + d[2:],  # XCDR2 encapsulation: other alignments, not decoded
        lambda d: b"\x01\x00" + d[2:],  # no CDR encapsulation at all
        lambda d: d[:16] + b"\xff" + d[17:],  # the frame id is no UTF-8
        lambda d: d[:12] + (len(d)).to_bytes(4, "little") + d[16:],  # a frame id longer than the message
        lambda d: d[:12] + (0).to_bytes(4, "little") + d[16:],  # a string without even its NUL
    ],
)
def test_bytes_that_are_no_xcdr1_odometry_are_refused_as_malformed(edit):
    data = _cdr(F.odometry(np.zeros(11), 0), little_endian=True)
    with pytest.raises(MessageError, match=r"^odom_malformed$"):
        odometry_from_cdr(edit(data))
