"""The ROS 2 layer: the executables' nodes (with ``ledyn_ros.experiments``, the drivers, the only
parts of ledyn_ros that import rclpy or message types).

- ``inverse_dynamics_node``: the node (``ros2 run ledyn_ros inverse_dynamics``): wiring of messages
  through the node's rules (``ledyn_ros.pipeline.session.Session``, ROS-free) to its outputs;
  ``node_config`` (parameters, model, payload), ``node_outputs`` (outputs by name, bag and Rerun
  sinks, diagnostics), ``graph`` (who may publish payload / robot_description, never waited for).
- ``conversions``: messages <-> plain values (the checks and their reasons: ``ledyn_ros.pipeline``).
- ``qos``: the QoS profile of every topic, in one place.
- ``runtime``: start-up errors, SIGINT/SIGTERM handling and executors shared by the executables.
- ``recording``: ``BagRecorder``, ROS 2 MCAP bags written with the ``mcap`` library (the format
  is ``ledyn_ros.bags``); ``recorder_node`` (``recorder``) records named topics; ``replay`` plays a
  bag's inputs back (a computed run recorded as the node would is test support: test/synthetic_run.py).
- ``sim_arm_node`` (``sim_arm``; its real-time loop in ``sim_loop``, its diagnostics in ``sim_status``),
  ``trajectory_publisher``: the MuJoCo arm and its reference.
"""
