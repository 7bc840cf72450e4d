"""Issue 25: the payload estimator on physics it did not generate. MuJoCo (the sim arm's model,
``ledyn_ros/sim``, built from the URDF export and independent of the core) moves a PUMA 560 along a
reference with PD plus the core's feed-forward; 2 kg are put on its hand at 4 s (the estimator is
not told) and taken off at 11 s. The joint states MuJoCo integrates and the joint forces it applies
(plus 0.2 N·m of noise) go to the estimator, in-process: both changes detected within 2 s, the
payload published with its mass within 2 % and COM within 1 cm, then the empty hand again."""
from __future__ import annotations

import numpy as np
import pytest

from ledyn_ros.dynamics import inverse_dynamics, load_model
from ledyn_ros.estimation import synthetic
from ledyn_ros.estimation.payload import IDLE, PayloadEstimator

pytest.importorskip("mujoco")


def test_the_estimator_finds_the_payload_mujoco_carries():
    from ledyn_ros.sim.arm import SimArm
    from ledyn_ros.sim.mjmodel import build_sim_model
    model = load_model("puma560")
    sim = build_sim_model(model, timestep=1e-3, integrator="rk4")
    t, q, qd, qdd = synthetic.motion(model, 16.0)
    arm = SimArm(sim, q0=q[0], qd0=qd[0])
    ff = inverse_dynamics(model, q, qd, qdd)
    est = PayloadEstimator(model)
    names = tuple(model.joint_names)
    rng = np.random.default_rng(0)
    pick, drop = 4000, 11000
    pubs = []
    for k in range(len(t)):
        if k == pick:
            arm.set_payload(2.0, synthetic.COM, synthetic.INERTIA)     # the hand frame: link_6's
        if k == drop:
            arm.set_payload(0.0)
        arm.set_reference((), q[k], qd[k], qdd[k])
        arm.set_feedforward(ff[k])
        q_now, qd_now = sim.get_state(arm.data)
        arm.step(1)                                 # the force applied over the step from this state
        e = est.feed(int(t[k]), names, q_now, qd_now, arm.applied + 0.2 * rng.standard_normal(model.n))
        if e is not None:
            pubs.append((int(t[k]), e))
    assert len(est.detections) == 2, est.detections
    for d, k in zip(est.detections, (pick, drop)):
        assert t[k] <= d <= t[k] + 2e9
    masses = [round(e.mass, 1) for _, e in pubs]
    assert masses[0] == 0.0 and masses[-1] == 0.0 and set(masses[1:-1]) == {2.0} and len(masses) <= 6, masses
    for _, held in pubs[1:-1]:          # the payload, then at most three refinements
        assert abs(held.mass - 2.0) <= 0.04 and np.abs(held.com - synthetic.COM).max() <= 0.01, (held.mass, held.com)
    assert est.state == IDLE
