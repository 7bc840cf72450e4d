"""Pinocchio, an independent library, loaded from the exported URDF, agrees to 1e-9 relative."""
import numpy as np
import pinocchio as pin
import pytest

from ledyn_ros.dynamics import inertia_matrix, inverse_dynamics, load_model, split_torques
from ledyn_ros.dynamics.urdf_export import to_urdf

ARMS = ["stanford", "puma560", "planar2"]


def pin_model(model):
    pm = pin.buildModelFromXML(to_urdf(model))
    pm.gravity.linear[:] = model.gravity
    assert pm.nq == model.n and list(pm.names)[1:] == model.joint_names
    return pm


def add_payload_in_pinocchio(pm, model, mass, com, inertia):
    """Attach the payload to Pinocchio's last body with Pinocchio's own parallel-axis algebra.
    The URDF link frame of the last joint is the model's last link frame moved by ``post``."""
    post = model.joints[-1].post
    R, p = post[:3, :3], post[:3, 3]
    body = pin.Inertia(mass, R @ np.asarray(com) + p, R @ np.asarray(inertia) @ R.T)
    pm.inertias[pm.njoints - 1] = pm.inertias[pm.njoints - 1] + body


def pin_split(pm, pd, q, qd, qdd):
    G = pin.computeGeneralizedGravity(pm, pd, q).copy()
    nle = pin.nonLinearEffects(pm, pd, q, qd).copy()
    tau = pin.rnea(pm, pd, q, qd, qdd).copy()
    return tau - nle, nle - G, G, tau


def states(model, rng, N=30):
    q = rng.uniform(-np.pi, np.pi, size=(N, model.n))
    q[:, model.prismatic] = rng.uniform(0.3, 1.2, size=(N, int(model.prismatic.sum())))
    return q, rng.normal(scale=2, size=(N, model.n)), rng.normal(scale=3, size=(N, model.n))


def assert_rel(a, b, rtol=1e-9):
    scale = max(np.abs(b).max(), 1.0)
    assert np.abs(a - b).max() <= rtol * scale, (np.abs(a - b).max(), scale)


@pytest.mark.parametrize("method", ["ne", "le"])
@pytest.mark.parametrize("arm", ARMS)
def test_split_matches_pinocchio(arm, method, rng):
    model = load_model(arm)
    pm = pin_model(model)
    pd = pm.createData()
    Q, QD, QDD = states(model, rng)
    ours = split_torques(model, Q, QD, QDD, method=method)
    for k in range(len(Q)):
        ref = pin_split(pm, pd, Q[k], QD[k], QDD[k])
        for part, r in zip(("inertial", "coriolis", "gravity", "total"), ref):
            assert_rel(getattr(ours, part)[k], r)
        assert_rel(inverse_dynamics(model, Q[k], QD[k], QDD[k]), ref[3])
        M = pin.crba(pm, pd, Q[k])
        M = np.triu(M) + np.triu(M, 1).T
        assert_rel(inertia_matrix(model, Q[k]), M)


@pytest.mark.parametrize("arm", ["stanford", "puma560"])
def test_rigid_payload_matches_pinocchio(arm, rng):
    mass, com, inertia = 1.7, (0.03, -0.02, 0.08), np.array([[2e-3, 1e-4, 0], [1e-4, 3e-3, 0], [0, 0, 2e-3]])
    base = load_model(arm)
    model = base.with_payload(mass, com=com, inertia=inertia)
    pm = pin_model(base)
    add_payload_in_pinocchio(pm, base, mass, com, inertia)
    pd = pm.createData()
    Q, QD, QDD = states(model, rng, N=20)
    for method in ("ne", "le"):
        ours = split_torques(model, Q, QD, QDD, method=method)
        for k in range(len(Q)):
            ref = pin_split(pm, pd, Q[k], QD[k], QDD[k])
            for part, r in zip(("inertial", "coriolis", "gravity", "total"), ref):
                assert_rel(getattr(ours, part)[k], r)


@pytest.mark.parametrize("arm", ["stanford", "puma560"])
def test_paper_payload_matches_pinocchio_with_scaled_last_body(arm, rng):
    """Eq. (18) is a scaling of the last body's whole inertia, which Pinocchio can do on its own."""
    base = load_model(arm)
    load = 2.0
    model = base.with_payload(load, payload_model="paper")
    pm = pin_model(base)
    last = pm.njoints - 1
    Y = pm.inertias[last]
    scale = (Y.mass + load) / Y.mass
    pm.inertias[last] = pin.Inertia(Y.mass * scale, Y.lever, Y.inertia * scale)
    pd = pm.createData()
    Q, QD, QDD = states(model, rng, N=20)
    ours = split_torques(model, Q, QD, QDD)
    for k in range(len(Q)):
        assert_rel(ours.total[k], pin_split(pm, pd, Q[k], QD[k], QDD[k])[3])
