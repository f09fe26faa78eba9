"""recorder_node: records a vehicle's topics to a rosbag2 MCAP bag through heli_lmi_ros.bag.recording.

The topics are those of the node's namespace (``/<namespace>/odom``, ...) plus the global
/diagnostics, subscribed by their relative names (so launch remappings apply) and stored under
the names they resolve to.  Subscriptions are raw (serialised CDR,
as ``ros2 bag record`` stores it) with each topic's own QoS, so ``gains`` is received even if
latched before the recorder started.  Each message is stamped with the node's clock: the
graph's clock, i.e. simulated time under ``use_sim_time``.  Works where rosbag2 is not
installed; the equivalent is ``ros2 bag record -s mcap <topics>``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from heli_lmi_ros import topics
from heli_lmi_ros.bag.recording import BagWriter
from heli_lmi_ros.nodes.common import FACTORY, HeliNode, main_for, qos

PARAMS = ("bag_path", "flush_period")


class RecorderNode(HeliNode):
    """The bag recorder of the module docstring."""

    def __init__(self) -> None:
        super().__init__("recorder_node", PARAMS, read_only=PARAMS)
        p = self.params
        path = Path(p["bag_path"] or time.strftime("heli_lmi_bag_%Y%m%d_%H%M%S", time.gmtime()))
        specs = [replace(spec, relative=self.resolve_topic_name(spec.relative)) for spec in topics.RUN_TOPICS]
        self.bag = BagWriter(path, specs, flush_period_s=p["flush_period"])
        for spec in specs:
            sub_qos = qos(spec, depth=topics.RECORD_DEPTH)
            self.create_subscription(FACTORY.cls(spec.msgtype), spec.name, self._writer(spec.name), sub_qos, raw=True)
        self.get_logger().info(f"recording {[s.name for s in specs]} to {path}")

    def _writer(self, topic: str) -> Callable[[bytes], None]:
        def write(data: bytes) -> None:
            self.bag.write_raw(topic, data, self.now_ns())

        return write

    def destroy_node(self) -> None:
        """Close the bag, log what it holds, then destroy the node."""
        self.bag.close()
        self.get_logger().info(f"bag closed: {self.bag.count} messages in {self.bag.path}")
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the recorder node; return the exit code of :func:`main_for`."""
    return main_for(RecorderNode, args)


if __name__ == "__main__":
    sys.exit(main())
