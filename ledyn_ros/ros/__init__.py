"""The ROS 2 layer: the only part of ledyn_ros that imports rclpy or message types.

- ``inverse_dynamics_node``: the node (``ros2 run ledyn_ros inverse_dynamics``), a thin adapter
  over :func:`ledyn_ros.dynamics.split_torques`.
- ``conversions``: messages <-> numpy, and the checks that reject bad messages (with a reason).
- ``qos``: the QoS profile of every topic, in one place.
"""
