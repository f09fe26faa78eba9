"""H-infinity LMI tracking control (K, L) of a small helicopter's linear model, with ROS 2 Jazzy nodes."""
