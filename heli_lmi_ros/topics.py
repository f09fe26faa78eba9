"""The topic table: names, stock Jazzy types and QoS, shared by the nodes, the embedded run and recording.

QoS choices:

* state (``/heli/odom``, ``/heli/flapping``): best effort, depth 5; only the newest sample
  matters and a best-effort subscription also matches reliable publishers (``ros2 bag play``).
* ``/heli/cmd`` and ``/heli/reference``: reliable, depth 10: every value arrives (the callbacks
  only store it, so the newest wins at once) and a recorder loses none, which replay needs.
* ``/heli/setpoint``: reliable, depth 10: user commands must not be lost.
* ``/heli/gains``: reliable, transient local, depth 1: latched, so a controller started late
  (or ``ros2 bag play`` of a recording) still gets the gains.
* ``/diagnostics``: reliable, depth 10 (the diagnostic_aggregator convention).
* ``/clock``: best effort, depth 1, as rclpy's time source subscribes.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TopicSpec:
    """One topic: name, message type (``pkg/msg/Type``) and QoS."""

    name: str
    msgtype: str
    reliable: bool
    depth: int
    transient_local: bool = False


ODOM = TopicSpec("/heli/odom", "nav_msgs/msg/Odometry", reliable=False, depth=5)
FLAPPING = TopicSpec("/heli/flapping", "geometry_msgs/msg/Vector3Stamped", reliable=False, depth=5)
SETPOINT = TopicSpec("/heli/setpoint", "std_msgs/msg/Float64MultiArray", reliable=True, depth=10)
REFERENCE = TopicSpec("/heli/reference", "std_msgs/msg/Float64MultiArray", reliable=True, depth=10)
GAINS = TopicSpec("/heli/gains", "std_msgs/msg/Float64MultiArray", reliable=True, depth=1, transient_local=True)
CMD = TopicSpec("/heli/cmd", "std_msgs/msg/Float64MultiArray", reliable=True, depth=10)
DIAGNOSTICS = TopicSpec("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", reliable=True, depth=10)
CLOCK = TopicSpec("/clock", "rosgraph_msgs/msg/Clock", reliable=False, depth=1)

#: History depth of the recorder's subscriptions: deep enough that a slow write loses nothing.
RECORD_DEPTH = 1000

#: Topics of a closed-loop run, in recording order.
RUN_TOPICS: tuple[TopicSpec, ...] = (GAINS, SETPOINT, REFERENCE, ODOM, FLAPPING, CMD, DIAGNOSTICS)
BY_NAME: dict[str, TopicSpec] = {t.name: t for t in (*RUN_TOPICS, CLOCK)}

# Frames of /heli/odom: the model's aerospace axes, named by the REP-103 suffix convention.
WORLD_FRAME = "odom_ned"
BODY_FRAME = "base_link_frd"
