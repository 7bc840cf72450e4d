"""ament_python packaging for ledyn_ros (colcon build, or pip install)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "ledyn_ros"

# One table for every executable: ``ros2 run ledyn_ros <name>`` and the console script of the same name.
EXECUTABLES = {
    "inverse_dynamics": "ledyn_ros.ros.inverse_dynamics_node:main",
    "sim_arm": "ledyn_ros.ros.sim_arm_node:main",
    "trajectory_publisher": "ledyn_ros.ros.trajectory_publisher:main",
    "paper_sweep": "ledyn_ros.ros.paper_sweep:main",
    "closed_loop": "ledyn_ros.ros.closed_loop:main",
    "recorder": "ledyn_ros.ros.recorder_node:main",
    "replay": "ledyn_ros.ros.replay:main",
    "ledyn_tables": "ledyn_ros.analysis.cli:main",
    "ledyn_paper_tables": "ledyn_ros.analysis.paper_cli:main",
    "ledyn_urdf": "ledyn_ros.dynamics.urdf_export:main",
    "ledyn_demo": "ledyn_ros.demo:main",
}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "benchmarks"]),
    package_data={PACKAGE: ["data/*.csv"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml"))),
    ],
    install_requires=["setuptools", "numpy", "pyyaml"],
    # optional: one-state kernels in machine code (ledyn_ros/dynamics/jit.py); without it, Python
    extras_require={"jit": ["numba"]},
    zip_safe=False,
    maintainer="ledyn_ros developers",
    maintainer_email="ledyn@example.com",
    description="Split inverse dynamics (Lagrange-Euler, Zomaya & Morris 1988) for ROS 2 Jazzy",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={"console_scripts": [f"{name} = {target}" for name, target in EXECUTABLES.items()]},
)
