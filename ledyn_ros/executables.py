"""Every executable of ledyn_ros, in one table: ``ros2 run ledyn_ros <name>``, the console script of
the same name (``setup.py`` reads this table), and what the drivers in ``ledyn_ros.experiments``
start as child processes (:func:`ledyn_ros.experiments.supervisor.command`).

Plain data, no imports: ``setup.py`` loads this file by path, before the package is installed.
"""

EXECUTABLES = {
    "inverse_dynamics": "ledyn_ros.ros.inverse_dynamics_node:main",
    "sim_arm": "ledyn_ros.ros.sim_arm_node:main",
    "trajectory_publisher": "ledyn_ros.ros.trajectory_publisher:main",
    "paper_sweep": "ledyn_ros.experiments.paper_sweep:main",
    "closed_loop": "ledyn_ros.experiments.closed_loop:main",
    "recorder": "ledyn_ros.ros.recorder_node:main",
    "replay": "ledyn_ros.ros.replay:main",
    "ledyn_tables": "ledyn_ros.analysis.cli:main",
    "ledyn_paper_tables": "ledyn_ros.analysis.paper_cli:main",
    "ledyn_urdf": "ledyn_ros.dynamics.urdf_export:main",
    "ledyn_bag_repair": "ledyn_ros.bags.repair:main",
    "ledyn_demo": "ledyn_ros.experiments.demo:main",
    "ledyn_live": "ledyn_ros.experiments.live:main",
    "payload_estimator": "ledyn_ros.ros.payload_estimator_node:main",
    "ledyn_identify": "ledyn_ros.identify.cli:main",
}
