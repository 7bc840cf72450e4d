"""ament_python packaging for ledyn_ros (colcon build, or pip install)."""
import runpy
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "ledyn_ros"

# The one table of executables (``ros2 run ledyn_ros <name>`` and the console script of the same name),
# read by path: the package is not importable before it is installed.
EXECUTABLES = runpy.run_path(str(Path(__file__).resolve().parent / PACKAGE / "executables.py"))["EXECUTABLES"]

# Every third-party Python distribution the package imports at run time (test/test_dependencies.py
# checks the imports against this table) -> its rosdep key, declared in package.xml as <exec_depend>;
# None: rosdep has no key for it (pip only: `pip install` of this package, or requirements.lock).
# The ROS packages (rclpy, the message packages, ament_index_python) are package.xml's alone: they
# come from a ROS install or, in the venv, from the ros-jazzy-* wheels of requirements.lock.
RUNTIME_DEPENDENCIES = {
    "clarabel": None,                        # ledyn_identify: the physical-consistency SDP's solver
    "cvxpy": None,                           # ledyn_identify: the SDP (identify/estimate.py)
    "dask": None,                            # ledyn_tables --workers/--scheduler (analysis/fleet.py)
    "distributed": None,                     # its LocalCluster, Client; the dask scheduler/worker CLI
    "fsspec": None,                          # bags in object storage (ledyn_ros/bags/locations.py)
    "lxml": "python3-lxml",                  # URDF parsing
    "matplotlib": "python3-matplotlib",      # figures
    "mcap": None,                            # bag files
    "mujoco": "python3-mujoco-pip",          # the sim arm
    "numba": "python3-numba",                # one-state kernels in machine code (without it: Python)
    "numpy": "python3-numpy",
    "psutil": "python3-psutil",              # the demo's process supervision
    "pyarrow": None,                         # reading .rrd recordings back
    "pyyaml": "python3-yaml",                # models, metadata.yaml
    "rerun-sdk": None,                       # Rerun plots
    "rosbags": "python3-rosbags-pip",        # bag read-back, message definitions
    "scipy": "python3-scipy",                # ledyn_identify: pivoted QR, excitation optimisation
    "tqdm": "python3-tqdm",                  # progress of ledyn_tables
    "yourdfpy": "python3-yourdfpy-pip",      # URDF models
    "zstandard": None,                       # bag chunk compression
}

# Distributions no module of the package imports but a library loads by name at run time:
# distribution -> "library:key" of the registry entry that loads it (test/test_dependencies.py checks
# that the library's registry names a module of that distribution under that key).
PLUGIN_DEPENDENCIES = {
    "gcsfs": "fsspec:gs",                    # gs:// bags
    "s3fs": "fsspec:s3",                     # s3:// bags
}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(exclude=["test", "benchmarks"]),
    package_data={PACKAGE: ["data/*.csv", "data/*.yaml"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", sorted(glob("config/*.yaml") + glob("config/*.xml"))),
        (f"share/{PACKAGE}/launch", sorted(glob("launch/*.launch.py"))),
    ],
    install_requires=["setuptools", *RUNTIME_DEPENDENCIES, *PLUGIN_DEPENDENCIES],
    # ledyn_identify's own (also in RUNTIME_DEPENDENCIES, which test/test_dependencies.py checks
    # against the imports): `pip install ledyn_ros[identify]` names them
    extras_require={"identify": ["cvxpy", "clarabel", "scipy"]},
    zip_safe=False,
    maintainer="ledyn_ros developers",
    maintainer_email="ledyn@example.com",
    description="Split inverse dynamics (Lagrange-Euler, Zomaya & Morris 1988) for ROS 2 Jazzy",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={"console_scripts": [f"{name} = {target}" for name, target in EXECUTABLES.items()]},
)
