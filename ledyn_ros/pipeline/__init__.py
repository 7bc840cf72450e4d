"""The node's rules on plain values, ROS-free: one pipeline under the node (``ledyn_ros.ros``) and
the offline analysis (``ledyn_ros.analysis``). Nothing here imports rclpy or message types."""
