"""joint_states as robots publish them (issue 28), in process and without a ROS graph: one state
from several messages (``pipeline.assembly.JointStateAssembler``), q̇ from positions
(``VelocityEstimator``) and the same offline (``offline_states``), on a UR5 and a PR2 chain cut
from its tree, from example-robot-data. The node's ``joint_state_lists``/``JointMatcher`` and its
``AccelerationEstimator`` are the references for the full-message path and for q̈."""
import math
import warnings
from types import SimpleNamespace

import numpy as np
import pytest

from ledyn_ros.dynamics import OneState, load_model, split_torques
from ledyn_ros.dynamics.held import HeldChain
from ledyn_ros.pipeline.assembly import (DEFAULT_MAX_SKEW_S, ESTIMATED, FIRST, GIVEN, JointStateAssembler,
                                         NodeState, Refusal, VelocityEstimator, continuous_joints,
                                         offline_states)
from ledyn_ros.pipeline.reasons import Reason, Rejected
from ledyn_ros.pipeline.acceleration import AccelerationEstimator
from ledyn_ros.pipeline.joints import JointMatcher, state_lists


def joint_state_lists(msg, matcher):
    """The node's one-message step before the assembler (pipeline.joints)."""
    return state_lists(msg.name, msg.position, msg.velocity, matcher)

from urdf_reference import description, pin_parts, rel_err

MS = 1_000_000
T0 = 1_700_000_000 * 10**9
PERIOD = 5 * MS                                   # 200 Hz
GRIPPER = ["robotiq_85_left_knuckle_joint", "robotiq_85_right_knuckle_joint"]   # no UR5 joints


def _load(text, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_model(text, **kw)


@pytest.fixture(scope="module")
def ur5():
    return _load(description("ur_description/urdf/ur5_robot.urdf"), tip="tool0")


@pytest.fixture(scope="module")
def pr2():
    text = description("pr2_description/urdf/pr2.urdf")
    return SimpleNamespace(text=text, chain=_load(text, tip="r_gripper_palm_link"), tree=_load(text))


def smooth(n, N, period_ns=PERIOD, amp=0.6, freq=0.4, offset_ns=0):
    """(stamps, q, q̇, q̈) of q_i = 0.2 + amp·sin(w_i t + φ_i), sampled at t0 + k·period + offset."""
    t_ns = T0 + offset_ns + np.arange(N, dtype=np.int64) * period_ns
    t = (t_ns - T0) * 1e-9
    w = 2 * np.pi * freq * (1.0 + 0.2 * np.arange(n))
    ph = np.linspace(0.3, 2.5, n)
    q = 0.2 + amp * np.sin(w * t[:, None] + ph)
    return t_ns, q, amp * w * np.cos(w * t[:, None] + ph), -amp * w * w * np.sin(w * t[:, None] + ph)


def view(names, position, velocity=()):
    """What the node's cdr.JointStateView hands over: names and read-only float64 arrays."""
    p = np.array(position, dtype=np.float64)
    v = np.array(velocity, dtype=np.float64)
    p.flags.writeable = v.flags.writeable = False
    return SimpleNamespace(name=tuple(names), position=p, velocity=v)


def feed(asm, messages):
    """Each (t_ns, msg) through ``asm.add``: (answers, refusals) with the message index."""
    answers, refused = [], []
    for i, (t, m) in enumerate(messages):
        try:
            state = asm.add(t, m.name, m.position, m.velocity)
        except Rejected as r:
            refused.append((i, r))
            continue
        if state is not None:
            answers.append((i, state))
            if state.stale is not None:
                refused.append((i, state.stale))
    return answers, refused


def parts(names, t_ns, q, qd, split, velocity=None, offsets=None, extra=()):
    """Messages of a run split into parts: ``split`` lists the joint indices of each publisher;
    ``velocity[p]`` False: that publisher sends positions only; ``offsets[p]``: its stamp offset
    (ns); ``extra``: (names, values) of a publisher of joints outside the model."""
    velocity = velocity or [True] * len(split)
    offsets = offsets or [0] * len(split)
    out = []
    for k in range(len(t_ns)):
        for extra_names, values in extra:
            out.append((int(t_ns[k]), view(extra_names, values(k))))
        for p, idx in enumerate(split):
            out.append((int(t_ns[k]) + offsets[p],
                        view([names[i] for i in idx], q[k, idx], qd[k, idx] if velocity[p] else ())))
    return out


# ---- a message with every model joint: as today -------------------------------------------------
def test_full_messages_bit_for_bit_with_joint_state_lists(ur5, rng):
    names = list(ur5.joint_names)
    asm = JointStateAssembler(names)
    matcher = JointMatcher(names)
    for k in range(300):
        order = rng.permutation(len(names) + 2)
        msg_names = (names + GRIPPER)
        msg_names = [msg_names[i] for i in order]
        q = rng.normal(size=len(msg_names)) * 10.0 ** rng.integers(-8, 3)
        qd = rng.normal(size=len(msg_names))
        m = view(msg_names, q, qd)
        state = asm.add(T0 + k * PERIOD, m.name, m.position, m.velocity)
        ref_q, ref_qd = joint_state_lists(m, matcher)
        assert state.t_ns == T0 + k * PERIOD and state.velocity_given and state.stale is None
        assert state.q == ref_q and state.qd == ref_qd
        assert all(type(x) is float for x in state.q + state.qd)
        assert [math.copysign(1, x) for x in state.q] == [math.copysign(1, x) for x in ref_q]


@pytest.mark.parametrize("case, names, q, qd", [
    ("duplicate", ["a", "b", "c", "a"], [0] * 4, [0] * 4),
    ("short position", ["a", "b", "c"], [0, 0], [0, 0, 0]),
    ("long velocity", ["a", "b", "c"], [0, 0, 0], [0, 0, 0, 0]),
    ("empty position", ["a", "b", "c"], [], [0, 0, 0]),
    ("NaN position", ["a", "b", "c"], [0, math.nan, 0], [0, 0, 0]),
    ("inf velocity", ["c", "b", "a", "x"], [0, 0, 0, 0], [0, -math.inf, 0, 0]),
    ("no names", [], [], []),
    ("all unknown", ["x", "y"], [0, 0], [0, 0]),
])
def test_full_message_refusals_are_todays(case, names, q, qd):
    m = view(names, [float(v) for v in q], [float(v) for v in qd])
    with pytest.raises(Rejected) as ours:
        JointStateAssembler(["a", "b", "c"]).add(T0, m.name, m.position, m.velocity)
    with pytest.raises(Rejected) as today:
        joint_state_lists(m, JointMatcher(["a", "b", "c"]))
    assert (ours.value.reason, ours.value.detail) == (today.value.reason, today.value.detail)


def test_a_message_without_velocity_is_positions_only_not_refused():
    m = view(["b", "a", "c"], [2.0, 1.0, 3.0])
    state = JointStateAssembler(["a", "b", "c"]).add(T0, m.name, m.position, m.velocity)
    assert state.q == [1.0, 2.0, 3.0] and state.qd == [None, None, None] and not state.velocity_given


# ---- parts --------------------------------------------------------------------------------------
def test_ur5_three_publishers_one_stamp_one_answer_per_state(ur5, rng):
    """arm joints 1-3 with velocity, 4-6 positions only, and a gripper the model lacks, all under one
    stamp, in an order that changes from state to state."""
    names = list(ur5.joint_names)
    t, q, qd, _ = smooth(6, 120)
    msgs = parts(names, t, q, qd, [[0, 1, 2], [3, 4, 5]], velocity=[True, False],
                 extra=[(GRIPPER, lambda k: [0.01 * k, -0.01 * k])])
    per_state = [msgs[3 * k:3 * k + 3] for k in range(len(t))]
    for group in per_state:
        rng.shuffle(group)
    asm = JointStateAssembler(names)
    answers, refused = feed(asm, [m for g in per_state for m in g])
    # the gripper's message before both arm parts of the first state: refused, as a wrong model would be
    assert all(i < 2 and r.reason == Reason.UNKNOWN_JOINT for i, r in refused)
    assert [s.t_ns for _, s in answers] == t.tolist()                     # one answer per state
    last_arm_part = [3 * k + max(j for j, (_, m) in enumerate(g) if m.name[0] in names)
                     for k, g in enumerate(per_state)]
    assert [i for i, _ in answers] == last_arm_part                       # by its last part
    for k, (_, s) in enumerate(answers):
        assert s.q == q[k].tolist()
        assert s.qd[:3] == qd[k, :3].tolist() and s.qd[3:] == [None] * 3 and not s.velocity_given
    assert asm.counts["ignored"] == len(t) - len(refused)


def test_parts_2_ms_apart_answered_once_with_the_newest_stamp(ur5):
    names = list(ur5.joint_names)
    t, q, qd, _ = smooth(6, 100)
    msgs = parts(names, t, q, qd, [[0, 1, 2], [3, 4, 5]], offsets=[0, 2 * MS])
    answers, refused = feed(JointStateAssembler(names), msgs)
    assert refused == []
    assert [s.t_ns for _, s in answers] == (t + 2 * MS).tolist()
    assert all(s.q == q[k].tolist() and s.qd == qd[k].tolist() for k, (_, s) in enumerate(answers))


@pytest.mark.parametrize("bound_ms", [3, 5])
def test_a_stale_part_means_no_answer_counted_never_an_old_position(ur5, bound_ms):
    """The second publisher stops for 10 states, then comes back."""
    names = list(ur5.joint_names)
    t, q, qd, _ = smooth(6, 60)
    msgs = parts(names, t, q, qd, [[0, 1, 2], [3, 4, 5]])
    lost = set(range(20, 30))
    msgs = [m for j, m in enumerate(msgs) if not (j % 2 == 1 and j // 2 in lost)]
    answers, refused = feed(JointStateAssembler(names, max_skew_s=bound_ms * 1e-3), msgs)
    answered = {(s.t_ns - T0) // PERIOD for _, s in answers}
    assert answered == set(range(60)) - lost
    assert all(r.reason == Reason.STALE_JOINT for _, r in refused)
    # one per state given up; with a bound of one period the first lost state is given up only at
    # the second (the parts of a state may span the whole bound)
    assert len(refused) == len(lost) if bound_ms < 5 else len(lost) - 1 <= len(refused) <= len(lost)
    assert "wrist_1_joint" in refused[0][1].detail and "shoulder_pan_joint" not in refused[0][1].detail
    for _, s in answers:                                       # every position from its own state
        k = (s.t_ns - T0) // PERIOD
        assert s.q == q[k].tolist()


@pytest.mark.parametrize("lag_ms, bound_ms, answered", [(8, 5, False), (8, 10, True), (4, 5, True)])
def test_skewed_parts_answered_only_within_the_bound(ur5, lag_ms, bound_ms, answered):
    names = list(ur5.joint_names)
    t, q, qd, _ = smooth(6, 80)
    msgs = parts(names, t, q, qd, [[0, 1, 2], [3, 4, 5]], offsets=[0, -lag_ms * MS])
    answers, refused = feed(JointStateAssembler(names, max_skew_s=bound_ms * 1e-3), msgs)
    if answered:
        assert refused == [] and [s.t_ns for _, s in answers] == t.tolist()
    else:
        assert answers == []
        assert len(refused) >= len(t) and {r.reason for _, r in refused} == {Reason.STALE_JOINT}


def test_a_repeated_part_gives_no_answer_and_spoils_nothing(ur5):
    names = list(ur5.joint_names)
    t, q, qd, _ = smooth(6, 10)
    msgs = parts(names, t, q, qd, [[0, 1, 2], [3, 4, 5]])
    msgs.insert(4, msgs[3])                          # the second part of state 1 again, after its answer
    msgs.insert(7, msgs[5])                          # the first part of state 2 again, before its answer
    answers, refused = feed(JointStateAssembler(names), msgs)
    assert [s.t_ns for _, s in answers] == t.tolist()
    assert [(i, r.reason) for i, r in refused] == [(4, Reason.STAMP_REPEATED), (7, Reason.STAMP_REPEATED)]


def test_messages_without_model_joints(ur5):
    names = list(ur5.joint_names)
    asm = JointStateAssembler(names)
    g = view(GRIPPER, [0.1, 0.2])
    a, b = view(names[:3], [0.0] * 3), view(names[3:], [0.0] * 3)
    for t, m, got in ((T0, g, Reason.UNKNOWN_JOINT),       # no model joint named yet: a wrong model?
                      (T0, a, None),
                      (T0, g, Reason.UNKNOWN_JOINT),       # the wrist's joints never named yet
                      (T0, b, T0),                         # the state
                      (T0 + 1, g, None)):                  # every joint named: ignored
        if isinstance(got, Reason):
            with pytest.raises(Rejected) as info:
                asm.add(t, m.name, m.position, m.velocity)
            assert info.value.reason == got
        else:
            s = asm.add(t, m.name, m.position, m.velocity)
            assert (s if s is None else s.t_ns) == got
    assert asm.counts["ignored"] == 1
    with pytest.raises(Rejected) as info:
        asm.add(T0, (), np.zeros(0), np.zeros(0))
    assert info.value.reason == Reason.MISSING_JOINT
    bad = view(names[3:], [0.0, math.nan, 0.0])     # a bad part is refused whole
    with pytest.raises(Rejected) as info:
        asm.add(T0 + 2, bad.name, bad.position, bad.velocity)
    assert info.value.reason == Reason.NON_FINITE
    assert asm.add(T0 + 2, a.name, a.position, a.velocity) is None
    assert asm.add(T0 + 3, b.name, b.position, b.velocity).t_ns == T0 + 3


def test_a_misspelt_joint_is_said_as_before_other_publishers_starting_cost_little(ur5):
    names = list(ur5.joint_names)
    wrong = names[:2] + ["elbow"] + names[3:]
    m = view(wrong, np.zeros(6), np.zeros(6))
    asm = JointStateAssembler(names)
    for k in range(3):                                 # every message, today's reason and words
        with pytest.raises(Rejected) as ours:
            asm.add(T0 + k * PERIOD, m.name, m.position, m.velocity)
        with pytest.raises(Rejected) as today:
            joint_state_lists(m, JointMatcher(names))
        assert (ours.value.reason, ours.value.detail) == (today.value.reason, today.value.detail)
    # two drivers, each also publishing a joint outside the model: the first part of the first
    # state is refused (the other driver's joints never named yet), then every state is answered
    t, q, qd, _ = smooth(6, 20)
    msgs = [(int(t[k]), view(names[:3] + [GRIPPER[0]], np.append(q[k, :3], 0.0), np.append(qd[k, :3], 0.0)))
            for k in range(20)]
    msgs = [x for k in range(20) for x in (msgs[k], (int(t[k]), view([GRIPPER[1]] + names[3:],
                                                                      np.append(0.0, q[k, 3:]))))]
    answers, refused = feed(JointStateAssembler(names), msgs)
    assert [(i, r.reason) for i, r in refused] == [(0, Reason.UNKNOWN_JOINT)]
    assert [s.t_ns for _, s in answers] == t[1:].tolist()


def test_a_full_message_gives_up_a_pending_state_beyond_the_bound(ur5):
    names = list(ur5.joint_names)
    asm = JointStateAssembler(names)
    a, full = view(names[:3], [0.0] * 3), view(names, [0.0] * 6, [0.0] * 6)
    assert asm.add(T0, a.name, a.position, a.velocity) is None
    s = asm.add(T0 + 2 * MS, full.name, full.position, full.velocity)     # within: it completes it
    assert s.t_ns == T0 + 2 * MS and s.stale is None
    assert asm.add(T0 + 5 * MS, a.name, a.position, a.velocity) is None
    s = asm.add(T0 + 20 * MS, full.name, full.position, full.velocity)    # beyond: that state given up
    assert s.t_ns == T0 + 20 * MS and s.stale.reason == Reason.STALE_JOINT and "wrist_1_joint" in s.stale.detail


def test_a_clock_that_goes_back_starts_afresh(ur5):
    names = list(ur5.joint_names)
    t, q, qd, _ = smooth(6, 20)
    msgs = parts(names, t, q, qd, [[0, 1, 2], [3, 4, 5]])
    back = parts(names, t - 60 * 10**9, q, qd, [[0, 1, 2], [3, 4, 5]])
    answers, refused = feed(JointStateAssembler(names), msgs[:-1] + back)
    assert [s.t_ns for _, s in answers] == t[:-1].tolist() + (t - 60 * 10**9).tolist()
    assert [r.reason for _, r in refused] == [Reason.STALE_JOINT]        # the state cut by the jump


# ---- a chain cut from a tree: held joints from their publishers ---------------------------------
def test_pr2_arm_torso_head_left_arm_publishers_held_joints_live(pr2):
    """PR2's right arm (with the torso under it) as the model; publishers: the right arm (with
    velocity), the torso (positions only), the head and the left arm (held off the chain)."""
    chain, tree = pr2.chain, pr2.tree
    names = list(chain.joint_names)
    arm = HeldChain(chain, tree)
    held_names = arm.held_names
    head = ["head_pan_joint", "head_tilt_joint"]
    left = [nm for nm in tree.joint_names if nm.startswith("l_") and "gripper" not in nm]
    assert set(head + left) <= set(held_names)
    N = 40
    t, q, qd, _ = smooth(len(names), N, amp=0.3)
    q[:, 0] = 0.15 + 0.1 * np.sin(np.arange(N) * 0.05)              # torso_lift: prismatic, 0..0.3 m
    msgs = []
    for k in range(N):
        stamp = int(t[k])
        msgs.append((stamp, view(head, [0.3 + 0.01 * k, -0.2])))
        msgs.append((stamp, view(["torso_lift_joint"], q[k, :1])))   # positions only
        msgs.append((stamp, view(names[1:], q[k, 1:], qd[k, 1:])))
        msgs.append((stamp + 1 * MS, view(left, np.full(len(left), 0.1 * (k % 3)))))
        msgs.append((stamp + 1 * MS, view(["r_gripper_l_finger_joint"], [0.02 * (k % 20)])))
    asm = JointStateAssembler(names, held_names)
    answers, refused = feed(asm, msgs)
    assert refused == [] and [s.t_ns for _, s in answers] == t.tolist()
    for k, (_, s) in enumerate(answers):
        held = dict(s.held)
        assert held["head_pan_joint"] == 0.3 + 0.01 * k
        if k:                                            # the left arm's and gripper's of the state before
            assert held[left[0]] == 0.1 * ((k - 1) % 3)
            assert held["r_gripper_l_finger_joint"] == 0.02 * ((k - 1) % 20)
        assert s.qd[0] is None and s.qd[1:] == qd[k, 1:].tolist()
    # held as published, the torques are Pinocchio's for the chain with those joints locked there
    # (mimic joints following): the gripper closing on the arm changes its gravity
    s = answers[-1][1]
    arm.hold(s.held)
    qd0 = [0.0] + s.qd[1:]
    zero = [0.0] * len(names)
    folded = _load(pr2.text, tip="r_gripper_palm_link", locked=arm.held())
    ref = pin_parts(pr2.text, names, np.array([s.q]), np.array([qd0]), np.array([zero]),
                    held=folded.locked)["total"][0]
    assert rel_err(np.array(arm.total(s.q, qd0, zero)), ref) < 1e-9
    default = np.array(OneState(chain).total(s.q, qd0, zero))                     # the locked defaults
    assert rel_err(default[1:], ref[1:]) > 1e-3


def test_continuous_joints_crossing_pi_with_positions_only(pr2):
    """PR2's forearm and wrist roll joints are continuous: published wrapped to [-π, π) while
    turning at 5 and -8 rad/s, their q̇ from positions has no jump at the wrap."""
    chain = pr2.chain
    cont = continuous_joints(chain)
    assert [nm for nm, c in zip(chain.joint_names, cont) if c] == ["r_forearm_roll_joint", "r_wrist_roll_joint"]
    n, N = chain.n, 400
    t, q, qd, _ = smooth(n, N)
    tt = (t - T0) * 1e-9
    j1, j2 = cont.index(True), len(cont) - 1
    for j, w in ((j1, 5.0), (j2, -8.0)):
        unwrapped = 3.0 + w * tt
        q[:, j] = (unwrapped + np.pi) % (2 * np.pi) - np.pi
        qd[:, j] = w
    crossings = np.count_nonzero(np.abs(np.diff(q[:, j2])) > np.pi)
    assert crossings >= 2 and np.count_nonzero(np.abs(np.diff(q[:, j1])) > np.pi) >= 2
    for continuous, ok in ((cont, True), ((), False)):
        asm = JointStateAssembler(chain.joint_names)
        vel = VelocityEstimator(n, continuous=continuous)
        worst = 0.0
        for k in range(N):
            m = view(chain.joint_names, q[k])
            s = asm.add(int(t[k]), m.name, m.position, m.velocity)
            est, how, pending = vel.estimate(s.t_ns, s.q, s.qd)
            vel.commit(pending)
            assert how == (FIRST if k == 0 else ESTIMATED)
            if k >= 2:
                worst = max(worst, abs(est[j1] - 5.0), abs(est[j2] + 8.0))
        assert (worst < 1e-6) == ok, worst


# ---- q̇ from positions: the estimate and its accuracy ------------------------------------------
def test_velocity_estimator_rules():
    vel = VelocityEstimator(2, max_dt=0.1)
    qd, how, _ = vel.estimate(T0, [0.0, 0.0], [1.5, 2.5])
    assert how == GIVEN and qd == [1.5, 2.5]
    _, how, p = vel.estimate(T0, [0.0, 0.0], [None, 2.5])
    assert how == FIRST
    vel.commit(p)
    # exact for a parabola on uneven stamps: q = t², q̇(t) = 2t; the given entry kept
    ts = [0.0, 0.004, 0.0095, 0.015]
    for k, tk in enumerate(ts[1:], 1):
        qd, how, p = vel.estimate(T0 + round(tk * 1e9), [tk * tk, 0.0], [None, 7.0])
        assert how == ESTIMATED and qd[1] == 7.0
        if k >= 2:
            assert abs(qd[0] - 2 * tk) < 1e-9
        vel.commit(p)
    assert vel.estimate(T0 + round(0.2 * 1e9), [0.0, 0.0], [None, None])[1] == FIRST      # gap > max_dt
    assert vel.estimate(T0, [0.0, 0.0], [None, None])[1] == FIRST                         # not after
    assert vel.estimate(T0 + 20 * MS, [0.0, 0.0], [None, None], restart=True)[1] == FIRST


def test_the_same_low_pass_as_the_acceleration_estimate():
    """With a cut-off, the q̇ estimate from positions is filtered exactly as the node's q̈: fed the
    same raw differences (q = t² here, whose parabola slopes are exact; the node's estimator gets
    velocities whose backward differences are those slopes), both give the same output."""
    fc, dt = 20.0, 0.005
    vel = VelocityEstimator(1, cutoff_hz=fc)
    acc = AccelerationEstimator(1, cutoff_hz=fc)
    got_v, got_a, v = [], [], 0.0
    for k in range(40):
        tk = k * dt
        est, how, p = vel.estimate(T0 + k * PERIOD, [tk * tk], [None])
        vel.commit(p)
        raw = (2 * k - 1) * dt if k == 1 else 2 * tk          # the chord, then the parabola's slope
        v = v + raw * dt if k else 0.0
        a, estimated = acc.update(T0 + k * PERIOD, [v])
        if k:
            got_v.append(est[0])
            got_a.append(a[0])
    assert np.allclose(got_v, got_a, rtol=1e-9, atol=1e-12)
    unfiltered = [2 * k * dt for k in range(2, 40)]
    assert not np.allclose(got_v[1:], unfiltered, rtol=1e-2)              # the filter does act


def _run_node_steps(model, msgs, cutoff_hz=0.0):
    """What the node does with the messages: assemble, q̇ from positions, q̈ (its estimator),
    total torque (OneState). Returns [(t_ns, q, qd, qdd, total)] of the answered states."""
    asm = JointStateAssembler(model.joint_names)
    vel = VelocityEstimator(model.n, cutoff_hz, 0.5, continuous_joints(model))
    acc = AccelerationEstimator(model.n, cutoff_hz, 0.5)
    arm = OneState(model)
    out = []
    for t, m in msgs:
        s = asm.add(t, m.name, m.position, m.velocity)
        if s is None:
            continue
        qd, how, vp = vel.estimate(s.t_ns, s.q, s.qd)
        vel.commit(vp)
        if how == FIRST:
            continue
        qdd, _, ap = acc.estimate(s.t_ns, qd)
        acc.commit(ap)
        out.append((s.t_ns, s.q, qd, qdd, arm.total(s.q, qd, qdd)))
    return out


@pytest.mark.parametrize("layout", ["one message", "two parts, one stamp", "two parts 2 ms apart"])
def test_positions_only_200hz_total_within_3_percent_of_the_exact_split(ur5, layout):
    names = list(ur5.joint_names)
    N = 400
    lag = 2 * MS if "2 ms" in layout else 0
    t, q, qd, qdd = smooth(6, N, amp=0.8, freq=0.5)
    tb, qb, qdb, qddb = smooth(6, N, amp=0.8, freq=0.5, offset_ns=lag)    # the second part's own time
    if layout == "one message":
        msgs = [(int(t[k]), view(names, q[k])) for k in range(N)]
    else:
        msgs = [m for k in range(N) for m in ((int(t[k]), view(names[:3], q[k, :3])),
                                              (int(tb[k]), view(names[3:], qb[k, 3:])))]
    got = _run_node_steps(ur5, msgs)
    assert len(got) == N - 1                                      # all but the first
    assert [g[0] for g in got] == tb[1:].tolist()
    # exact: the true state at each answer's stamp (a part 2 ms earlier gives its positions at the
    # answer's stamp: the skew the rule admits)
    exact = split_torques(ur5, qb[1:], qdb[1:], qddb[1:]).total
    total = np.array([g[4] for g in got])
    err = np.linalg.norm(total - exact, axis=1) / np.linalg.norm(exact, axis=1)
    assert np.median(err[5:]) < 0.03, np.median(err[5:])
    if not lag:
        # as accurate as with the velocities measured (the node today): q̈'s lag of dt/2 dominates
        given = _run_node_steps(ur5, [(int(t[k]), view(names, q[k], qd[k])) for k in range(N)])[1:]
        err_given = np.linalg.norm(np.array([g[4] for g in given]) - exact, axis=1) / np.linalg.norm(exact, axis=1)
        assert np.median(err[5:]) < 1.02 * np.median(err_given[5:]), (np.median(err[5:]), np.median(err_given[5:]))
        assert all(g[1] == q[k + 1].tolist() for k, g in enumerate(got))        # positions as published


# ---- offline: the same states from a bag --------------------------------------------------------
def test_offline_states_from_a_rosbags_bag_are_the_streaming_ones(ur5, tmp_path, pr2):
    """A bag written with rosbags (not this project's recorder): joint_states split over two
    publishers 2 ms apart (one positions only), a gripper the model lacks, a part lost; read
    back, ``offline_states`` gives the states the streaming path gives, and the same refusals."""
    from robot_bags import ROS2, joint_state, write_bag
    from ledyn_ros.bags.reader import BagStream

    names = list(ur5.joint_names)
    t, q, qd, _ = smooth(6, 150)
    msgs = parts(names, t, q, qd, [[0, 1, 2], [3, 4, 5]], velocity=[True, False], offsets=[0, 2 * MS],
                 extra=[(GRIPPER, lambda k: [0.01 * k, 0.0])])
    del msgs[3 * 70 + 2]                                       # state 70's positions-only part lost
    records = [("/joint_states", "sensor_msgs/msg/JointState",
                joint_state(ROS2, stamp, m.name, m.position, m.velocity if len(m.velocity) else None),
                stamp + 300_000) for stamp, m in msgs]
    bag = write_bag(tmp_path / "split", "mcap", records)
    stream = BagStream(bag)
    values = []
    for raw in stream.messages(topics={"/joint_states"}):
        m = stream.decode(raw)
        values.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, m.name, m.position, m.velocity))
    assert len(values) == len(msgs)

    cont = continuous_joints(ur5)
    offline = list(offline_states(values, names, max_dt=0.5, continuous=cont))

    # the streaming path, step by step as the node's Session takes them
    asm = JointStateAssembler(names)
    vel = VelocityEstimator(6, 0.0, 0.5, cont)
    streaming, last = [], None
    for i, (stamp, m) in enumerate(msgs):
        try:
            s = asm.add(stamp, m.name, m.position, m.velocity)
        except Rejected as r:
            streaming.append(Refusal(i, r.reason, r.detail))
            continue
        if s is None:
            continue
        if s.stale is not None:
            streaming.append(Refusal(i, s.stale.reason, s.stale.detail))
        assert last is None or s.t_ns > last
        qd_s, how, p = vel.estimate(s.t_ns, s.q, s.qd)
        vel.commit(p)
        last = s.t_ns
        if how != FIRST:
            streaming.append(NodeState(s.t_ns, s.q, qd_s, how == ESTIMATED, s.held, i))
    assert offline == streaming
    states = [x for x in offline if isinstance(x, NodeState)]
    # the gripper's first message, before any arm joint: said (a wrong model?); then the lost part
    assert [x.reason for x in offline if isinstance(x, Refusal)] == [Reason.UNKNOWN_JOINT, Reason.STALE_JOINT]
    assert len(states) == 150 - 2 and all(x.velocity_estimated for x in states)
    assert [x.t_ns for x in states] == [int(s) + 2 * MS for j, s in enumerate(t) if j not in (0, 70)]


def test_offline_order_check_and_positions_only_first_state():
    names = ["a", "b"]
    msgs = [(T0, ["a", "b"], [0.0, 0.0], []), (T0 + PERIOD, ["a", "b"], [0.01, 0.0], []),
            (T0 + PERIOD, ["a", "b"], [0.01, 0.0], []), (T0, ["b", "a"], [0.0, 0.0], [0.0, 0.0]),
            (T0 + 2 * PERIOD, ["a", "b"], [0.02, 0.0], [])]
    out = list(offline_states(msgs, names, max_dt=0.5))
    assert [type(x).__name__ for x in out] == ["NodeState", "Refusal", "Refusal", "NodeState"]
    assert out[0].index == 1 and abs(out[0].qd[0] - 2.0) < 1e-9 and out[0].velocity_estimated
    assert [out[1].reason, out[2].reason] == [Reason.STAMP_REPEATED, Reason.STAMP_BACKWARDS]
    assert abs(out[3].qd[0] - 2.0) < 1e-9


def test_the_skew_bound_default_and_set_at_run_time():
    assert DEFAULT_MAX_SKEW_S == 0.005 and JointStateAssembler(["a"]).max_skew_s == 0.005
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError):
            JointStateAssembler(["a"], max_skew_s=bad)
    asm = JointStateAssembler(["a", "b"])
    a, b = view(["a"], [0.0]), view(["b"], [0.0])
    assert asm.add(T0, a.name, a.position) is None
    assert asm.add(T0 + 4 * MS, b.name, b.position).t_ns == T0 + 4 * MS
    asm.max_skew_s = 0.0                              # parts must now carry one stamp
    assert asm.add(T0 + 10 * MS, a.name, a.position) is None
    with pytest.raises(Rejected) as info:
        asm.add(T0 + 11 * MS, b.name, b.position)
    assert info.value.reason == Reason.STALE_JOINT and "(0 ms)" in info.value.detail
    assert asm.add(T0 + 11 * MS, a.name, a.position).t_ns == T0 + 11 * MS


def test_assembly_imports_nothing_of_ros():
    import subprocess
    import sys
    code = ("import sys, ledyn_ros.pipeline.assembly; "
            "bad = [m for m in ('rclpy', 'sensor_msgs', 'builtin_interfaces', 'ledyn_ros.ros', 'ledyn_ros.analysis') "
            "if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


def test_hostile_streams_never_crash_never_an_old_or_bad_value(rng):
    """Random parts: subsets of the joints (with unknown and held ones), duplicated names, arrays of
    the wrong length, NaN/inf, empty arrays, stamps jittered, repeated, backwards, jumping. Only
    Rejected is ever raised; every answer has finite positions, each from a part within max_skew
    of the answer's stamp (the position encodes its part's stamp)."""
    names = ["j0", "j1", "j2", "j3", "j4"]
    bound = 3 * MS
    asm = JointStateAssembler(names, held_names=["h0", "h1"], max_skew_s=bound * 1e-9)
    pool = names + ["h0", "h1", "x0", "x1"]
    t = T0
    answers = 0
    refused = {}
    for k in range(6000):
        t += int(rng.choice([0, 1, 2, 5, -1, -7, 40]) * MS * rng.random())
        if rng.random() < 0.002:
            t -= 10**9
        size = int(rng.integers(0, len(pool) + 2))
        msg_names = [str(x) for x in rng.choice(pool, size=size, replace=size > len(pool) or rng.random() < 0.05)]
        stamp_code = (t - T0) / MS
        position = [stamp_code] * len(msg_names)
        if rng.random() < 0.03 and position:
            position[int(rng.integers(len(position)))] = rng.choice([math.nan, math.inf])
        if rng.random() < 0.03:
            position = position[:-1] if position else [0.0]
        velocity = [] if rng.random() < 0.5 else [1.0] * len(msg_names)
        if rng.random() < 0.03:
            velocity = velocity + [2.0]
        try:
            s = asm.add(t, tuple(msg_names), np.array(position), np.array(velocity))
        except Rejected as r:
            refused[r.reason] = refused.get(r.reason, 0) + 1
            continue
        if s is None:
            continue
        answers += 1
        assert all(math.isfinite(x) for x in s.q)
        assert all(x is None or math.isfinite(x) for x in s.qd)
        assert all(math.isfinite(x) for _, x in s.held) and {nm for nm, _ in s.held} <= {"h0", "h1"}
        for nm, code in zip(names, s.q):
            src = T0 + round(code * MS)
            assert s.t_ns - bound <= src <= s.t_ns, (nm, src, s.t_ns)
    assert answers > 1000 and set(refused) == {Reason.STALE_JOINT, Reason.STAMP_REPEATED, Reason.DUPLICATE_JOINT,
                                               Reason.LENGTH_MISMATCH, Reason.NON_FINITE, Reason.MISSING_JOINT,
                                               Reason.EMPTY_POSITION}


def test_offline_held_positions_of_unanswered_states_go_with_the_next_answer():
    names, held = ["a", "b"], ["g"]
    msgs = [(T0, ["a", "b", "g"], [0.0, 0.0, 0.5], []),              # first positions-only: no answer
            (T0 + PERIOD, ["b", "a"], [0.0, 0.01], []),
            (T0 + PERIOD + MS, ["g"], [0.7], [])]                    # held only, after the answer
    msgs += [(T0 + 2 * PERIOD, ["a", "b"], [0.02, 0.0], [])]
    out = list(offline_states(msgs, names, held_names=held, max_dt=0.5))
    assert [type(x).__name__ for x in out] == ["NodeState", "NodeState"]
    assert out[0].held == (("g", 0.5),) and out[1].held == (("g", 0.7),)


def test_tiago_whole_tree_from_three_publishers():
    """TIAGo's whole tree (48 joints) as a mobile manipulator publishes it: the base's wheels
    (continuous, positions only, wrapped), the torso and head (with velocities) and the arm with
    its hand (positions only, 1 ms later). One answer per state, and the total within 3 % of the
    exact split (median, after the first 5)."""
    tree = _load(description("tiago_description/robots/tiago.urdf"))
    names = list(tree.joint_names)
    cont = continuous_joints(tree)
    assert [nm for nm, c in zip(names, cont) if c] == ["wheel_right_joint", "wheel_left_joint"]
    wheels = [0, 1]
    torso_head = [names.index(nm) for nm in ("torso_lift_joint", "head_1_joint", "head_2_joint")]
    arm_hand = [j for j in range(len(names)) if j not in wheels + torso_head]
    N = 120

    def state(t_ns):
        t = (np.asarray(t_ns) - T0) * 1e-9
        w = 2 * np.pi * 0.3 * (1.0 + 0.01 * np.arange(len(names)))
        ph = np.linspace(0.0, 3.0, len(names))
        q = 0.3 + 0.4 * np.sin(w * t[:, None] + ph)
        qd = 0.4 * w * np.cos(w * t[:, None] + ph)
        qdd = -0.4 * w * w * np.sin(w * t[:, None] + ph)
        q[:, wheels] = 3.0 + np.array([6.0, -6.0]) * t[:, None]
        qd[:, wheels], qdd[:, wheels] = [6.0, -6.0], 0.0
        return q, qd, qdd

    t = T0 + np.arange(N, dtype=np.int64) * PERIOD
    q, qd, _ = state(t)
    qa, qda, qdda = state(t + MS)                    # the arm's part: 1 ms later, its own time
    msgs = []
    for k in range(N):
        wrapped = (q[k, wheels] + np.pi) % (2 * np.pi) - np.pi
        msgs.append((int(t[k]), view([names[j] for j in wheels], wrapped)))
        msgs.append((int(t[k]), view([names[j] for j in torso_head], q[k, torso_head], qd[k, torso_head])))
        msgs.append((int(t[k]) + MS, view([names[j] for j in arm_hand], qa[k, arm_hand])))
    got = _run_node_steps(tree, msgs)
    assert [g[0] for g in got] == (t[1:] + MS).tolist()               # all but the first positions-only
    k = np.arange(1, N)
    qx, qdx, qddx = state(t[k] + MS)                                  # exact at the answers' stamps
    Q = np.array([g[1] for g in got])
    lag = np.abs(np.angle(np.exp(1j * (Q[:, wheels] - qx[:, wheels]))))      # published 1 ms before
    assert np.allclose(lag, 6.0 * 1e-3, atol=1e-9)
    QD = np.array([g[2] for g in got])
    assert np.allclose(QD[2:, wheels], [6.0, -6.0], atol=1e-6)        # unwrapped across ±π
    exact = split_torques(tree, qx, qdx, qddx).total
    ours = split_torques(tree, Q, QD, np.array([g[3] for g in got])).total
    err = np.linalg.norm(ours - exact, axis=1) / np.linalg.norm(exact, axis=1)
    assert np.median(err[5:]) < 0.03, np.median(err[5:])
