"""recorder_node: records the graph's topics to a rosbag2 MCAP bag through heli_lmi_ros.recording.

Subscriptions are raw (serialised CDR, as ``ros2 bag record`` stores it) with each topic's own
QoS, so /heli/gains is received even if latched before the recorder started.  Works where
rosbag2 is not installed; the equivalent is ``ros2 bag record -s mcap <topics>``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Float64MultiArray

from heli_lmi_ros import topics
from heli_lmi_ros.nodes.common import HeliNode, main_for, qos
from heli_lmi_ros.recording import BagWriter

PARAMS = ("bag_path", "flush_period")
CLASSES = {
    "nav_msgs/msg/Odometry": Odometry,
    "geometry_msgs/msg/Vector3Stamped": Vector3Stamped,
    "std_msgs/msg/Float64MultiArray": Float64MultiArray,
    "diagnostic_msgs/msg/DiagnosticArray": DiagnosticArray,
}


class RecorderNode(HeliNode):
    def __init__(self) -> None:
        super().__init__("recorder_node", PARAMS, read_only=PARAMS)
        p = self.params
        path = Path(p["bag_path"] or time.strftime("heli_lmi_bag_%Y%m%d_%H%M%S", time.gmtime()))
        self.bag = BagWriter(path, topics.RUN_TOPICS, flush_period_s=p["flush_period"])
        for spec in topics.RUN_TOPICS:
            sub_qos = qos(spec, depth=topics.RECORD_DEPTH)
            self.create_subscription(CLASSES[spec.msgtype], spec.name, self._writer(spec.name), sub_qos, raw=True)
        self.get_logger().info(f"recording {len(topics.RUN_TOPICS)} topics to {path}")

    def _writer(self, topic: str):
        def write(data: bytes) -> None:
            self.bag.write_raw(topic, data, self.now_ns())

        return write

    def destroy_node(self) -> None:
        self.bag.close()
        self.get_logger().info(f"bag closed: {self.bag.count} messages in {self.bag.path}")
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return main_for(RecorderNode, args)


if __name__ == "__main__":
    sys.exit(main())
