"""Issue 25: the payload regressor and the online estimator (``ledyn_ros/estimation/payload.py``),
in-process on synthetic streams the core generates. No ROS here.

- Y·π equals the core's torque difference of the model carrying π and without, to 1e-10, for random
  states and payloads, in every payload frame; and Pinocchio's joint-torque regressor (last body);
- the projection gives physically consistent bodies and leaves consistent ones alone;
- on the PUMA 560, the Stanford arm and example-robot-data's UR5 (payload in tool0), with torque
  noise 0.1-0.5 N·m: a pick-up then a put-down are each detected within 2 s, the payload is
  published within 20 s of the pick-up with its mass within 2 % and COM within 1 cm, exactly one
  message per change (never flaps), never a payload above 0.05 kg while nothing is held;
- bad input is counted by reason and changes nothing.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

import payload_streams as ps
from ledyn_ros.dynamics import inverse_dynamics, load_model
from ledyn_ros.dynamics.model import check_inertial
from ledyn_ros.dynamics.urdf_export import payload_message_frames, to_urdf
from ledyn_ros.estimation.payload import (CONVERGING, HOLDING, IDLE, PARAMETERS, EstimatorConfig,
                                          PayloadEstimator, PayloadRegressor, body_from_pi, consistent,
                                          frame_change, pi_from_body, pseudo_of)
from ledyn_ros.estimation.reasons import KEYS

UR5 = ps.ur5()
MODELS = {"puma560": load_model("puma560"), "stanford": load_model("stanford"), "ur5": UR5}


def random_body(rng, mass=None):
    """(mass, com, inertia about the COM) of a random physical body: Ī from a PSD second moment."""
    B = rng.normal(size=(3, 3)) * 0.05
    S = B @ B.T
    return (float(rng.uniform(0.2, 5.0)) if mass is None else mass, rng.normal(size=3) * 0.1,
            np.trace(S) * np.eye(3) - S)


def frames_of(model):
    return model.payload_frames if model.frames else (None,)


# ---- the regressor ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(MODELS))
def test_the_regressor_is_the_cores_torque_difference(name):
    model = MODELS[name]
    rng = np.random.default_rng(7)
    for frame in frames_of(model):
        Y_of = PayloadRegressor(model, frame)
        for _ in range(6):
            q, qd, qdd = rng.normal(size=(3, model.n)) * 1.5
            m, c, I = random_body(rng)
            want = (inverse_dynamics(model.carrying("rigid_body", m, c, I, frame), q, qd, qdd)
                    - inverse_dynamics(model, q, qd, qdd))
            Y = Y_of.at(q.tolist(), qd.tolist(), qdd.tolist())
            assert Y.shape == (model.n, len(PARAMETERS))
            assert np.abs(Y @ pi_from_body(m, c, I) - want).max() <= 1e-10 * max(1.0, np.abs(want).max()), frame
            # the batch form is the same numbers
            Yb = Y_of.batch(q[None], qd[None], qdd[None])[0]
            assert np.abs(Yb - Y).max() <= 1e-12 * max(1.0, np.abs(Y).max())


def test_the_regressor_of_a_model_already_carrying_is_the_bare_ones():
    model = MODELS["puma560"]
    q, qd, qdd = ([0.3] * 6, [0.2] * 6, [-0.1] * 6)
    loaded = model.with_payload(3.0, com=(0, 0, 0.1))
    assert np.array_equal(PayloadRegressor(loaded).at(q, qd, qdd), PayloadRegressor(model).at(q, qd, qdd))


def _pin_order(Y_pin):
    """Pinocchio's last-body columns (m, mc, Ixx, Ixy, Iyy, Ixz, Iyz, Izz) in PARAMETERS order."""
    m, hx, hy, hz, ixx, ixy, iyy, ixz, iyz, izz = Y_pin.T
    return np.stack([m, hx, hy, hz, ixx, iyy, izz, ixy, ixz, iyz], axis=1)


@pytest.mark.parametrize("name", ["ur5", "puma560", "stanford"])
def test_the_regressor_equals_pinocchios_last_body_columns(name):
    pin = pytest.importorskip("pinocchio")
    model = MODELS[name]
    # URDF export puts each link frame at its joint's frame: Pinocchio's last joint frame is the
    # kernel's, where π is taken (the identity payload frame of a URDF model's last link)
    text = to_urdf(model)
    pm = pin.buildModelFromXML(text)
    pm.gravity.linear[:] = model.gravity
    pd = pm.createData()
    assert pm.nq == pm.nv == model.n
    order = [pm.joints[pm.getJointId(nm)].idx_v for nm in model.joint_names]
    last = pm.getJointId(model.joint_names[-1])
    assert last == pm.njoints - 1
    Y_of = PayloadRegressor(model)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, qd, qdd = rng.normal(size=(3, model.n))
        qp, v, a = np.zeros(pm.nq), np.zeros(pm.nv), np.zeros(pm.nv)
        qp[order], v[order], a[order] = q, qd, qdd
        Y_pin = pin.computeJointTorqueRegressor(pm, pd, qp, v, a)[:, -10:]
        want = _pin_order(Y_pin)[order]
        got = Y_of.joint_frame(q.tolist(), qd.tolist(), qdd.tolist())
        assert np.abs(got - want).max() <= 1e-10 * max(1.0, np.abs(want).max())


# ---- frames and consistency ------------------------------------------------------------------------
def test_a_frame_change_moves_the_pseudo_inertia_and_is_the_parallel_axis_theorem():
    rng = np.random.default_rng(1)
    m, c, I = random_body(rng)
    a = rng.normal(size=3)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, a
    pi_B = frame_change(T) @ pi_from_body(m, c, I)
    assert np.allclose(pi_B, pi_from_body(m, R @ c + a, R @ I @ R.T), rtol=0, atol=1e-12)
    assert np.allclose(pseudo_of(pi_B), T @ pseudo_of(pi_from_body(m, c, I)) @ T.T, atol=1e-12)
    m2, c2, I2 = body_from_pi(pi_B)
    assert math.isclose(m2, m) and np.allclose(c2, R @ c + a) and np.allclose(I2, R @ I @ R.T, atol=1e-12)


def test_the_projection_makes_bodies_physical_and_leaves_physical_ones_alone():
    rng = np.random.default_rng(2)
    good = pi_from_body(*random_body(rng))
    assert np.array_equal(consistent(good), good)
    for _ in range(50):
        bad = good + rng.normal(size=10) * np.array([1.0, 0.2, 0.2, 0.2] + [0.05] * 6)
        p = consistent(bad)
        assert np.linalg.eigvalsh(pseudo_of(p)).min() >= -1e-12
        if p[0] > 1e-6:
            m, c, I = body_from_pi(p)
            check_inertial(m, c, 0.5 * (I + I.T) + 1e-12 * np.eye(3), lambda f, msg: pytest.fail(f"{f}: {msg}"))
        # the nearest PSD pseudo-inertia: no closer than the input's own negative part
        lam = np.linalg.eigvalsh(pseudo_of(bad))
        dist = np.linalg.norm(pseudo_of(p) - pseudo_of(bad))
        assert dist <= np.linalg.norm(np.minimum(lam, 0.0)) + 4e-9 * lam[-1]     # the floor above 0
    assert consistent(np.array([-1.0] + [0.0] * 9))[0] >= 0.0


# ---- the estimator on synthetic streams ------------------------------------------------------------
def phases(pubs, digits=1):
    """The published messages grouped by consecutive masses (rounded): [(mass, [Estimate, ...])]."""
    out = []
    for _, e in pubs:
        m = round(e.mass, digits)
        if out and out[-1][0] == m:
            out[-1][1].append(e)
        else:
            out.append((m, [e]))
    return out


def settled(group, mass, com, rel=0.02, dist=0.01, most=4):
    """A payload published once, then refined at most ``most - 1`` times, every message accurate."""
    assert 1 <= len(group) <= most, [(e.mass, e.com) for e in group]
    for e in group:
        assert abs(e.mass - mass) <= rel * mass and np.abs(e.com - np.asarray(com)).max() <= dist, (e.mass, e.com)


def run(est, t, q, qd, tau):
    names = tuple(est.joint_names)
    out = []
    for k in range(len(t)):
        e = est.feed(int(t[k]), names, q[k], qd[k], tau[k])
        if e is not None:
            out.append((int(t[k]), e))
    return out


CASES = {"puma560": dict(noise=0.3, frame=None), "stanford": dict(noise=0.1, frame=None),
         "ur5": dict(noise=0.5, frame="tool0", home=ps.UR5_HOME)}


@pytest.mark.parametrize("name", sorted(CASES))
def test_a_pick_up_and_a_put_down_are_detected_estimated_and_published_once_each(name):
    model, case = MODELS[name], CASES[name]
    before, hold, after = 15.0, 25.0, 15.0
    t, q, qd, tau, truth = ps.pick_and_place(model, 2.0, before, hold, after, noise=case["noise"],
                                             frame=case["frame"], home=case.get("home"))
    est = PayloadEstimator(model, frame=case["frame"])
    est.compile()
    pubs = run(est, t, q, qd, tau)
    t_pick, t_drop = ps.T0_NS + int(before * 1e9), ps.T0_NS + int((before + hold) * 1e9)
    # each change detected within 2 s (stamps of the state where the alarm is raised), nothing else
    assert len(est.detections) == 2, est.detections
    assert t_pick <= est.detections[0] <= t_pick + 2e9 and t_drop <= est.detections[1] <= t_drop + 2e9
    # the empty hand once converged, the payload (then refinements of it, each with half the torque σ),
    # the empty hand again: never flaps
    ph = phases(pubs)
    assert [m for m, _ in ph] == [0.0, 2.0, 0.0], [(s, e.mass) for s, e in pubs]
    assert len(ph[0][1]) == 1 and len(ph[2][1]) == 1
    (s0, empty0), (s1, held), (s2, empty2) = pubs[0], pubs[1], pubs[-1]
    assert s0 < t_pick and empty0.empty and s2 > t_drop and empty2.empty
    assert t_pick < s1 <= t_pick + 20e9
    settled(ph[1][1], 2.0, ps.COM)
    assert all(t_pick < s < t_drop for s, e in pubs[1:-1])
    assert held.frame == (case["frame"] or payload_message_frames(model)[0])
    check_inertial(held.mass, held.com, held.inertia + 1e-12 * np.eye(3), lambda f, m: pytest.fail(f"{f}: {m}"))
    # never a payload published while nothing is held
    for stamp, e in pubs:
        k = min(np.searchsorted(t, stamp), len(t) - 1)
        assert truth[k] > 0 or e.mass <= 0.05
    assert est.state == IDLE and sum(est.counts.values()) == 0


def test_with_nothing_held_nothing_is_ever_published_but_the_empty_hand():
    model = MODELS["puma560"]
    t, q, qd, tau, _ = ps.stream(model, [(40.0, 0.0, (0, 0, 0), np.zeros((3, 3)))], noise=0.5, seed=5)
    est = PayloadEstimator(model)
    pubs = run(est, t, q, qd, tau)
    assert [e.mass for _, e in pubs] == [0.0] and est.detections == [] and est.state == IDLE
    assert abs(est.estimate().mass) < 0.05


def test_a_light_payload_below_min_mass_is_no_payload_and_the_state_starts_converging():
    model = MODELS["stanford"]
    est = PayloadEstimator(model, config=EstimatorConfig(min_mass=0.5))
    assert est.state == CONVERGING
    t, q, qd, tau, _ = ps.stream(model, [(10.0, 0.3, ps.COM, ps.INERTIA)], noise=0.1)
    pubs = run(est, t, q, qd, tau)
    assert [e.mass for _, e in pubs] == [0.0] and est.state == IDLE
    assert abs(est.theta[0] - 0.3) < 0.02       # the fit sees it; the hand is taken as empty
    est2 = PayloadEstimator(model)
    run(est2, t, q, qd, tau)
    assert est2.state == HOLDING and abs(est2.published_estimate.mass - 0.3) < 0.3 * 0.02


def test_friction_given_is_taken_out_of_the_measured_effort():
    model = MODELS["puma560"]
    t, q, qd, tau, _ = ps.stream(model, [(12.0, 1.5, ps.COM, ps.INERTIA)], noise=0.2, seed=3)
    viscous, coulomb = np.linspace(1.0, 2.0, 6), np.linspace(0.5, 1.0, 6)

    def friction(q, qd, qdd):
        return viscous * qd + coulomb * np.tanh(qd / 0.01)
    measured = tau + friction(q, qd, None)
    blind, told = PayloadEstimator(model), PayloadEstimator(model, friction=friction)
    run(blind, t, q, qd, measured)
    pubs = run(told, t, q, qd, measured)
    assert abs(pubs[-1][1].mass - 1.5) <= 0.03 and told.residual_rms < 0.5 * blind.residual_rms



def test_a_description_with_dynamics_has_its_friction_taken_out_by_the_node():
    """payload_estimator's ``friction_of``: a URDF with ``<dynamics damping friction>`` (as
    ledyn_identify writes it) gives the estimator the core's friction_torque; none without one."""
    from test_pipeline_session import puma_with_friction
    from ledyn_ros.ros.payload_estimator_node import friction_of
    plain, model = MODELS["puma560"], puma_with_friction()
    assert friction_of(plain) is None
    t, q, qd, tau, _ = ps.stream(plain, [(12.0, 1.5, ps.COM, ps.INERTIA)], noise=0.2, seed=3)
    fn = friction_of(model)
    np.testing.assert_array_equal(fn(q, qd, None), model.friction_torque(qd))
    measured = tau + model.friction_torque(qd)
    blind, told = PayloadEstimator(model), PayloadEstimator(model, friction=fn)
    run(blind, t, q, qd, measured)
    pubs = run(told, t, q, qd, measured)
    assert abs(pubs[-1][1].mass - 1.5) <= 0.03 and told.residual_rms < 0.5 * blind.residual_rms
    from test_armature_offset import puma_with_extras      # offsets and rotor inertias: I_a·q̈ too
    extras = puma_with_extras()
    qdd = np.gradient(qd, t * 1e-9, axis=0)
    np.testing.assert_array_equal(friction_of(extras)(q, qd, qdd), extras.friction_torque(qd, qdd=qdd))


# ---- bad input --------------------------------------------------------------------------------------
def test_bad_input_is_counted_by_reason_and_changes_nothing():
    model = MODELS["puma560"]
    t, q, qd, tau, _ = ps.stream(model, [(12.0, 1.0, ps.COM, ps.INERTIA)], noise=0.2, seed=9)
    names = tuple(model.joint_names)
    est, clean = PayloadEstimator(model), PayloadEstimator(model)
    nan = np.array(tau[0])
    nan[2] = np.nan
    bad = {"empty_effort": lambda k: (int(t[k]) + 1, names, q[k], qd[k], []),
           "non_finite": lambda k: (int(t[k]) + 1, names, q[k], qd[k], nan),
           "stamp_backwards": lambda k: (int(t[k]) - 500_000_000, names, q[k], qd[k], tau[k]),
           "stamp_repeated": lambda k: (int(t[k]), names, q[k], qd[k], tau[k]),
           "unknown_joint": lambda k: (int(t[k]) + 1, names[:-1] + ("gripper",), q[k], qd[k], tau[k]),
           "missing_joint": lambda k: (int(t[k]) + 1, names[:-1], q[k][:-1], qd[k][:-1], tau[k][:-1]),
           "duplicate_joint": lambda k: (int(t[k]) + 1, names[:-1] + (names[0],), q[k], qd[k], tau[k]),
           "length_mismatch": lambda k: (int(t[k]) + 1, names, q[k], qd[k], tau[k][:3]),
           "empty_position": lambda k: (int(t[k]) + 1, names, [], qd[k], tau[k]),
           "empty_velocity": lambda k: (int(t[k]) + 1, names, q[k], None, tau[k])}
    reasons = list(bad)
    for k in range(len(t)):
        est.feed(int(t[k]), names, q[k], qd[k], tau[k])
        clean.feed(int(t[k]), names, q[k], qd[k], tau[k])
        if k % 97 == 5:
            assert est.feed(*bad[reasons[(k // 97) % len(reasons)]](k)) is None
    n_bad = sum(1 for k in range(len(t)) if k % 97 == 5)
    assert sum(est.counts.values()) == n_bad and set(est.counts) == set(KEYS)
    for r in reasons:
        assert est.counts[r] >= n_bad // len(reasons), (r, est.counts)
    assert est.last_refusal is not None and est.last_refusal.detail
    # what was refused changed nothing: the same fit as the clean stream's
    assert np.array_equal(est.theta, clean.theta) and est.published == clean.published >= 1
    assert est.clock_resets == 0


def test_a_clock_reset_or_a_gap_restarts_the_window_and_the_fit_goes_on():
    model = MODELS["puma560"]
    t, q, qd, tau, _ = ps.stream(model, [(14.0, 1.0, ps.COM, ps.INERTIA)], noise=0.2, seed=4)
    est = PayloadEstimator(model)
    names = tuple(model.joint_names)
    half = len(t) // 2
    for k in range(len(t)):
        stamp = int(t[k]) if k < half else int(t[k]) - 5 * 10**9       # the clock went back 5 s
        if k == half // 2:
            continue
        est.feed(stamp, names, q[k], qd[k], tau[k])
    assert est.clock_resets == 1 and sum(est.counts.values()) == 0
    assert est.state == HOLDING and abs(est.published_estimate.mass - 1.0) < 0.02
    est2 = PayloadEstimator(model)
    for k in range(len(t)):
        if not 3000 <= k < 3500:                     # half a second without joint_states
            est2.feed(int(t[k]), names, q[k], qd[k], tau[k])
    assert est2.window_restarts == 1 and est2.state == HOLDING


def test_bad_settings_are_refused_naming_them():
    for bad, word in ((dict(window=4), "window"), (dict(forgetting_time=0.0), "forgetting_time"),
                      (dict(min_mass=-1.0), "min_mass"), (dict(block=0), "block")):
        with pytest.raises(ValueError, match=word):
            EstimatorConfig(**bad).checked()
    with pytest.raises(ValueError, match="not fixed"):
        PayloadEstimator(UR5, frame="world")


# ---- more of what a cell meets ------------------------------------------------------------------------
Z = ((0.0, 0.0, 0.0), np.zeros((3, 3)))


def test_a_payload_swapped_for_another_is_detected_and_the_new_one_published():
    model = MODELS["puma560"]
    other = (1.0, (0.0, 0.05, 0.03), np.eye(3) * 1e-3)
    t, q, qd, tau, _ = ps.stream(model, [(10.0, 0.0, *Z), (15.0, 2.0, ps.COM, ps.INERTIA), (15.0, *other)],
                                 noise=0.3, seed=2)
    est = PayloadEstimator(model)
    pubs = run(est, t, q, qd, tau)
    t_swap = ps.T0_NS + 25 * 10**9
    assert len(est.detections) == 2 and t_swap <= est.detections[1] <= t_swap + 2e9
    ph = phases(pubs)
    assert [m for m, _ in ph] == [0.0, 2.0, 1.0]
    settled(ph[1][1], 2.0, ps.COM)
    settled(ph[2][1], 1.0, other[1])


def test_a_light_payload_is_found_too_and_its_put_down_seen():
    model = MODELS["puma560"]
    t, q, qd, tau, _ = ps.stream(model, [(10.0, 0.0, *Z), (15.0, 0.2, ps.COM, ps.INERTIA), (10.0, 0.0, *Z)],
                                 noise=0.3, seed=2)
    est = PayloadEstimator(model)
    pubs = run(est, t, q, qd, tau)
    assert len(est.detections) == 2, est.detections
    ph = phases(pubs)
    assert [m for m, _ in ph] == [0.0, 0.2, 0.0]
    settled(ph[1][1], 0.2, ps.COM)


def test_torque_spikes_neither_alarm_nor_pull_the_estimate():
    model = MODELS["puma560"]
    t, q, qd, tau, _ = ps.stream(model, [(30.0, 1.0, ps.COM, ps.INERTIA)], noise=0.3, seed=2)
    rng = np.random.default_rng(5)
    hit = rng.random(len(t)) < 0.002                      # one state in 500: 20 N·m on every joint
    tau[hit] += rng.choice([-20.0, 20.0], size=(int(hit.sum()), model.n))
    est = PayloadEstimator(model)
    pubs = run(est, t, q, qd, tau)
    assert est.detections == []
    settled([e for _, e in pubs], 1.0, ps.COM)


def test_joint_states_in_another_order_with_extra_joints_give_the_same_fit():
    model = MODELS["puma560"]
    t, q, qd, tau, _ = ps.stream(model, [(6.0, 1.0, ps.COM, ps.INERTIA)], noise=0.2, seed=1)
    names = tuple(model.joint_names)
    perm = [3, 0, 5, 1, 4, 2]
    shuffled = tuple(names[i] for i in perm) + ("gripper_finger",)
    a, b = PayloadEstimator(model), PayloadEstimator(model)
    for k in range(len(t)):
        a.feed(int(t[k]), names, q[k], qd[k], tau[k])
        b.feed(int(t[k]), shuffled, np.append(q[k][perm], 0.01), np.append(qd[k][perm], 0.0),
               np.append(tau[k][perm], 3.0))
    assert np.array_equal(a.theta, b.theta) and sum(b.counts.values()) == 0


def test_the_centred_acceleration_is_the_offline_analysis_savgol_fit():
    from ledyn_ros.analysis.acceleration import estimate
    from ledyn_ros.estimation.payload import centred_acceleration
    rng = np.random.default_rng(0)
    t = (np.cumsum(rng.uniform(0.8e6, 1.2e6, 200))).astype(np.int64)       # jittered stamps
    qd = rng.normal(size=(200, 3))
    even = t[0] + np.arange(200, dtype=np.int64) * 1_000_000                 # 1 kHz exactly: the fast path
    for W in (5, 11, 21):
        for stamps in (t, even):
            _, want = estimate(stamps, np.zeros_like(qd), qd, method="savgol", window=W)
            assert np.allclose(centred_acceleration(stamps, qd, W), want, rtol=1e-10, atol=1e-9)


# ---- what the published inertia carries (issue 25: only what the data determine) --------------------
def test_the_published_inertia_keeps_the_determined_directions_and_takes_a_point_mass_in_the_others():
    from ledyn_ros.estimation.rls import InformationFit, point_mass_inertia
    rng = np.random.default_rng(4)
    m, c = 2.0, np.array([0.01, -0.02, 0.05])
    truth = pi_from_body(m, c, np.diag([0.004, 0.005, 0.003]))
    fit = InformationFit(np.eye(10) * 1e-6, 10.0)
    U = np.linalg.qr(rng.normal(size=(6, 6)))[0]
    info = np.array([1e12, 1e12, 1e12, 1e-2, 1e-2, 1e-2])           # three directions known, three not
    fit.R = np.eye(10) * 1e12
    fit.R[4:, 4:] = (U * info) @ U.T
    off = rng.normal(size=3) * 0.05
    fit.theta = truth + np.concatenate((np.zeros(4), U[:, 3:] @ off))        # off where unknown
    got = fit.shrunk(inertia_radius=0.03)
    d = got[4:] - point_mass_inertia(m, m * c)
    # the known directions keep the data's (the truth's) value, the unknown ones the point mass's
    assert np.allclose(U[:, :3].T @ got[4:], U[:, :3].T @ truth[4:], rtol=0, atol=1e-9)
    # (the prior's information 1/(m·0.03²)² = 3e5 against the data's 1e-2: 3e-8 of the offset is left)
    assert np.abs(U[:, 3:].T @ d).max() <= 1e-7 * np.abs(off).max() and np.abs(off).max() > 0.01
    assert np.array_equal(got[:4], truth[:4])
    assert np.linalg.eigvalsh(pseudo_of(fit.body(0.03))).min() >= -1e-12       # published: consistent
    assert np.array_equal(fit.body(inertia_radius=0.0), consistent(fit.theta))     # 0: not shrunk


@pytest.mark.parametrize("case", ["point mass", "extended"])
def test_the_published_inertia_of_a_point_mass_stays_near_zero_and_an_extended_ones_converges(case):
    model = MODELS["puma560"]
    inertia, noise = (np.zeros((3, 3)), 0.3) if case == "point mass" else (ps.INERTIA, 0.1)
    t, q, qd, tau, _ = ps.stream(model, [(5.0, 0.0, *Z), (25.0, 2.0, ps.COM, inertia)], noise=noise, seed=3)
    est = PayloadEstimator(model)
    pubs = [e for _, e in run(est, t, q, qd, tau) if not e.empty]
    errors = [np.abs(np.linalg.eigvalsh(e.inertia - inertia)).max() for e in pubs]
    now = np.abs(np.linalg.eigvalsh(est.estimate().inertia - inertia)).max()    # what it would publish
    assert len(pubs) >= 2 and now <= 1.2e-3, (errors, now)
    if case == "point mass":           # every message within 1.5e-3 kg·m² of zero about the COM
        assert max(errors) <= 1.5e-3, errors
    else:                              # the extended body's (5e-3): each message closer, then within 1.2e-3
        assert all(b < a for a, b in zip(errors, errors[1:])) and errors[-1] < 0.5 * errors[0], errors


def test_a_fit_sure_of_itself_is_published_only_once_its_estimate_stops_moving():
    """The settle rule: a σ of 1e-6 kg says converged, but while the mass drifts 20 g every 0.1 s
    (a fit forgetting a transient its noise model does not describe) nothing is published; once it
    stays, it is published after settle_time."""
    from ledyn_ros.estimation.body import Estimate
    from ledyn_ros.estimation.publication import PublicationPolicy
    from ledyn_ros.estimation.rls import InformationFit
    cfg = EstimatorConfig()
    fit = InformationFit(np.eye(10), 10.0)
    fit.cov = np.eye(10) * 1e-12
    fit.last_Y = np.ones((1, 6, 10))
    policy = PublicationPolicy(cfg)

    def estimate():
        m, c, I = body_from_pi(consistent(fit.theta))
        return Estimate(m, c, I, "link_6", 1e-6, 1e-6, 0)
    state, out = CONVERGING, []
    for k in range(40):                                   # blocks of 0.1 s
        mass = 1.6 + 0.02 * min(k, 20)                    # drifts for 2 s, then stays at 2.0 kg
        fit.theta = pi_from_body(mass, (0.0, 0.0, 0.05), np.zeros((3, 3)))
        state, e = policy.decide(fit, state, k * 100_000_000, False, estimate)
        if e is not None:
            out.append((k, round(e.mass, 3)))
    assert out == [(25, 2.0)], out                         # 0.5 s after the drift stopped (k = 20)


def test_a_fit_of_no_mass_is_never_published_as_a_payload_however_the_projection_reads_it():
    """Seen live (a pick-up 0.3 s after the estimator started): the fit's mass ~0 with a first moment
    of 0.14 kg·m, converged as an empty hand (no COM σ asked below min_mass); its consistent
    projection was a 0.12 kg body 1.2 m away, and that was published as the payload. The policy now
    takes the fit's own mass: an empty hand. (Here a first moment of 0.3 kg·m: 0.15 kg at 1 m.)"""
    from ledyn_ros.estimation.body import body_from_pi
    from ledyn_ros.estimation.payload import Estimate
    from ledyn_ros.estimation.publication import PublicationPolicy
    from ledyn_ros.estimation.rls import InformationFit
    cfg = EstimatorConfig()
    fit = InformationFit(np.eye(10) * 1e8, forgetting_time=10.0)          # σ 1e-4 on every parameter
    fit.theta = np.array([0.0, 0.0, 0.0, 0.3, 1e-3, 1e-3, 1e-3, 0.0, 0.0, 0.0])
    fit.last_Y = np.ones((1, 6, 10))
    assert fit.converged(cfg) and fit.sigmas()[1] == math.inf

    def estimate():
        m, c, I = body_from_pi(fit.body(cfg.inertia_radius))
        return Estimate(m, c, I, "link_6", *fit.sigmas(), 0)
    assert estimate().mass >= cfg.min_mass                # what the projection makes of it: a "payload"
    policy = PublicationPolicy(cfg)
    published = []
    for k in range(int(cfg.settle_time / 0.1) + 3):
        state, out = policy.decide(fit, IDLE, k * 100_000_000, False, estimate)
        if out is not None:
            published.append(out)
    assert state == IDLE and len(published) == 1 and published[0].empty and published[0].mass == 0.0
