"""The payload tests' streams (``ledyn_ros.estimation.synthetic``) and the URDF arm they use:
example-robot-data's UR5 (no tests here)."""
from __future__ import annotations

import importlib.metadata
from pathlib import Path

from ledyn_ros.dynamics import load_model
from ledyn_ros.estimation.synthetic import (COM, INERTIA, T0_NS, UR5_HOME, home_of, motion,  # noqa: F401
                                            pick_and_place, stream)


def ur5():
    robots = Path(importlib.metadata.distribution("example-robot-data").locate_file(
        "cmeel.prefix/share/example-robot-data/robots"))
    return load_model((robots / "ur_description/urdf/ur5_robot.urdf").read_text())
