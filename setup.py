"""ament_python packaging for ledyn_ros (colcon build, or pip install)."""
import runpy
from glob import glob
from pathlib import Path

from setuptools import find_packages, setup

PACKAGE = "ledyn_ros"

# The one table of executables (``ros2 run ledyn_ros <name>`` and the console script of the same name),
# read by path: the package is not importable before it is installed.
EXECUTABLES = runpy.run_path(str(Path(__file__).resolve().parent / PACKAGE / "executables.py"))["EXECUTABLES"]

# Dependencies by use. Every third-party Python distribution a module of ledyn_ros imports, with the
# rosdep key package.xml declares for it (None: none is declared: rosdep has none, pip only);
# test/test_dependencies.py checks the imports against these tables, package.xml against their keys,
# and scripts/locks.py the two locks against both.
# The ROS packages (rclpy, the message packages, ament_index_python) are package.xml's alone: they come
# from a ROS install or, in a venv, from the ros-jazzy-* wheels of the locks.
#
# INSTALL_REQUIRES: what the node (ros/), the bag format (bags/), the core (dynamics/) and the offline
# tables (ledyn_tables, ledyn_paper_tables without --figures) need. `pip install .` installs these alone.
INSTALL_REQUIRES = {
    "lxml": "python3-lxml",                  # URDF parsing (dynamics/urdf_model.py)
    "mcap": None,                            # bag files
    "numpy": "python3-numpy",
    "psutil": "python3-psutil",              # the one process supervisor (experiments/supervisor.py)
    "pyyaml": "python3-yaml",                # models, metadata.yaml
    "rosbags": "python3-rosbags-pip",        # bag read-back, message definitions
    "setuptools": None,                      # ament_python's install (ROS's template); colcon brings it
    "tqdm": "python3-tqdm",                  # progress of ledyn_tables
    "yourdfpy": "python3-yourdfpy-pip",      # URDF models
    "zstandard": None,                       # bag chunk compression
}

# The extras: extra -> {distribution: rosdep key}. Each is imported only where EXTRA_CODE says, and only
# when its feature is asked for; without it everything else works (test/test_dependencies.py runs the
# core, the node and the tables with every extra made unimportable).
EXTRAS = {
    "jit": {"numba": "python3-numba"},                      # one-state kernels in machine code (else Python)
    "viz": {"rerun-sdk": None},                             # Rerun plots (it requires pyarrow)
    "sim": {"mujoco": "python3-mujoco-pip"},                # the sim arm, closed_loop
    "figures": {"matplotlib": "python3-matplotlib"},        # --figures of the tables
    "fleet": {                                              # many bags: workers, object storage, Parquet
        "dask": None, "distributed": None,                  # ledyn_tables --workers/--scheduler
        "fsspec": None,                                     # bags in object storage (bags/locations.py)
        "s3fs": None, "gcsfs": None,                        # s3:// and gs:// (fsspec loads them by name)
        "pyarrow": None,                                    # ledyn_tables --parquet
    },
    "identify": {"cvxpy": None, "clarabel": None, "scipy": "python3-scipy"},   # ledyn_ros/identify/
    "test": {                                               # the suite and its independent checks
        "pytest": "python3-pytest", "pytest-timeout": "python3-pytest-timeout",
        "pytest-xdist": "python3-pytest-xdist",              # make test runs the suite on 2 workers
        "pytest-rerunfailures": None, "pytest-repeat": None, "pytest-cov": "python3-pytest-cov",
        "pin": None, "example-robot-data": None,            # Pinocchio, its robots: a peer library
        "moto[server]": None, "gcp-storage-emulator": None, # S3 and GCS stand-ins on loopback
        "duckdb": None,                                     # reads the Parquet tables as a user would
        "colcon-common-extensions": "python3-colcon-common-extensions",   # test_colcon_install
        "mcap-ros2-support": None,                          # benchmarks/bench_tables.py: mcap's own decoder
    },
}

# Where each extra may be imported (paths under ledyn_ros/, a folder ends in "/"): nowhere else.
EXTRA_CODE = {
    "jit": ("dynamics/jit.py",),
    "viz": ("viz/",),
    "sim": ("sim/mjmodel.py", "sim/arm.py", "ros/sim_arm_node.py", "experiments/closed_loop.py"),
    "figures": ("analysis/figures.py", "analysis/paper.py", "analysis/paper_figures.py", "analysis/tracking.py"),
    "fleet": ("analysis/fleet.py", "analysis/parquet.py", "bags/locations.py", "identify/data.py"),
    "identify": ("identify/",),
    "test": (),
}

# Distributions no module imports but a library loads by name: distribution -> "library:key" of the
# registry entry that loads it (test/test_dependencies.py checks the library's registry).
PLUGIN_DEPENDENCIES = {
    "gcsfs": "fsspec:gs",                    # gs:// bags
    "s3fs": "fsspec:s3",                     # s3:// bags
}

# The ROS packages of package.xml in a venv (no ROS install): these wheels and what they require.
ROS_WHEELS = ("ros-jazzy-rclpy[fastrtps]", "ros-jazzy-common-interfaces")

# What `make demo` installs beside INSTALL_REQUIRES (requirements/runtime.lock is their closure).
DEMO_EXTRAS = ("jit", "viz", "sim", "figures")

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
    install_requires=sorted(INSTALL_REQUIRES),
    extras_require={extra: sorted(table) for extra, table in EXTRAS.items()},
    zip_safe=False,
    maintainer="ledyn_ros developers",
    maintainer_email="ledyn@example.com",
    description="Split inverse dynamics (Lagrange-Euler, Zomaya & Morris 1988) for ROS 2 Jazzy",
    license="Apache-2.0",
    entry_points={"console_scripts": [f"{name} = {target}" for name, target in EXECUTABLES.items()]},
)
