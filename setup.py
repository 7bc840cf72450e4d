"""ament_python packaging for ledyn_ros (colcon build, or pip install)."""
import runpy
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "ledyn_ros"

# The one table of executables (``ros2 run ledyn_ros <name>`` and the console script of the same name),
# read by path: the package is not importable before it is installed.
EXECUTABLES = runpy.run_path(str(Path(__file__).resolve().parent / PACKAGE / "executables.py"))["EXECUTABLES"]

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
