"""The session (``ledyn_ros.pipeline.session``): a state in, a Sample or a Rejected out, in-process
and without ROS; and the sinks behind their protocol."""
import math
import warnings

import numpy as np
import pytest

from ledyn_ros.dynamics import OneState, coriolis_error_pct, load_model, split_torques
from ledyn_ros.pipeline.acceleration import AccelerationEstimator
from ledyn_ros.pipeline.reasons import Reason, Rejected
from ledyn_ros.pipeline.session import Config, Sample, Session
from ledyn_ros.pipeline.sinks import Sink, Sinks
from test_pipeline_rules import URDF

PUMA = load_model("puma560")
NAMES = list(PUMA.joint_names)
T0 = 1_700_000_000 * 10**9
MS = 10**6


def session(**cfg):
    s = Session(Config(**cfg))
    assert s.set_model(PUMA) is None
    return s


def feed(s, t, q, qd, names=NAMES, t_rx=None):
    s.drives("joint_states")
    out = s.joint_state(t, names, q, qd, t if t_rx is None else t_rx)
    if isinstance(out, Sample):
        assert not isinstance(out.split(), Rejected)
        s.commit(out)
    return out


def test_samples_are_the_cores_split_and_the_estimate_is_the_nodes(rng):
    s = session(acceleration_cutoff_hz=40.0, command_terms=("inertial", "gravity"))
    est = AccelerationEstimator(6, 40.0, 0.5)
    for k in range(20):
        q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
        out = feed(s, T0 + k * MS, q, qd)
        qdd, estimated = est.update(T0 + k * MS, qd)
        assert out.qdd == qdd and out.estimated == estimated                # the same floats
        assert out.total == OneState(PUMA).total(q.tolist(), qd.tolist(), qdd)
        ref = split_torques(PUMA, q, qd, np.array(qdd))
        np.testing.assert_allclose(out.output("coriolis"), ref.coriolis, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(out.output("effort_command"), ref.inertial + ref.gravity, rtol=1e-12, atol=1e-12)
        assert out.output("coriolis_error") == coriolis_error_pct(
            coriolis=np.array(out.parts.coriolis), total=np.array(out.total)).tolist()
    assert s.stats.computed == 20 and s.stats.not_estimated == 1


def test_a_rejected_state_moves_neither_the_estimate_nor_the_order(rng):
    s = session()
    q = rng.uniform(-1, 1, 6)
    feed(s, T0, q, np.zeros(6))
    bad = feed(s, T0 + MS, q, np.full(6, 1e300))                         # q̈ overflows
    assert isinstance(bad, Rejected) and bad.reason is Reason.NON_FINITE
    assert feed(s, T0 + 2 * MS, q, np.ones(6)).qdd == pytest.approx([500.0] * 6)   # against T0
    assert feed(s, T0 + 2 * MS, q, np.ones(6)).reason is Reason.STAMP_REPEATED
    assert feed(s, T0 + 3 * MS, q, np.ones(6), names=NAMES[:5]).reason is Reason.LENGTH_MISMATCH
    assert feed(s, T0 + 3 * MS, q[:5], np.ones(5), names=NAMES[:5]) is None     # a part: waits
    # a full message 1000 s on gives that part's state up (stale_joint) and is refused itself
    assert feed(s, T0 + 10**12, q, np.ones(6), t_rx=T0).reason is Reason.STAMP_FUTURE
    assert s.stats.rejected["non_finite"] == 1 and s.stats.rejected["stamp_repeated"] == 1
    assert s.stats.rejected["stale_joint"] == 1 and s.stats.rejected["length_mismatch"] == 1
    assert sum(s.stats.rejected.values()) == 5 and s.stats.computed == 2
    assert feed(s, T0 + 4 * MS, q, np.ones(6)).qdd == [0.0] * 6            # against T0 + 2 ms


def test_a_clock_reset_restarts_the_estimate_and_is_counted(rng):
    said = []
    s = Session(Config(clock_reset_step=1.0), log=lambda level, text: said.append(text))
    s.set_model(PUMA)
    q = rng.uniform(-1, 1, 6)
    feed(s, T0, q, np.zeros(6))
    feed(s, T0 + MS, q, np.ones(6))
    out = feed(s, T0 - 5 * 10**9, q, np.ones(6))                       # 5 s back: a new timeline
    assert isinstance(out, Sample) and not out.estimated and out.qdd == [0.0] * 6
    assert s.stats.clock_resets == 1 and "went back" in said[0]
    assert feed(s, T0 - 5 * 10**9 + MS, q, np.full(6, 2.0)).qdd == pytest.approx([1000.0] * 6)


def test_a_state_beyond_the_limits_is_refused_and_a_model_without_limits_behaves_as_before():
    model = load_model(URDF)
    s = Session(Config(velocity_limit_factor=3.0, position_limit_margin=0.5))
    s.set_model(model)
    names = list(model.joint_names)
    assert isinstance(feed(s, T0, [0.0] * 3, [1.0] * 3, names), Sample)
    out = feed(s, T0 + MS, [0.0] * 3, [0.0, 1e308, 0.0], names)        # the wrist at 1e308 rad/s
    assert isinstance(out, Rejected) and out.reason is Reason.VELOCITY_LIMIT and "j2" in out.detail
    out = feed(s, T0 + 2 * MS, [2.0, 0.0, 0.0], [0.0] * 3, names)
    assert out.reason is Reason.POSITION_LIMIT
    assert s.stats.rejected["velocity_limit"] == 1 and s.stats.rejected["position_limit"] == 1
    s.configure(velocity_limit_factor=0.0, position_limit_margin=-1.0)   # off: as before
    assert isinstance(feed(s, T0 + 3 * MS, [2.0, 0.0, 0.0], [0.0, 13.0, 0.0], names), Sample)
    # the case on a model without limits (PUMA 560 has none): answered, as today
    out = feed(session(), T0, [0.0] * 6, [0.0, 0, 0, 0, 0, 1e308])
    assert isinstance(out, Sample) and all(map(math.isfinite, out.total))


def test_payloads_before_the_model_refused_and_kept(rng):
    s = Session(Config(payload_model="rigid_body"))
    assert s.joint_state(T0, NAMES, [0.0] * 6, [0.0] * 6, T0).reason is Reason.NO_MODEL
    assert s.set_payload(2.0, (0, 0, 0.05), [0.0] * 9, "link_6") is None        # kept for the model
    s.set_model(PUMA)
    assert s.arm.payload[0] == 2.0
    r = s.set_payload(1.0, (0, 0, 0), [0.0] * 9, "world")
    assert r.reason is Reason.PAYLOAD_FRAME and s.arm.payload[0] == 2.0       # the previous one stays
    q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
    out = feed(s, T0, q, qd)
    ref = split_torques(PUMA.with_payload(2.0, com=(0, 0, 0.05), inertia=np.zeros((3, 3))), q, qd, np.zeros(6))
    np.testing.assert_allclose(out.total, ref.total, rtol=1e-12, atol=1e-12)
    with pytest.raises(Rejected):                                            # eq. 18 takes it: fine
        s.configure(payload_model="nonsense")
    assert s.config.payload_model == "rigid_body"


def test_the_config_round_trips_through_bag_metadata():
    c = Config(state_source="reference", command_terms=("inertial", "coriolis"), joint_names=("a", "b"),
               acceleration_cutoff_hz=12.5, clock_reset_after=3, velocity_limit_factor=0.1 + 0.2)
    meta = c.metadata()
    assert all(isinstance(v, str) for v in meta.values())
    assert Config.from_metadata(meta) == c
    assert Config.from_metadata({}) == Config()


class _Recorder:
    wants_split = True
    status = "ok"

    def __init__(self, fail=False):
        self.fail, self.got, self.closed = fail, [], False

    def take(self, sample):
        if self.fail:
            raise RuntimeError("viewer gone")
        self.got.append(sample.t_ns)

    def close(self):
        self.closed = True


def test_a_sink_that_fails_is_dropped_and_the_others_go_on():
    said = []
    sinks = Sinks(log=lambda level, text: said.append((level, text)))
    good, bad = _Recorder(), _Recorder(fail=True)
    assert isinstance(good, Sink)
    sinks.add("bag", good)
    sinks.add("rerun", bad)
    assert sinks.wants_split

    class S:
        t_ns = 5
    sinks.take(S())
    sinks.take(S())
    assert good.got == [5, 5] and bad.closed and sinks.get("rerun") is None
    assert sinks.status("rerun").startswith("error: viewer gone") and said[0][0] == "error"
    sinks.close()
    assert good.closed and not sinks.wants_split and math.isfinite(len(said))


def test_the_joint_state_step_is_replaceable():
    """The contract an assembler of joints split over several messages plugs into: None until a
    state is complete, then (t, q, qd); the rest of the session does not change."""
    class TwoHalves:
        def __init__(self, names):
            self.names, self.got, self.resets = list(names), {}, 0

        def take(self, t_ns, names, position, velocity, t_rx_ns):
            for nm, x, v in zip(names, position, velocity):
                self.got[nm] = (x, v)
            if len(self.got) < len(self.names):
                return None
            q, qd = zip(*(self.got.pop(nm) for nm in self.names))
            return t_ns, list(q), list(qd)

        def reset(self):
            self.resets += 1

    s = Session(Config(), joint_step=TwoHalves)
    s.set_model(PUMA)
    q, qd = [0.1 * k for k in range(6)], [0.2] * 6
    assert s.joint_state(T0, NAMES[:3], q[:3], qd[:3], T0) is None
    out = s.joint_state(T0, NAMES[3:], q[3:], qd[3:], T0)
    assert isinstance(out, Sample) and out.q == q and out.total == OneState(PUMA).total(q, qd, [0.0] * 6)
    s.restart_timeline()
    assert s._joints.resets == 1


def test_the_node_estimate_without_a_model_is_the_sessions(rng):
    """pipeline.estimate.NodeEstimate (the run tables of a node bag) gives the session's q̈ when told
    which states were answered, clock resets and rejected states included."""
    from ledyn_ros.pipeline.estimate import NodeEstimate
    cfg = Config(acceleration_cutoff_hz=30.0, clock_reset_step=1.0)
    s = Session(cfg)
    s.set_model(PUMA)
    est = NodeEstimate(NAMES, cfg)
    t = T0
    for k in range(60):
        t = t - 3 * 10**9 if k == 30 else t + (MS if k % 7 else 2 * MS)
        qd = rng.uniform(-1, 1, 6) * (1e300 if k == 11 else 1.0)          # k = 11: the torques overflow
        out = feed(s, t, rng.uniform(-1, 1, 6), qd)
        if est.last is not None and answered:
            est.answered()
        t_, q, qd_, qdd = est.take(t, NAMES, np.zeros(6), qd)
        assert t_ == t
        answered = isinstance(out, Sample)
        if answered:
            assert qdd == (out.qdd if out.estimated else None)
    assert s.stats.clock_resets == 1 and s.stats.rejected["non_finite"] == 1


# ---- joint_states as robots publish them (pipeline.assembly wired in) ---------------------------
def stream(rng, n=6, k=40, dt=5 * MS):
    """A smooth motion at 200 Hz: stamps, q, qd (exact), qdd (exact)."""
    w, a, ph = rng.uniform(1, 3, n), rng.uniform(0.2, 0.6, n), rng.uniform(0, 6, n)
    t = T0 + dt * np.arange(k)
    s = (t - T0) * 1e-9
    q = a * np.sin(w * s[:, None] + ph)
    qd = a * w * np.cos(w * s[:, None] + ph)
    qdd = -a * w * w * np.sin(w * s[:, None] + ph)
    return t, q, qd, qdd


def test_full_messages_are_answered_bit_for_bit_as_by_the_one_message_step(rng):
    from ledyn_ros.pipeline.joints import FullStates
    old, new = session(acceleration_cutoff_hz=30.0), session(acceleration_cutoff_hz=30.0)
    old._joint_step = FullStates
    old.set_model(PUMA)
    assert not old._assembling and new._assembling
    for k in range(30):
        q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
        t = T0 + k * MS if k != 12 else T0 + 11 * MS                     # one repeat
        a, b = feed(old, t, q, qd), feed(new, t, q, qd)
        if isinstance(a, Sample):
            assert (a.t_ns, a.q, a.qd, a.qdd, a.total, a.output("gravity")) == \
                   (b.t_ns, b.q, b.qd, b.qdd, b.total, b.output("gravity"))
        else:
            assert (a.reason, a.detail) == (b.reason, b.detail)
    assert old.stats.rejected == new.stats.rejected and new.stats.velocity_estimated == 0


def test_positions_only_estimate_velocity_counted_and_said_once(rng):
    said = []
    s = Session(Config(acceleration_cutoff_hz=0.0), log=lambda level, text: said.append((level, text)))
    s.set_model(PUMA)
    t, q, qd, qdd = stream(rng)
    outs = [feed(s, t[k], q[k], []) for k in range(len(t))]
    assert outs[0] is None and all(isinstance(o, Sample) for o in outs[1:])   # the first: taken, not answered
    assert s.stats.velocity_estimated == len(t) - 1 and s.stats.velocity_not_estimated == 1
    assert [lv for lv, text in said if "without velocities" in text] == ["info"]
    # from the 3rd on, q̇ of the parabola through three positions: second order at 5 ms
    err = [np.abs(np.array(o.qd) - qd[k]).max() for k, o in enumerate(outs) if k >= 2]
    assert max(err) < 2e-3
    exact = [split_torques(PUMA, q[k], qd[k], qdd[k]).total for k in range(len(t))]
    rel = [np.linalg.norm(np.array(o.total) - exact[k]) / np.linalg.norm(exact[k])
           for k, o in enumerate(outs) if k >= 5]
    assert np.median(rel) < 0.03
    diag = dict(s.diagnostics())
    assert diag["velocity_estimated"] == str(len(t) - 1)
    # velocities given again: used as given
    out = feed(s, t[-1] + 5 * MS, q[-1], qd[-1])
    assert out.qd == qd[-1].tolist()


def test_parts_give_one_answer_per_state_equal_to_the_full_message(rng):
    full, parts = session(), session()
    t, q, qd, _ = stream(rng, k=10)
    for k in range(len(t)):
        a = feed(full, t[k], q[k], qd[k])
        assert feed(parts, t[k], q[k, :3], qd[k, :3], names=NAMES[:3]) is None
        b = feed(parts, t[k] + (2 * MS if k % 2 else 0), q[k, 3:], [], names=NAMES[3:])   # positions only, 2 ms on
        if k == 0:                      # positions of joints 4-6 only: no earlier one, no answer yet
            assert b is None
            continue
        assert isinstance(b, Sample) and b.q == a.q and b.qd[:3] == a.qd[:3]
        assert b.t_ns == t[k] + (2 * MS if k % 2 else 0)                  # the newest part's stamp
    assert parts.stats.computed == len(t) - 1 and sum(parts.stats.rejected.values()) == 0


def test_a_stale_joint_gives_no_answer_and_is_counted(rng):
    s = session(joint_states_max_skew=0.003)
    q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
    assert feed(s, T0, q[:3], qd[:3], names=NAMES[:3]) is None
    out = feed(s, T0 + 4 * MS, q[3:], qd[3:], names=NAMES[3:])             # 4 ms > 3 ms: gives up
    assert isinstance(out, Rejected) and out.reason is Reason.STALE_JOINT
    assert s.stats.rejected["stale_joint"] == 1 and s.stats.computed == 0
    assert isinstance(feed(s, T0 + 5 * MS, q[:3], qd[:3], names=NAMES[:3]), Sample)   # within 3 ms of 4 ms
    s.configure(joint_states_max_skew=0.0)                                  # at run time: one stamp
    assert s._joints.max_skew_s == 0.0
    assert feed(s, T0 + 10 * MS, q[:3], qd[:3], names=NAMES[:3]) is None
    assert feed(s, T0 + 11 * MS, q[3:], qd[3:], names=NAMES[3:]).reason is Reason.STALE_JOINT


def test_held_joints_take_their_positions_from_their_own_publisher(rng):
    """A chain cut from a tree (tip): the held joint's position comes in a message of its own and moves
    the gravity of the chain; the same total as the core with that joint locked there."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")                                     # h held: said by the loader
        tree, bare = load_model(HELD_TREE), load_model(HELD_TREE, tip="tool")
    assert bare.joint_names == ["torso", "a1", "a2"]
    s = Session(Config())
    s.set_model(bare, tree)
    q, qd = [0.2, 0.3, -0.4], [0.0] * 3
    totals = []
    for k, lift in enumerate((0.0, 0.9)):
        assert feed(s, T0 + 10 * k * MS, [lift], [], names=["h"]) is None         # its own publisher
        out = feed(s, T0 + 10 * k * MS + MS, q, qd, names=["torso", "a1", "a2"])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ref = load_model(HELD_TREE, tip="tool", locked={"h": lift})
        np.testing.assert_allclose(out.total, split_torques(ref, np.array(q), np.zeros(3), np.zeros(3)).total,
                                   rtol=1e-12, atol=1e-12)
        totals.append(out.total)
    assert abs(totals[0][0] - totals[1][0]) > 1e-2                          # the head moved the torso's gravity


HELD_TREE = """<robot name="torso_arm">
  <link name="base"/>
  <link name="torso_l"><inertial><mass value="5"/><origin xyz="0 0 0.2"/>
    <inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="l1"><inertial><mass value="2"/><origin xyz="0.2 0 0"/>
    <inertia ixx="0.01" iyy="0.02" izz="0.02" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="l2"><inertial><mass value="1"/><origin xyz="0.15 0 0"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="tool"/>
  <link name="head"><inertial><mass value="1"/><origin xyz="0.1 0 0.1"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="torso" type="revolute"><parent link="base"/><child link="torso_l"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="100" velocity="2"/></joint>
  <joint name="a1" type="revolute"><parent link="torso_l"/><child link="l1"/><origin xyz="0 0 0.4"/>
    <axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="100" velocity="3"/></joint>
  <joint name="a2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0.4 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="100" velocity="3"/></joint>
  <joint name="t" type="fixed"><parent link="l2"/><child link="tool"/><origin xyz="0.3 0 0"/></joint>
  <joint name="h" type="revolute"><parent link="torso_l"/><child link="head"/><origin xyz="0 0 0.5"/>
    <axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="10" velocity="2"/></joint>
</robot>"""


def test_a_wrong_joint_name_is_said_until_every_joint_was_named_and_wrapped_angles_unwrap():
    s = session()
    names = list(NAMES)
    names[2] = "elbow"                                                     # a misspelt joint
    out = feed(s, T0, [0.0] * 6, [0.0] * 6, names=names)
    assert out.reason is Reason.UNKNOWN_JOINT and "elbow" in out.detail
    # PUMA 560's joints have no limits: continuous, a position published wrapped to (-π, π]
    # crosses ±π without a jump in the estimated q̇
    w = 2.0                                                                 # rad/s on joint 6
    outs = []
    for k in range(12):
        a = math.pi - 0.02 + w * k * 5e-3
        q = [0.1, 0.2, 0.3, 0.4, 0.5, math.atan2(math.sin(a), math.cos(a))]
        outs.append(feed(s, T0 + MS + k * 5 * MS, q, []))
    assert outs[0] is None
    assert all(isinstance(o, Sample) and o.qd[5] == pytest.approx(w, rel=1e-6) for o in outs[1:])


FV, FC = (0.5, 0.4, 0.3, 0.05, 0.04, 0.03), (1.25, 1.0, 0.75, 0.2, 0.15, 0.1)


def puma_with_friction(fv=FV, fc=FC):
    """PUMA's URDF with a ``<dynamics damping friction>`` in each joint, loaded."""
    m = load_model(puma_friction_urdf(fv, fc))
    assert m.has_friction and [m.joints[i].friction for i in m.coordinates] == list(fc)
    return m


def puma_friction_urdf(fv=FV, fc=FC) -> str:
    """PUMA's URDF with a ``<dynamics damping friction>`` in each joint."""
    import re
    from ledyn_ros.dynamics.urdf_export import to_urdf
    k = iter(range(6))

    def add(match):
        i = next(k)
        return match.group(1) + f'<dynamics damping="{fv[i]!r}" friction="{fc[i]!r}"/></joint>'
    text, count = re.subn(r'(<joint name="[^"]*" type="revolute">.*?)</joint>', add, to_urdf(PUMA), flags=re.S)
    assert count == 6
    return text


def test_the_friction_part_is_the_cores_and_joins_the_command_when_named(rng):
    model = puma_with_friction()
    s = Session(Config(command_terms=("coriolis", "gravity", "friction")))
    assert s.set_model(model) is None
    bare = session(command_terms=("coriolis", "gravity"))           # the same arm without friction
    for k in range(12):
        q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
        if k == 3:
            qd[[1, 4]] = 0.0                                          # at rest: no Coulomb term
        if k == 4:
            qd[2] = -0.0
        out, plain = feed(s, T0 + k * MS, q, qd), feed(bare, T0 + k * MS, q, qd)
        fr = model.friction_torque(qd)
        assert out.output("friction") == fr.tolist()                   # bit for bit, the core's
        assert np.array_equal(np.signbit(out.output("friction")), np.signbit(fr))
        if k == 3:
            assert out.output("friction")[1] == 0.0
        # F of eq. (2) and its split stay friction-free: the same floats as the model without it
        assert out.total == plain.total and out.parts == plain.parts
        assert out.output("coriolis_error") == plain.output("coriolis_error")
        assert out.output("effort_command") == [c + g + f for c, g, f in
                                                zip(out.parts.coriolis, out.parts.gravity, fr.tolist())]
        assert plain.output("friction") == [0.0] * 6                   # no <dynamics>: zeros
        assert plain.output("effort_command") == [c + g for c, g in zip(plain.parts.coriolis, plain.parts.gravity)]


def test_friction_is_computed_on_demand_and_once(rng):
    s = Session(Config())
    s.set_model(puma_with_friction())
    out = feed(s, T0, rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6))
    assert out._friction is None                                       # nobody asked yet
    first = out.output("friction")
    assert "friction" not in out.outputs() and out._friction is first     # only for its readers
    assert out.friction() is first and out.output("friction") is first
