"""The MuJoCo sim arm given a truth model: its inertials and the joint friction of its URDF
<dynamics> (MuJoCo's damping and frictionloss), simulated by MuJoCo's own algorithms."""
from __future__ import annotations

import warnings

import mujoco
import numpy as np

from urdf_reference import description
from ledyn_ros.dynamics import inverse_dynamics, load_model
from ledyn_ros.identify.simulate import perturbed
from ledyn_ros.sim import build_sim_model


def truth():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_model(perturbed(description("ur_description/urdf/ur5_robot.urdf"), 0.3, seed=2), tip="tool0")


def test_friction_of_the_model_goes_into_mujoco_and_can_be_overridden():
    m = truth()
    sm = build_sim_model(m)
    dof = sm.dof_adr
    assert np.allclose(sm.mj.dof_damping[dof], [j.damping for j in m.joints])
    assert np.allclose(sm.mj.dof_frictionloss[dof], [j.friction for j in m.joints])
    assert all(j.damping > 0 and j.friction > 0 for j in m.joints)
    off = build_sim_model(m, damping=0.0, frictionloss=0.0)
    assert not np.any(off.mj.dof_damping) and not np.any(off.mj.dof_frictionloss)
    assert not np.any(build_sim_model("puma560").mj.dof_damping)         # a model without friction


def test_mujoco_inverse_dynamics_of_the_truth_is_ours_plus_viscous_friction():
    """MuJoCo's inverse dynamics (its passive damping included) equals the core's eq. (2) plus
    f_v·q̇ of the truth: the sim runs on the truth's inertials and friction."""
    m = truth()
    sm = build_sim_model(m, frictionloss=0.0)
    data = mujoco.MjData(sm.mj)
    rng = np.random.default_rng(4)
    for _ in range(5):
        q, qd, qdd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6), rng.uniform(-2, 2, 6)
        data.qpos[sm.qpos_adr], data.qvel[sm.dof_adr], data.qacc[sm.dof_adr] = q, qd, qdd
        mujoco.mj_inverse(sm.mj, data)
        ours = inverse_dynamics(m, q, qd, qdd) + np.array([j.damping for j in m.joints]) * qd
        assert np.allclose(data.qfrc_inverse[sm.dof_adr], ours, rtol=1e-8, atol=1e-8)
