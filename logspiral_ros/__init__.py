"""logspiral_ros: ROS 2 node suite and model library for a log-spiral cable-driven gripper."""
