"""Property-based tests (hypothesis) of message conversion and labelled layouts, with rosbags' classes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from heli_lmi_ros.bag.messages import (
    MessageError,
    MsgFactory,
    flapping_to_ab,
    gains_from_msg,
    measured_state,
    odometry_to_state,
    vector_from_msg,
)
from heli_lmi_ros.core.frames import euler_to_quaternion, quaternion_to_euler
from heli_lmi_ros.model.hover import INPUT_NAMES, STATE_NAMES

F = MsgFactory.rosbags()
finite = st.floats(-1e6, 1e6, allow_nan=False)
non_finite = st.sampled_from([math.nan, math.inf, -math.inf])
names_list = st.lists(st.sampled_from(STATE_NAMES), min_size=1, max_size=6, unique=True)
kinds = st.sampled_from(["reference", "setpoint", "cmd", "input"])
#: |theta| <= 1.5 rad keeps cos(theta) >= 0.07, so phi and psi come back to ~eps / 0.07.
THETA_MAX = 1.5


def _wrap(angle: float) -> float:
    return math.remainder(angle, 2 * math.pi)


@given(
    st.floats(-math.pi, math.pi),
    st.floats(-THETA_MAX, THETA_MAX),
    st.floats(-math.pi, math.pi),
)
def test_euler_quaternion_round_trip(phi, theta, psi):
    q = euler_to_quaternion(phi, theta, psi)
    assert abs(math.fsum(v * v for v in q) - 1.0) < 1e-15
    back = quaternion_to_euler(*q)
    # Each of ~10 rounded products errs by eps; atan2/asin amplify that by at most 1/cos(theta) <= 15.
    tol = 1e-13
    assert abs(back[1] - theta) < tol
    assert abs(_wrap(back[0] - phi)) < tol and abs(_wrap(back[2] - psi)) < tol


@given(
    st.lists(st.floats(-50.0, 50.0), min_size=11, max_size=11),
    st.floats(-THETA_MAX, THETA_MAX),
    st.integers(0, 2**63 - 1),
)
def test_odometry_decodes_to_the_measured_state(values, theta, t_ns):
    x = np.array(values)
    x[STATE_NAMES.index("theta")] = theta
    y, stamp = odometry_to_state(F.odometry(x, t_ns))
    assert stamp == t_ns
    assert np.array_equal(y, measured_state(x))


@given(kinds, names_list, kinds, names_list, st.data())
def test_vector_layout_accepted_exactly_when_it_matches(kind, names, sent_kind, sent_names, data):
    values = np.array(data.draw(st.lists(finite, min_size=len(sent_names), max_size=len(sent_names))))
    msg = F.vector_msg(values, sent_kind, sent_names)
    if sent_kind == kind and sent_names == names:
        assert np.array_equal(vector_from_msg(msg, kind, names), values)
    else:
        with pytest.raises(MessageError, match=f"{kind}_(layout_mismatch|wrong_size)"):
            vector_from_msg(msg, kind, names)


@given(names_list, st.integers(0, 8))
def test_vector_size_must_match_the_labels(names, size):
    msg = F.float_array(np.zeros(size), [f"reference:{','.join(names)}"])
    if size == len(names):
        assert vector_from_msg(msg, "reference", names).shape == (size,)
    else:
        with pytest.raises(MessageError, match="reference_wrong_size"):
            vector_from_msg(msg, "reference", names)


@given(names_list, st.data(), non_finite)
def test_vector_with_any_non_finite_entry_is_refused(names, data, bad):
    values = np.zeros(len(names))
    values[data.draw(st.integers(0, len(names) - 1))] = bad
    with pytest.raises(MessageError, match="reference_non_finite"):
        vector_from_msg(F.vector_msg(values, "reference", names), "reference", names)


def _gains_msg(K, L, inputs, states, int_tracked, ref_tracked, lags=(0,)):
    cols = [*states, *(f"int_{t}" for t in int_tracked)]
    return F.gains(K, L, inputs, cols, ref_tracked, lags)


taps = st.lists(st.integers(1, 400), unique=True, max_size=4).map(lambda v: (0, *sorted(v)))
replicas = st.sampled_from([(), ("s_lon", "s_lon_rate", "u_lon_k-1")])


@given(names_list, taps, replicas, st.data())
def test_gains_round_trip_for_any_tracked_set_taps_and_replica(tracked, lags, replica, data):
    p, J, nk = len(tracked), len(lags), 11 + len(replica) + len(tracked)
    K = np.array(data.draw(st.lists(finite, min_size=4 * nk, max_size=4 * nk))).reshape(4, nk)
    L = np.array(data.draw(st.lists(finite, min_size=4 * p * J, max_size=4 * p * J))).reshape(4, p * J)
    msg = _gains_msg(K, L, INPUT_NAMES, [*STATE_NAMES, *replica], tracked, tracked, lags)
    K2, L2, got, got_lags = gains_from_msg(msg, INPUT_NAMES, STATE_NAMES, replica)
    assert np.array_equal(K2, K) and np.array_equal(L2, L) and got == tracked and got_lags == lags
    if replica:  # the replica's columns are accepted only for the loop whose controller holds them
        with pytest.raises(MessageError, match="gains_layout_mismatch"):
            gains_from_msg(msg, INPUT_NAMES, STATE_NAMES)


def _assert_gains_refused(tracked, inputs=INPUT_NAMES, states=STATE_NAMES, int_tracked=None):
    int_tracked = tracked if int_tracked is None else int_tracked
    K, L = np.zeros((4, 11 + len(int_tracked))), np.zeros((4, len(tracked)))
    msg = _gains_msg(K, L, list(inputs), list(states), int_tracked, tracked)
    with pytest.raises(MessageError, match="gains_layout_mismatch"):
        gains_from_msg(msg, INPUT_NAMES, STATE_NAMES)


# Each mismatch alone, so no other mismatch can hide a missing check.
@given(names_list, st.permutations(INPUT_NAMES).filter(lambda v: list(v) != list(INPUT_NAMES)))
def test_gains_refused_on_other_input_rows(tracked, inputs):
    _assert_gains_refused(tracked, inputs=inputs)


@given(names_list, st.permutations(STATE_NAMES).filter(lambda v: list(v) != list(STATE_NAMES)))
def test_gains_refused_on_other_state_columns(tracked, states):
    _assert_gains_refused(tracked, states=states)


@given(names_list, names_list.filter(lambda v: len(v) > 0))
def test_gains_refused_when_integrals_and_references_differ(tracked, int_tracked):
    if int_tracked != tracked:
        _assert_gains_refused(tracked, int_tracked=int_tracked)


def test_gains_refused_on_other_kinds_or_ranks():
    msg = F.gains(np.zeros((4, 12)), np.zeros((4, 1)), INPUT_NAMES, [*STATE_NAMES, "int_u"], ["u"])
    for labels in (["output:lon,lat,col,ped", msg.layout.dim[1].label], [msg.layout.dim[0].label, "gains:u"]):
        bad = F.float_array(np.zeros((4, 13)), labels)
        with pytest.raises(MessageError, match="gains_layout_mismatch"):
            gains_from_msg(bad, INPUT_NAMES, STATE_NAMES)
    with pytest.raises(MessageError, match="gains_layout_mismatch"):
        gains_from_msg(F.float_array(np.zeros(52), [msg.layout.dim[0].label]), INPUT_NAMES, STATE_NAMES)


@given(names_list, st.integers(0, 3), st.integers(0, 30), non_finite)
def test_gains_with_any_non_finite_entry_are_refused(tracked, row, col, bad):
    p = len(tracked)
    G = np.zeros((4, 11 + 2 * p))
    G[row, col % G.shape[1]] = bad
    msg = _gains_msg(G[:, : 11 + p], G[:, 11 + p :], INPUT_NAMES, STATE_NAMES, tracked, tracked)
    with pytest.raises(MessageError, match="gains_non_finite"):
        gains_from_msg(msg, INPUT_NAMES, STATE_NAMES)


ODOM_FIELDS = [
    ("pose.pose.orientation", "x"),
    ("pose.pose.orientation", "y"),
    ("pose.pose.orientation", "z"),
    ("pose.pose.orientation", "w"),
    ("twist.twist.linear", "x"),
    ("twist.twist.linear", "y"),
    ("twist.twist.linear", "z"),
    ("twist.twist.angular", "x"),
    ("twist.twist.angular", "y"),
    ("twist.twist.angular", "z"),
]


@given(st.sampled_from(ODOM_FIELDS), non_finite)
def test_odometry_with_any_non_finite_field_is_refused(field, bad):
    msg = F.odometry(np.zeros(11), 0)
    path, attr = field
    obj = msg
    for part in path.split("."):
        obj = getattr(obj, part)
    setattr(obj, attr, bad)
    with pytest.raises(MessageError, match="odom_non_finite"):
        odometry_to_state(msg)


@given(st.sampled_from(["x", "y"]), non_finite)
def test_flapping_with_any_non_finite_entry_is_refused(attr, bad):
    msg = F.flapping(np.zeros(2), 0)
    setattr(msg.vector, attr, bad)
    with pytest.raises(MessageError, match="flapping_non_finite"):
        flapping_to_ab(msg)
