"""The identification regressor (ledyn_ros/identify/regressor.py): Y·π equals the core's inverse
dynamics (DH and URDF models, chains, trees, mimic joints, payloads) and Y equals Pinocchio's
``computeJointTorqueRegressor`` (an independent implementation) column for column."""
from __future__ import annotations

import warnings

import numpy as np
import pinocchio as pin
import pytest

from urdf_reference import _config, description, states
from ledyn_ros.dynamics import inverse_dynamics, load_model
from ledyn_ros.identify.regressor import (PARAMS, Regressor, body_of_params, params_of_body, pseudo_inertia_of,
                                          transform_params)
from ledyn_ros.dynamics.model import pseudo_inertia

CHAINS = {
    "ur5": ("ur_description/urdf/ur5_robot.urdf", None, "tool0"),
    "ur10": ("ur_description/urdf/ur10_robot.urdf", None, "tool0"),
    "panda": ("panda_description/urdf/panda.urdf", "panda_link0", "panda_hand"),
    "kinova": ("kinova_description/robots/kinova.urdf", None, "j2s6s200_end_effector"),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", None, None),
    "pr2_right_arm": ("pr2_description/urdf/pr2.urdf", None, "r_gripper_palm_link"),
}
TREES = {
    "panda": "panda_description/urdf/panda.urdf",             # the fingers: one mimics the other
    "pr2": "pr2_description/urdf/pr2.urdf",                   # torso, head, arms, grippers (mimic)
    "baxter": "baxter_description/urdf/baxter.urdf",
}


def load(text, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_model(text, **kw)


def mimic_of(m) -> dict:
    return {m.joints[i].name: (m.joints[mm[0]].name, mm[1], mm[2]) for i, mm in enumerate(m.mimic or ()) if mm}


def pin_regressor(text, model, q, qd, qdd):
    """Pinocchio's regressor, rows and column blocks in the order of our coordinates and bodies:
    joints not in the model are locked at the model's held positions; a mimic joint is a joint of
    Pinocchio's model driven like its master, its row folded onto the master's."""
    full = pin.buildModelFromXML(text)
    bodies = [j.name for j in model.joints]
    lock = [jid for jid in range(1, full.njoints) if full.names[jid] not in bodies]
    pm = pin.buildReducedModel(full, lock, _config(full, dict(model.locked))) if lock else full
    pm.gravity.linear = np.asarray(model.gravity, dtype=float)
    data = pm.createData()
    jid = {pm.names[j]: j for j in range(1, pm.njoints)}
    mimic = mimic_of(model)
    out = np.empty((q.shape[0], model.n, 10 * len(bodies)))
    names = model.joint_names
    for k in range(q.shape[0]):
        val = {nm: (q[k, i], qd[k, i], qdd[k, i]) for i, nm in enumerate(names)}
        for nm, (master, mult, off) in mimic.items():
            a, b, c = val[master]
            val[nm] = (mult * a + off, mult * b, mult * c)
        qp = _config(pm, {nm: v[0] for nm, v in val.items()})
        v, a = np.zeros(pm.nv), np.zeros(pm.nv)
        for nm, (_, vd, vdd) in val.items():
            v[pm.joints[jid[nm]].idx_v], a[pm.joints[jid[nm]].idx_v] = vd, vdd
        Y = pin.computeJointTorqueRegressor(pm, data, qp, v, a)
        rows = {nm: Y[pm.joints[jid[nm]].idx_v] for nm in bodies}
        for nm, (master, mult, _) in mimic.items():
            rows[master] = rows[master] + mult * rows[nm]
        cols = np.concatenate([np.arange(10 * (jid[b] - 1), 10 * jid[b]) for b in bodies])
        out[k] = np.stack([rows[nm][cols] for nm in names])
    return out


def rel(a, b):
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


@pytest.mark.parametrize("robot", sorted(CHAINS))
def test_chain_regressor_equals_pinocchio(robot):
    rel_path, root, tip = CHAINS[robot]
    text = description(rel_path)
    m = load(text, root=root, tip=tip)
    q, qd, qdd = states(m.n, 6, seed=11)
    reg = Regressor(m, friction=())
    Y = reg.matrix(q, qd, qdd)
    ref = pin_regressor(text, m, q, qd, qdd)
    assert Y.shape == ref.shape == (6, m.n, 10 * m.n)
    assert np.abs(ref).max() > 1.0 and np.count_nonzero(ref) > 6 * m.n      # not a trivial comparison
    assert rel(Y, ref) < 1e-10
    assert rel(Y @ reg.nominal(), inverse_dynamics(m, q, qd, qdd)) < 1e-10


@pytest.mark.parametrize("robot", sorted(TREES))
def test_tree_regressor_equals_pinocchio(robot):
    text = description(TREES[robot])
    m = load(text)
    assert not m.serial
    q, qd, qdd = states(m.n, 3, seed=5)
    reg = Regressor(m, friction=())
    Y = reg.matrix(q, qd, qdd)
    ref = pin_regressor(text, m, q, qd, qdd)
    assert np.abs(ref).max() > 1.0 and np.count_nonzero(ref) > 3 * m.n      # not a trivial comparison
    assert rel(Y, ref) < 1e-10
    assert rel(Y @ reg.nominal(), inverse_dynamics(m, q, qd, qdd)) < 1e-10


@pytest.mark.parametrize("name", ["puma560", "stanford", "planar2"])
def test_dh_models_regressor_times_parameters_is_the_inverse_dynamics(name):
    m = load_model(name)
    q, qd, qdd = states(m.n, 40, seed=2)
    reg = Regressor(m, friction=())
    assert rel(reg.torques(reg.nominal(), q, qd, qdd), inverse_dynamics(m, q, qd, qdd)) < 1e-10
    # with a payload the same regressor gives the loaded arm's torques (π of the loaded last link)
    mp = m.with_payload(2.0, com=(0.01, 0.02, 0.05), inertia=np.diag([1e-3, 2e-3, 3e-3]))
    assert rel(reg.torques(Regressor(mp, friction=()).nominal(), q, qd, qdd), inverse_dynamics(mp, q, qd, qdd)) < 1e-10


def test_one_state_and_chunks_agree_with_the_batch():
    m = load_model("puma560")
    reg = Regressor(m)
    q, qd, qdd = states(m.n, 5000, seed=4)          # more than one chunk
    Y = reg.matrix(q, qd, qdd)
    assert np.array_equal(Y[4321], reg.matrix(q[4321], qd[4321], qdd[4321]))


def test_friction_columns():
    m = load_model("puma560")
    reg = Regressor(m, friction=("coulomb", "viscous", "offset", "armature"))
    assert reg.friction == ("viscous", "coulomb", "offset", "armature")            # canonical order
    assert reg.p == 60 + 4 * 6
    assert reg.names[0] == f"{m.links[0].name}.m" and reg.names[60] == f"{m.joint_names[0]}.fv"
    q, qd, qdd = states(m.n, 20, seed=7)
    pi = reg.nominal()
    fv, fc, off, ia = np.arange(1, 7) * 0.5, np.arange(1, 7) * 0.3, np.arange(1, 7) * 0.1, np.arange(1, 7) * 0.01
    for k in range(6):
        for kind, val in zip(("viscous", "coulomb", "offset", "armature"), (fv, fc, off, ia)):
            pi[reg.friction_column(k, kind)] = val[k]
    expected = inverse_dynamics(m, q, qd, qdd) + fv * qd + fc * np.sign(qd) + off + ia * qdd
    assert rel(reg.torques(pi, q, qd, qdd), expected) < 1e-12
    with pytest.raises(ValueError, match="unknown friction columns"):
        Regressor(m, friction=("stiction",))
    with pytest.raises(ValueError, match="states must be"):
        reg.matrix(q[:, :3], qd, qdd)


def test_parameter_conversions_round_trip():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(3, 3))
    Ic = A @ A.T + np.eye(3) * 0.1
    m, c = 2.5, np.array([0.1, -0.2, 0.3])
    p = params_of_body(m, c, Ic)
    assert PARAMS[0] == "m" and p[0] == m and np.allclose(p[1:4], m * c)
    m2, c2, I2 = body_of_params(p)
    assert m2 == m and np.allclose(c2, c) and np.allclose(I2, Ic)
    # the pseudo-inertia of π is the report's ^lJ (model.pseudo_inertia), about the same origin
    assert np.allclose(pseudo_inertia_of(p), pseudo_inertia(m, c, Ic))
    T = np.eye(4)
    T[:3, :3] = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    T[:3, 3] = [0.3, 0.1, -0.5]
    back = transform_params(transform_params(p, T), np.linalg.inv(T))
    assert np.allclose(back, p)


@pytest.mark.parametrize("robot", ["ur5", "panda"])
def test_traced_kernel_equals_the_array_recursion(robot):
    rel_path, root, tip = CHAINS[robot]
    m = load(description(rel_path), root=root, tip=tip)
    reg = Regressor(m, friction=("viscous", "coulomb", "offset", "armature"))
    q, qd, qdd = states(m.n, 50, seed=8)
    assert rel(reg.matrix(q, qd, qdd), reg.matrix_numpy(q, qd, qdd)) < 1e-13
    tree = load(description(TREES["panda"]))                     # mimic fingers
    rt = Regressor(tree)
    q, qd, qdd = states(tree.n, 20, seed=9)
    assert rel(rt.matrix(q, qd, qdd), rt.matrix_numpy(q, qd, qdd)) < 1e-13
