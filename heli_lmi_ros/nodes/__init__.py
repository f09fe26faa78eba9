"""The ROS 2 nodes; with launch/, the only code that imports rclpy."""
