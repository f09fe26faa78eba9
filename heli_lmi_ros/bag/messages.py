"""numpy <-> stock ROS 2 messages, for rosbags' message classes and rclpy's alike.

A :class:`MsgFactory` hides the two differences between them: where the classes come from
and how a ``float64[]`` sequence is built (numpy for rosbags, ``array.array`` for rclpy).
Everything else is written once.

Odometry and flapping are accepted in either axis convention, told apart by the frame ids
(:func:`~heli_lmi_ros.core.frames.world_convention`, :func:`~heli_lmi_ros.core.frames.body_convention`)
and converted exactly to the model's NED/FRD.

Float64MultiArray topics carry a self-describing layout: one dimension per axis whose label
is ``<kind>:<comma-separated names>``, for example ``reference:u,v,w,psi``.  A message with
an empty layout is accepted by size (``ros2 topic pub`` users); a labelled one must match.
"""

from __future__ import annotations

import array
import functools
import importlib
import math
import re
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_typestore

from heli_lmi_ros.core.frames import (
    FRAMES,
    body_convention,
    convert_attitude,
    convert_body,
    euler_to_quaternion,
    quaternion_to_euler,
    world_convention,
)
from heli_lmi_ros.model.hover import STATE_NAMES

_IDX = {name: k for k, name in enumerate(STATE_NAMES)}
# Index arrays of the Odometry fields in the state, made once (the decoder runs at the control rate).
_LIN = np.array([_IDX["u"], _IDX["v"], _IDX["w"]])
_ANG = np.array([_IDX["p"], _IDX["q"], _IDX["r"]])
_ATT = np.array([_IDX["phi"], _IDX["theta"], _IDX["psi"]])
_ODOM_FIELDS = np.concatenate([_LIN, _ANG, _ATT])  # an Odometry's nine entries, set in one assignment


def measured_state(x: np.ndarray, attitude: Sequence[float] | None = None) -> np.ndarray:
    """Return the state as a controller sees it after an Odometry round trip (a = b = 0), without messages.

    ``attitude``: the quaternion (x, y, z, w) the Odometry carries (:meth:`MsgFactory.odometry`); None: the
    one of the Euler angles of ``x``.
    """
    out = np.zeros_like(x)
    body = np.concatenate([_LIN, _ANG])
    out[body] = x[body]
    q = euler_to_quaternion(x[_IDX["phi"]], x[_IDX["theta"]], x[_IDX["psi"]]) if attitude is None else attitude
    out[_ATT] = quaternion_to_euler(*q)
    return out


@functools.cache
def jazzy_typestore() -> Any:
    """Return rosbags' ROS2_JAZZY typestore, made once, on first use (the rclpy nodes but one never need it)."""
    return get_typestore(Stores.ROS2_JAZZY)


class MessageError(ValueError):
    """A message is malformed; the text is the reason it was dropped."""


class MsgFactory:
    """Builds messages of one library.

    Parameters
    ----------
    get_class : callable
        ``"pkg/msg/Type" -> class``.
    make_array : callable
        ``ndarray -> value`` of a ``float64[]`` field.
    byte_level : bool
        DiagnosticStatus.level is ``bytes`` (rclpy) rather than ``int`` (rosbags).
    """

    def __init__(
        self, get_class: Callable[[str], type], make_array: Callable[[np.ndarray], Any], byte_level: bool
    ) -> None:
        self._get = get_class
        self._array = make_array
        self._byte_level = byte_level
        self._cache: dict[str, type] = {}

    @classmethod
    def rosbags(cls) -> MsgFactory:
        """Make a factory of rosbags' ROS2_JAZZY typestore classes."""
        store = jazzy_typestore()
        return cls(lambda name: store.types[name], lambda a: np.asarray(a, dtype=np.float64), byte_level=False)

    @classmethod
    def rclpy(cls) -> MsgFactory:
        """Make a factory of the rclpy (rosidl_generator_py) classes."""

        def get(name: str) -> type:
            pkg, _, typ = name.split("/")
            return getattr(importlib.import_module(f"{pkg}.msg"), typ)

        def make(a: np.ndarray) -> array.array:
            out = array.array("d")
            out.frombytes(np.ascontiguousarray(a, dtype=np.float64).tobytes())
            return out

        return cls(get, make, byte_level=True)

    def cls(self, name: str) -> type:
        """Return the message class of ``name`` (``pkg/msg/Type``), cached."""
        if name not in self._cache:
            self._cache[name] = self._get(name)
        return self._cache[name]

    # -- building blocks ------------------------------------------------------------------
    def time(self, t_ns: int) -> Any:
        """Build a builtin_interfaces Time of ``t_ns`` nanoseconds."""
        return self.cls("builtin_interfaces/msg/Time")(
            sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000)
        )

    def header(self, t_ns: int, frame_id: str) -> Any:
        """Build a std_msgs Header stamped ``t_ns`` nanoseconds in ``frame_id``."""
        return self.cls("std_msgs/msg/Header")(stamp=self.time(t_ns), frame_id=frame_id)

    def vector3(self, v: Sequence[float]) -> Any:
        """Build a geometry_msgs Vector3 from the three components of ``v``."""
        return self.cls("geometry_msgs/msg/Vector3")(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    # -- topics ---------------------------------------------------------------------------
    def odometry(
        self,
        x: np.ndarray,
        t_ns: int,
        position: np.ndarray | None = None,
        convention: str = "ned",
        attitude: Sequence[float] | None = None,
    ) -> Any:
        """Odometry from the model state (n,) and the NED position (3,), m.

        ``convention`` ``"ned"``: frames ``odom_ned``/``base_link_frd``, body (FRD) twist, NED attitude
        (ZYX Euler psi, theta, phi); ``"enu"``: ``odom``/``base_link``, the same physical state in
        REP-103 ENU/FLU axes.  ``attitude``: the body -> NED quaternion (x, y, z, w) itself (a nonlinear
        plant's); None: the one of the Euler angles of ``x``.
        """
        enu = convention == "enu"
        q = euler_to_quaternion(x[_IDX["phi"]], x[_IDX["theta"]], x[_IDX["psi"]]) if attitude is None else attitude
        qx, qy, qz, qw = convert_attitude(q, enu, enu)
        pos = np.zeros(3) if position is None else position
        if enu:
            pos = np.array([pos[1], pos[0], -pos[2]])  # (N, E, D) -> (E, N, U)
        c = self.cls
        pose = c("geometry_msgs/msg/Pose")(
            position=c("geometry_msgs/msg/Point")(x=float(pos[0]), y=float(pos[1]), z=float(pos[2])),
            orientation=c("geometry_msgs/msg/Quaternion")(x=float(qx), y=float(qy), z=float(qz), w=float(qw)),
        )
        twist = c("geometry_msgs/msg/Twist")(
            linear=self.vector3(convert_body(x[_LIN], enu)),
            angular=self.vector3(convert_body(x[_ANG], enu)),
        )
        zeros36 = np.zeros(36)
        world, body = FRAMES[convention]
        return c("nav_msgs/msg/Odometry")(
            header=self.header(t_ns, world),
            child_frame_id=body,
            pose=c("geometry_msgs/msg/PoseWithCovariance")(pose=pose, covariance=zeros36),
            twist=c("geometry_msgs/msg/TwistWithCovariance")(twist=twist, covariance=zeros36.copy()),
        )

    def flapping(self, ab: np.ndarray, t_ns: int, convention: str = "ned") -> Any:
        """Vector3Stamped with x = a (longitudinal), y = b (lateral), rad, in the body frame of ``convention``.

        a and b are the rotor tip-path-plane tilts about the body y and x axes, signed like the
        angular velocity q and p: in a FLU frame a changes sign, b does not (see :func:`flapping_to_ab`).
        """
        flu = convention == "enu"
        a, b = (-ab[0], ab[1]) if flu else (ab[0], ab[1])
        return self.cls("geometry_msgs/msg/Vector3Stamped")(
            header=self.header(t_ns, FRAMES[convention][1]), vector=self.vector3([a, b, 0.0])
        )

    def float_array(self, values: np.ndarray, labels: Sequence[str]) -> Any:
        """Float64MultiArray with one layout dimension per axis of ``values``, labelled as given."""
        values = np.asarray(values, dtype=np.float64)
        c = self.cls
        dims, stride = [], values.size
        for label, size in zip(labels, values.shape, strict=False):
            dims.append(c("std_msgs/msg/MultiArrayDimension")(label=label, size=int(size), stride=int(stride)))
            stride //= max(size, 1)
        layout = c("std_msgs/msg/MultiArrayLayout")(dim=dims, data_offset=0)
        return c("std_msgs/msg/Float64MultiArray")(layout=layout, data=self._array(values.ravel()))

    def vector_msg(self, values: np.ndarray, kind: str, names: Sequence[str]) -> Any:
        """1-D labelled array ``kind:name1,name2,...``."""
        return self.float_array(values, [f"{kind}:{','.join(names)}"])

    def set_data(self, msg: Any, values: np.ndarray) -> Any:
        """Replace the data of a Float64MultiArray built here (its layout kept); returns ``msg``.

        Cheaper than a new message at the control rate; the publisher serialises at publish time.
        """
        msg.data = self._array(np.ravel(values))
        return msg

    def gains(
        self,
        K: np.ndarray,
        L: np.ndarray,
        input_names: Sequence[str],
        state_names: Sequence[str],
        tracked: Sequence[str],
        lags: Sequence[int] = (0,),
    ) -> Any:
        """[K L] as a 2-D array: rows ``input:...``, columns ``gain:<x_a names>,<reference columns>``.

        The reference columns are :func:`reference_columns` of ``tracked`` and the feedforward ``lags``.
        """
        cols = [*state_names, *reference_columns(tracked, lags)]
        return self.float_array(np.hstack([K, L]), [f"input:{','.join(input_names)}", f"gain:{','.join(cols)}"])

    def diagnostics(self, t_ns: int, statuses: Sequence[tuple[int, str, str, dict[str, Any]]]) -> Any:
        """Build a DiagnosticArray from ``(level, name, message, values)`` tuples."""
        c = self.cls
        items = []
        for level, name, message, values in statuses:
            kv = [c("diagnostic_msgs/msg/KeyValue")(key=str(k), value=str(v)) for k, v in values.items()]
            items.append(
                c("diagnostic_msgs/msg/DiagnosticStatus")(
                    level=bytes([level]) if self._byte_level else level,
                    name=name,
                    message=message,
                    hardware_id="heli_lmi_ros",
                    values=kv,
                )
            )
        return c("diagnostic_msgs/msg/DiagnosticArray")(header=self.header(t_ns, ""), status=items)

    def clock(self, t_ns: int) -> Any:
        """Build a rosgraph_msgs Clock at ``t_ns`` nanoseconds."""
        return self.cls("rosgraph_msgs/msg/Clock")(clock=self.time(t_ns))


# -- decoding (works on either library's objects) ---------------------------------------------
def stamp_ns(header: Any) -> int:
    """Header stamp in ns."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _finite(values: Sequence[float], what: str) -> None:
    if not all(map(math.isfinite, values)):  # map, not a generator: no Python frame per value
        raise MessageError(f"{what}_non_finite")


@functools.lru_cache(maxsize=64)
def _odometry_frames(frame_id: str, child_frame_id: str) -> tuple[bool, bool] | None:
    """(world ENU, body FLU) of an Odometry's frame ids, None if either is unknown.

    Cached (bounded): a vehicle's frame ids never change, and the suffix rules ran twice per message.
    """
    world, body = world_convention(frame_id), body_convention(child_frame_id)
    return None if world is None or body is None else (world == "enu", body == "flu")


def _odometry_state(
    frame_id: str, child_frame_id: str, quat: tuple[float, ...], v: tuple[float, ...], w: tuple[float, ...]
) -> np.ndarray:
    """Return the state of :func:`odometry_to_state` from an Odometry's frame ids, orientation and twist."""
    frames = _odometry_frames(frame_id, child_frame_id)
    if frames is None:
        raise MessageError("odom_unknown_frame")
    enu, flu = frames
    _finite((*quat, *v, *w), "odom")
    qx, qy, qz, qw = quat
    norm = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if abs(norm - 1.0) > 1e-3:
        raise MessageError("odom_quaternion_not_unit")
    x = np.zeros(len(STATE_NAMES))
    x[_ODOM_FIELDS] = (
        *convert_body(v, flu),
        *convert_body(w, flu),
        *quaternion_to_euler(*convert_attitude(quat, enu, flu)),
    )
    return x


def odometry_to_state(msg: Any) -> tuple[np.ndarray, int]:
    """Model (NED/FRD) state (n,) with a = b = 0, and the stamp in ns; raises MessageError if malformed.

    The world frame (``header.frame_id``) and the body frame (``child_frame_id``, in which the twist
    is expressed) may each be aerospace (NED, FRD) or REP-103 (ENU, FLU), by the rules of
    :func:`world_convention` and :func:`body_convention`; any other frame id is refused
    (``odom_unknown_frame``).
    """
    q = msg.pose.pose.orientation
    twist = msg.twist.twist
    lin, ang = twist.linear, twist.angular
    x = _odometry_state(
        str(msg.header.frame_id),
        str(msg.child_frame_id),
        (q.x, q.y, q.z, q.w),
        (lin.x, lin.y, lin.z),
        (ang.x, ang.y, ang.z),
    )
    return x, stamp_ns(msg.header)


def odometry_from_cdr(data: bytes) -> Any:
    """Return the Odometry of CDR bytes, as a raw subscription hands them over (rosbags, typestore ROS2_JAZZY).

    rosbags builds the message as plain Python objects in about 13 µs, where rclpy's ``deserialize_message``
    builds its eleven message objects and two covariance arrays in 66 µs (warm, on the benchmark machine) for
    the ten numbers :func:`odometry_to_state` reads.  Bytes that are no Odometry are ``odom_malformed``.
    """
    try:
        return jazzy_typestore().deserialize_cdr(data, "nav_msgs/msg/Odometry")
    except SerdeError as exc:
        raise MessageError("odom_malformed") from exc


def flapping_to_ab(msg: Any) -> tuple[np.ndarray, int]:
    """Model (FRD) flapping (a, b) in rad and the stamp in ns.

    ``header.frame_id`` names the body frame (:func:`body_convention`); in a FLU frame x = a is
    the tilt about the FLU y axis (= -a of FRD, as q_FLU = -q_FRD) and y = b is unchanged.
    Another frame id is refused (``flapping_unknown_frame``).
    """
    body = body_convention(str(msg.header.frame_id))
    if body is None:
        raise MessageError("flapping_unknown_frame")
    v = msg.vector
    _finite([v.x, v.y], "flapping")
    a = -v.x if body == "flu" else v.x
    return np.array([a, v.y]), stamp_ns(msg.header)


def _labels(msg: Any) -> list[tuple[str, list[str], int]]:
    out = []
    for d in msg.layout.dim:
        kind, _, names = str(d.label).partition(":")
        out.append((kind, names.split(",") if names else [], int(d.size)))
    return out


def vector_from_msg(msg: Any, kind: str, names: Sequence[str]) -> np.ndarray:
    """Values (len(names),) of a 1-D labelled array; raises MessageError on any mismatch."""
    data = np.asarray(msg.data, dtype=np.float64)
    dims = _labels(msg)
    if dims:
        if len(dims) != 1 or dims[0][0] != kind or (dims[0][1] and dims[0][1] != list(names)):
            raise MessageError(f"{kind}_layout_mismatch")
    if data.shape != (len(names),):
        raise MessageError(f"{kind}_wrong_size")
    _finite(data.tolist(), kind)
    return data


def reference_columns(tracked: Sequence[str], lags: Sequence[int] = (0,)) -> list[str]:
    """Column labels of L: ``ref_<t>`` for ``r_k``, then ``ref_<t>_k-<lag>`` per older tap (lag in periods)."""
    return [f"ref_{t}" if lag == 0 else f"ref_{t}_k-{lag}" for lag in lags for t in tracked]


_TAP = re.compile(r"ref_(.+)_k-([1-9][0-9]*)")


def gains_from_msg(
    msg: Any, input_names: Sequence[str], state_names: Sequence[str], replica_names: Sequence[str] = ()
) -> tuple[np.ndarray, np.ndarray, list[str], tuple[int, ...]]:
    """(K, L, tracked, lags) from a gains message; tracked states and lags come from the reference labels.

    The state columns are ``state_names`` then, for gains of a sampled design of this loop, the actuator
    states ``replica_names`` (:attr:`heli_lmi_ros.runtime.controller.Controller.replica_names`), then the integrals,
    then :func:`reference_columns`.
    """
    dims = _labels(msg)
    if len(dims) != 2 or dims[0][0] != "input" or dims[1][0] != "gain":
        raise MessageError("gains_layout_mismatch")
    (_, rows, m), (_, cols, ncol) = dims
    if rows != list(input_names) or len(cols) != ncol:
        raise MessageError("gains_layout_mismatch")
    tracked = [c[4:] for c in cols if c.startswith("ref_") and not _TAP.fullmatch(c)]
    lags = (0, *dict.fromkeys(int(t[2]) for c in cols if (t := _TAP.fullmatch(c))))
    tail = [*(f"int_{t}" for t in tracked), *reference_columns(tracked, lags)]
    if cols not in ([*state_names, *tail], [*state_names, *replica_names, *tail]):
        raise MessageError("gains_layout_mismatch")
    data = np.asarray(msg.data, dtype=np.float64)
    if data.size != m * ncol:
        raise MessageError("gains_wrong_size")
    _finite(data.tolist(), "gains")
    G = data.reshape(m, ncol)
    nr = len(tracked) * len(lags)
    return G[:, : ncol - nr], G[:, ncol - nr :], tracked, lags
