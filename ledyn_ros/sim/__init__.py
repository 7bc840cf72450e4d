"""The simulated arm, without ROS: a MuJoCo model built from the URDF export, payloads, the PD law.

MuJoCo computes the arm's motion on its own (its own recursive algorithms on the URDF's inertial
parameters), so a run against the node is a test of the node by an independent library.

    from ledyn_ros.sim import build_sim_model, SimArm
    sm = build_sim_model("puma560", timestep=1e-3, integrator="rk4")
    arm = SimArm(sm, kp=100.0, kd=20.0)

``trajectory`` holds the smooth reference trajectories (pure numpy) the trajectory publisher sends.
"""
from .mjmodel import (INTEGRATORS, SimModel, build_sim_model, mujoco_urdf, payload_from_values)
from .arm import SimArm, CommandRejected
from .trajectory import SinusoidTrajectory, default_home

__all__ = ["INTEGRATORS", "SimModel", "build_sim_model", "mujoco_urdf", "payload_from_values",
           "SimArm", "CommandRejected", "SinusoidTrajectory", "default_home"]
