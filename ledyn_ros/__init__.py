"""ledyn_ros: split inverse dynamics after Zomaya & Morris (1988), for ROS 2 Jazzy.

Layers (arrows point one way: everything uses ``dynamics``, ``dynamics`` uses nothing here):

- ``ledyn_ros.dynamics``  numpy only: models, the report's Lagrange-Euler terms, Newton-Euler, payloads
- ``ledyn_ros.bags``      the bag format: reader, topics, message definitions, stamps (no rclpy)
- ``ledyn_ros.analysis``  the report's error metric and tables, bag analysis, figures
- ``ledyn_ros.ros``       the executables' nodes: with ``experiments``, the only places that import rclpy
- ``ledyn_ros.experiments`` the drivers (demo, paper sweep, closed loop) and the one process supervisor
- ``ledyn_ros.viz``       the only place that imports rerun
"""

__version__ = "0.1.0"
