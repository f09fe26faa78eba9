"""The topic table: names, stock Jazzy types and QoS, shared by the nodes, the embedded run and recording.

Names are relative to the vehicle's namespace (default :data:`DEFAULT_NAMESPACE` ``heli``, so
``odom`` is ``/heli/odom``); ``/diagnostics`` and ``/clock`` are global by ROS convention.
``TopicSpec.name`` is the name in the default namespace (the embedded run and bags use it);
:meth:`TopicSpec.name_in` gives the same topic of another vehicle.

QoS choices:

* state (``odom``, ``flapping``): best effort, depth 5; only the newest sample
  matters and a best-effort subscription also matches reliable publishers (``ros2 bag play``).
* ``cmd`` and ``reference``: reliable, depth 10: every value arrives (the callbacks
  only store it, so the newest wins at once) and a recorder loses none, which replay needs.
* ``setpoint``: reliable, depth 10: user commands must not be lost.
* ``gains``: reliable, transient local, depth 1: latched, so a controller started late
  (or ``ros2 bag play`` of a recording) still gets the gains.
* ``/diagnostics``: reliable, depth 10 (the diagnostic_aggregator convention).
* ``/clock``: best effort, depth 1, as rclpy's time source subscribes.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Namespace of a vehicle when none is given (launch ``namespace`` argument, ``__ns`` remapping).
DEFAULT_NAMESPACE = "heli"


def qualify(relative: str, namespace: str) -> str:
    """Fully qualified name of a relative topic in ``namespace`` ("odom", "heli2" -> "/heli2/odom").

    ``namespace`` may be given with or without the leading slash, as rclpy's ``get_namespace()``
    returns it ("/" for the root).
    """
    ns = namespace.strip("/")
    return f"/{ns}/{relative}" if ns else f"/{relative}"


@dataclass(frozen=True)
class TopicSpec:
    """One topic: relative name (``/``-prefixed when global), message type (``pkg/msg/Type``) and QoS."""

    relative: str
    msgtype: str
    reliable: bool
    depth: int
    transient_local: bool = False

    @property
    def is_global(self) -> bool:
        """Whether the name is absolute (``/diagnostics``), not in the vehicle's namespace."""
        return self.relative.startswith("/")

    @property
    def name(self) -> str:
        """Fully qualified name in the default namespace, e.g. ``/heli/odom``."""
        return self.name_in(DEFAULT_NAMESPACE)

    def name_in(self, namespace: str) -> str:
        """Fully qualified name in ``namespace`` (global topics are unchanged)."""
        return self.relative if self.is_global else qualify(self.relative, namespace)


ODOM = TopicSpec("odom", "nav_msgs/msg/Odometry", reliable=False, depth=5)
FLAPPING = TopicSpec("flapping", "geometry_msgs/msg/Vector3Stamped", reliable=False, depth=5)
SETPOINT = TopicSpec("setpoint", "std_msgs/msg/Float64MultiArray", reliable=True, depth=10)
REFERENCE = TopicSpec("reference", "std_msgs/msg/Float64MultiArray", reliable=True, depth=10)
GAINS = TopicSpec("gains", "std_msgs/msg/Float64MultiArray", reliable=True, depth=1, transient_local=True)
CMD = TopicSpec("cmd", "std_msgs/msg/Float64MultiArray", reliable=True, depth=10)
DIAGNOSTICS = TopicSpec("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", reliable=True, depth=10)
CLOCK = TopicSpec("/clock", "rosgraph_msgs/msg/Clock", reliable=False, depth=1)

#: History depth of the recorder's subscriptions: deep enough that a slow write loses nothing.
RECORD_DEPTH = 1000

#: Topics of a closed-loop run, in recording order.
RUN_TOPICS: tuple[TopicSpec, ...] = (GAINS, SETPOINT, REFERENCE, ODOM, FLAPPING, CMD, DIAGNOSTICS)

# Frames of the odometry the plant publishes and the embedded run records: the model's aerospace
# axes, named by the REP-103 suffix convention (the message codec reads REP-103 ENU/FLU frames too).
WORLD_FRAME = "odom_ned"
BODY_FRAME = "base_link_frd"
