"""ROS messages without ROS, rosbag2 MCAP recording and replay."""
