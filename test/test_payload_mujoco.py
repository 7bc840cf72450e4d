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
INERTIA_BOUND = 3e-3          # kg·m²: the published inertia about the COM of a point mass, at most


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


def closed_loop(seconds=20.0, pick=4.0, drop=14.0, mass=2.0, com=(0.0, 0.0, 0.05), inertia=None):
    """The live loop in-process: MuJoCo follows the sim's own reference (trajectory_publisher's
    sinusoids at speed scale 2) with PD at the gains derived with the payload on (as sim_arm does)
    plus the feed-forward of the core's model carrying what the estimator has published so far, fed
    back as ``inverse_dynamics`` would take it. The payload goes on at ``pick`` s and off at ``drop``:
    the arm is knocked at the wrist (its gains are a few N·m/rad) and the estimator sees its own
    messages' effect -- the tracking transient after a pick-up. Returns (estimator, [(k, Estimate)],
    stamps)."""
    from ledyn_ros.dynamics import OneState
    from ledyn_ros.sim.arm import SimArm
    from ledyn_ros.sim.mjmodel import build_sim_model
    from ledyn_ros.sim.trajectory import SinusoidTrajectory, default_home
    model = load_model("puma560")
    sim = build_sim_model(model, timestep=1e-3, integrator="rk4")
    traj = SinusoidTrajectory(model, speed_scale=2.0)
    arm = SimArm(sim, q0=default_home(model))
    arm.set_payload(mass, com, inertia)                       # the gains with the payload on ...
    arm.set_payload(0.0, rederive_gains=False)                # ... kept through the changes
    est = PayloadEstimator(model)
    dyn = OneState(model)
    names = tuple(model.joint_names)
    N = int(seconds * 1000)
    t = synthetic.T0_NS + np.arange(N, dtype=np.int64) * 1_000_000
    pubs = []
    for k in range(N):
        if k == int(pick * 1000):
            arm.set_payload(mass, com, inertia, rederive_gains=False)
        if k == int(drop * 1000):
            arm.set_payload(0.0, rederive_gains=False)
        q_ref, qd_ref, qdd_ref = traj.sample(k * 1e-3)
        arm.set_reference((), q_ref, qd_ref, qdd_ref)
        arm.set_feedforward(dyn.total(q_ref.tolist(), qd_ref.tolist(), qdd_ref.tolist()))
        q_now, qd_now = sim.get_state(arm.data)
        arm.step(1)
        e = est.feed(int(t[k]), names, q_now, qd_now, arm.applied)
        if e is not None:
            dyn = OneState(model.carrying("rigid_body", e.mass, e.com, e.inertia) if not e.empty else model)
            pubs.append((k, e))
    return est, pubs, t


def test_the_tracking_transient_after_a_pick_up_is_no_change_and_the_inertia_stays_near_a_point_mass():
    est, pubs, t = closed_loop()
    pick, drop = t[4000], t[14000]
    # exactly one detection per real change, each within 2 s; what the transient raised was dismissed
    assert len(est.detections) == 2, ([(d - t[0]) * 1e-9 for d in est.detections], est.changes_dismissed)
    assert pick <= est.detections[0] <= pick + 2e9 and drop <= est.detections[1] <= drop + 2e9
    masses = [round(e.mass, 1) for _, e in pubs]
    assert masses[0] == 0.0 and masses[-1] == 0.0 and set(masses[1:-1]) == {2.0}, masses
    for _, held in pubs[1:-1]:
        assert abs(held.mass - 2.0) <= 0.04 and np.abs(held.com - (0, 0, 0.05)).max() <= 0.01
        # a point mass: the inertia about the COM the messages carry stays near zero (the motion
        # hardly excites it; unshrunk it reached 1e-2 kg·m² in the first message)
        assert np.abs(np.linalg.eigvalsh(held.inertia)).max() <= INERTIA_BOUND, held.inertia
