"""Frame geometry: ZYX Euler angles and quaternions, and the NED/FRD <-> ENU/FLU conventions (REP-103, REP-105).

The model flies NED/FRD; ROS frames may be either.  The convention of a frame is told from its id
(:func:`world_convention`, :func:`body_convention`) and converted exactly (half turns, their own inverses).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from heli_lmi_ros.topics import BODY_FRAME, WORLD_FRAME


def euler_to_quaternion(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the ZYX (yaw psi, pitch theta, roll phi) rotation, rad.

    The closed form equals ``scipy.spatial.transform.Rotation.from_euler("ZYX", [psi, theta, phi])``
    (checked in the tests) at a twentieth of its per-call cost, which dominates a 500 Hz loop.
    """
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def quaternion_to_euler(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """(phi, theta, psi) of a unit quaternion, ZYX convention, rad (inverse of :func:`euler_to_quaternion`)."""
    phi = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    psi = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return phi, theta, psi


# -- axis conventions (REP-103, REP-105) ----------------------------------------------------
#: Frame ids the plant publishes per convention: the model's NED/FRD, or REP-103's ENU/FLU.
FRAMES = {"ned": (WORLD_FRAME, BODY_FRAME), "enu": ("odom", "base_link")}
_ENU_WORLD_NAMES = ("map", "odom", "earth", "world")  # REP-105 frames: no suffix means ENU
_ENU_BODY_NAMES = ("base_link",)  # REP-105 body frame: no suffix means FLU
_S = math.sqrt(0.5)
_Q_NED_ENU = (_S, _S, 0.0, 0.0)  # pi about (x+y)/sqrt(2): (E, N, U) -> (N, E, D); its own inverse
_Q_FLU_FRD = (1.0, 0.0, 0.0, 0.0)  # pi about x: (F, L, U) -> (F, R, D); its own inverse


def _leaf(frame_id: str) -> str:
    return frame_id.rsplit("/", 1)[-1]  # a tf prefix ("heli2/odom") does not change the convention


def _convention(frame_id: str, model: str, rep103: str, rep103_names: tuple[str, ...]) -> str | None:
    """``model`` for the suffix ``_model``, ``rep103`` for ``_rep103`` or a name of ``rep103_names``, else None."""
    leaf = _leaf(frame_id)
    if leaf.endswith(f"_{model}"):
        return model
    if leaf.endswith(f"_{rep103}") or leaf in rep103_names:
        return rep103
    return None


def world_convention(frame_id: str) -> str | None:
    """``"ned"``, ``"enu"`` or None (unknown) for an Odometry ``header.frame_id``.

    Rule (on the last ``/``-separated component): suffix ``_ned`` is NED, suffix ``_enu`` or one of
    REP-105's unsuffixed ``map``, ``odom``, ``earth``, ``world`` is ENU (REP-103: no suffix = ENU).
    """
    return _convention(frame_id, "ned", "enu", _ENU_WORLD_NAMES)


def body_convention(frame_id: str) -> str | None:
    """``"frd"``, ``"flu"`` or None for a body frame id (``child_frame_id``, flapping ``frame_id``).

    Rule: suffix ``_frd`` is FRD; suffix ``_flu`` or REP-105's unsuffixed ``base_link`` is FLU.
    """
    return _convention(frame_id, "frd", "flu", _ENU_BODY_NAMES)


def _qmul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    """Hamilton product a * b of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def convert_attitude(q: Sequence[float], world_enu: bool, body_flu: bool) -> tuple[float, float, float, float]:
    """Attitude between conventions: q_NED_FRD = q_NED_ENU * q_ENU_FLU * q_FLU_FRD (either factor optional).

    Both fixed rotations are half turns, so the same call converts back (NED/FRD -> ENU/FLU).
    """
    out = (q[0], q[1], q[2], q[3])
    if world_enu:
        out = _qmul(_Q_NED_ENU, out)
    if body_flu:
        out = _qmul(out, _Q_FLU_FRD)
    return out


def convert_body(v: Sequence[float], body_flu: bool) -> tuple[float, float, float]:
    """Convert a body-axis vector (velocity, angular velocity) FLU <-> FRD: y and z change sign."""
    return (v[0], -v[1], -v[2]) if body_flu else (v[0], v[1], v[2])
