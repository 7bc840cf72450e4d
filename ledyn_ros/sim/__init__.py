"""The simulated arm, without ROS: a MuJoCo model built from the URDF export, payloads, the PD law.

MuJoCo computes the arm's motion on its own (its own recursive algorithms on the URDF's inertial
parameters), so a run against the node is a test of the node by an independent library.

    from ledyn_ros.sim import build_sim_model, SimArm
    sm = build_sim_model("puma560", timestep=1e-3, integrator="rk4")
    arm = SimArm(sm, kp=100.0, kd=20.0)

``trajectory`` holds the smooth reference trajectories (pure numpy) the trajectory publisher sends.
MuJoCo is the ``sim`` extra (``pip install .[sim]``): the names below load it on first use, so
``ledyn_ros.sim.trajectory`` (the trajectory publisher's, pure numpy) imports without it.
"""
from __future__ import annotations

import importlib

_WHERE = {"INTEGRATORS": "mjmodel", "SimModel": "mjmodel", "build_sim_model": "mjmodel", "mujoco_urdf": "mjmodel",
          "payload_from_values": "mjmodel", "SimArm": "arm", "CommandRejected": "arm",
          "SinusoidTrajectory": "trajectory", "default_home": "trajectory"}

__all__ = list(_WHERE)


def __getattr__(name):
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
