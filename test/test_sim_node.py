"""sim_arm and trajectory_publisher as their own processes over real rclpy / Fast DDS (loopback).

No timing is asserted except the clean exit: the achieved rate is read and reported, never checked.
"""
import math
import signal
import time
import uuid

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import InertiaStamped
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from ledyn_ros.dynamics import load_model, split_torques
from ledyn_ros.experiments.supervisor import command
from ledyn_ros.ros import qos
from ledyn_ros.ros.conversions import reference_msg
from node_support import NodeProcess

pytestmark = pytest.mark.timeout(300)
MODEL = load_model("puma560")
NAMES = MODEL.joint_names
START_TIMEOUT = 60.0


def Proc(executable, *ros_args, ns):
    """``executable`` (sim_arm, trajectory_publisher) in namespace ``ns``, as the node tests run theirs."""
    return NodeProcess(*ros_args, ns=ns, cmd=command(executable))


class Client:
    def __init__(self, ns):
        self.ns = ns
        self.node = rclpy.create_node("sim_test_client_" + uuid.uuid4().hex[:6], namespace=ns)
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self.js, self.err, self.diag = [], [], {}
        self.node.create_subscription(JointState, f"{ns}/joint_states", self.js.append, qos.JOINT_STATES)
        self.node.create_subscription(JointState, f"{ns}/sim_arm/tracking_error", self.err.append, 10)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)
        self.pub_ff = self.node.create_publisher(Float64MultiArray, f"{ns}/effort_command", qos.OUTPUT)
        self.pub_ref = self.node.create_publisher(JointTrajectory, f"{ns}/reference", qos.REFERENCE)
        # the sim's own payload topic; the node's `payload` is another one, which the sim never takes
        self.pub_payload = self.node.create_publisher(InertiaStamped, f"{ns}/sim_arm/payload", qos.PAYLOAD)
        self.pub_node_payload = self.node.create_publisher(InertiaStamped, f"{ns}/payload", qos.PAYLOAD)

    def _on_diag(self, msg):
        for st in msg.status:
            if st.name.startswith(f"{self.ns}/sim_arm:"):
                self.diag = {kv.key: kv.value for kv in st.values}

    def spin_until(self, cond, timeout=20.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.02)
            if cond():
                return True
        return False

    def ff(self, values):
        m = Float64MultiArray()
        m.data = [float(v) for v in values]
        self.pub_ff.publish(m)

    def payload(self, mass, com=(0, 0, 0), inertia=np.zeros((3, 3)), frame="link_6", pub=None):
        m = InertiaStamped()
        m.header.frame_id = frame
        m.inertia.m = float(mass)
        m.inertia.com.x, m.inertia.com.y, m.inertia.com.z = (float(c) for c in com)
        I = np.asarray(inertia, float)
        m.inertia.ixx, m.inertia.ixy, m.inertia.ixz = I[0, 0], I[0, 1], I[0, 2]
        m.inertia.iyy, m.inertia.iyz, m.inertia.izz = I[1, 1], I[1, 2], I[2, 2]
        (pub or self.pub_payload).publish(m)

    def rejected(self, key):
        return int(self.diag.get(f"rejected_{key}", 0))

    def close(self):
        self.node.destroy_node()


@pytest.fixture(scope="module")
def sim():
    if not rclpy.ok():
        rclpy.init()
    ns = "/s" + uuid.uuid4().hex[:10]
    proc = Proc("sim_arm", "-p", "model:=puma560", "-p", "publish_rate:=200.0",
                "-p", "status_period:=0.25", "-p", "feedforward_timeout:=60.0", "-p", "warn_period:=0.0",
                ns=ns)
    client = Client(ns)
    try:
        assert client.spin_until(lambda: client.js and client.diag, START_TIMEOUT), proc.log()
        yield proc, client
    finally:
        client.close()
        proc.stop()


def test_joint_states_and_diagnostics(sim):
    proc, client = sim
    n0 = len(client.js)
    assert client.spin_until(lambda: len(client.js) > n0 + 20)
    m = client.js[-1]
    assert list(m.name) == NAMES
    assert len(m.position) == len(m.velocity) == len(m.effort) == 6
    assert all(math.isfinite(v) for v in list(m.position) + list(m.velocity) + list(m.effort))
    stamps = [s.header.stamp.sec * 10**9 + s.header.stamp.nanosec for s in client.js[-20:]]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    rate = float(client.diag["publish_rate_achieved_hz"])
    print(f"sim_arm achieved {rate:.1f} Hz of 200 Hz, real-time factor {client.diag['real_time_factor']}")
    assert rate > 0 and float(client.diag["publish_rate_target_hz"]) == 200.0
    # effort is the applied force: with no feed-forward yet, the PD alone holds the arm up
    assert abs(m.effort[1]) > 1.0


def _steady_error(client, settle=1.5):
    """Wait ``settle`` seconds of simulated time for the tracking error to settle (the sim publishes one
    sample per step, so that is a count of samples; a loaded machine runs the sim slower than the wall
    clock); returns the last q_ref - q and the drift over the last five samples."""
    assert client.spin_until(lambda: len(client.err) > 5 and "publish_rate_target_hz" in client.diag)
    want = len(client.err) + int(settle * float(client.diag["publish_rate_target_hz"]))
    assert client.spin_until(lambda: len(client.err) >= want, timeout=120.0)
    tail = [np.array(m.position) for m in client.err[-5:]]
    return tail[-1], max(np.abs(a - b).max() for a, b in zip(tail, tail[1:]))


def test_payload_is_carried_gravity_feedforward_from_the_core(sim):
    """With the core's gravity of the loaded arm as feed-forward, MuJoCo's loaded arm sits exactly on
    its reference; with the bare arm's gravity it sags until the PD makes up the rest:
    Kp e + G_bare(q0) = G_loaded(q) at the posture q it settles in."""
    proc, client = sim
    q0 = np.zeros(6)
    inertia = np.diag([2e-3, 3e-3, 4e-3])
    loaded = MODEL.with_payload(1.5, com=(0.02, 0.0, 0.1), inertia=inertia)
    g_loaded = split_torques(loaded, q0, np.zeros(6), np.zeros(6)).gravity
    g_bare = split_torques(MODEL, q0, np.zeros(6), np.zeros(6)).gravity
    client.payload(3.0, pub=client.pub_node_payload)               # the node's topic: not the sim's
    client.payload(1.5, (0.02, 0.0, 0.1), inertia)
    assert client.spin_until(lambda: client.diag.get("payload_kg") == "1.5"), proc.log()
    assert client.diag["payload_com_m"] == "0.02 0.0 0.1"
    client.spin_until(lambda: False, 1.0)
    assert client.diag.get("payload_kg") == "1.5" and "received_payload" in client.diag
    for _ in range(3):
        client.ff(g_loaded)
        client.spin_until(lambda: False, 0.05)
    e, drift = _steady_error(client)
    assert np.abs(e).max() < 1e-6 and drift < 1e-7, e
    kp = np.array(eval(client.diag["kp"]))                        # the sim's gains after the payload
    client.ff(g_bare)
    e, drift = _steady_error(client, settle=2.0)
    assert np.abs(e).max() > 1e-3                                   # the payload matters
    q = np.array(client.js[-1].position)
    g_at_q = split_torques(loaded, q, np.zeros(6), np.zeros(6)).gravity
    assert np.allclose(kp * e + g_bare, g_at_q, rtol=1e-4, atol=1e-6), (kp * e + g_bare, g_at_q)
    assert np.allclose(np.array(client.js[-1].effort), g_at_q, rtol=1e-4, atol=1e-6)   # effort = applied


def test_bad_commands_are_rejected_counted_and_survived(sim):
    proc, client = sim
    before = dict(client.diag)
    client.ff([1.0, 2.0])                                           # wrong length
    client.ff([float("nan")] * 6)                                   # NaN
    ref = reference_msg(["joint_1", "joint_2"], [0.1, 0.2], [0, 0], [0, 0], 0)   # joints missing
    client.pub_ref.publish(ref)
    ref = reference_msg(NAMES, [float("nan")] * 6, [0] * 6, [0] * 6, 0)
    client.pub_ref.publish(ref)
    empty = JointTrajectory()
    empty.joint_names = NAMES
    client.pub_ref.publish(empty)                                   # no points
    # the payload topic keeps only the current value (depth 1, latched): one at a time
    for bad in (dict(mass=1.0, frame="base_link"), dict(mass=-1.0)):   # wrong frame, negative mass
        got = int(client.diag.get("received_payload", 0))
        client.payload(**bad)
        assert client.spin_until(lambda: int(client.diag.get("received_payload", 0)) > got)

    def counted():
        return (client.rejected("feedforward_length") > int(before.get("rejected_feedforward_length", 0))
                and client.rejected("feedforward_nonfinite") >= 1 and client.rejected("reference_names") >= 1
                and client.rejected("reference_nonfinite") >= 1 and client.rejected("reference_empty") >= 1
                and client.rejected("payload_frame") >= 1 and client.rejected("payload") >= 1)
    assert client.spin_until(counted, 20.0), {k: v for k, v in client.diag.items() if "rej" in k or "rec" in k}
    assert proc.alive()
    assert client.diag.get("payload_kg") == "1.5"                   # the last good payload stays
    assert "rejected (feedforward_length" in proc.log()              # a warning names the reason
    # and the next good command is taken
    n0 = len(client.err)
    client.ff(np.full(6, 0.25))
    assert client.spin_until(lambda: len(client.err) > n0 + 5 and np.allclose(client.err[-1].effort, 0.25))


def test_reference_is_followed(sim):
    proc, client = sim
    q = np.array([0.1, -0.2, 0.15, 0.05, -0.1, 0.2])
    g = split_torques(MODEL.with_payload(1.5, com=(0.02, 0.0, 0.1), inertia=np.diag([2e-3, 3e-3, 4e-3])),
                      q, np.zeros(6), np.zeros(6)).gravity
    client.ff(g)
    client.pub_ref.publish(reference_msg(NAMES[::-1], q[::-1], np.zeros(6), np.zeros(6), 0))  # any order
    client.spin_until(lambda: False, 2.5)
    assert client.spin_until(lambda: len(client.js) > 0)
    assert np.allclose(np.array(client.js[-1].position), q, atol=1e-5)


def _start_and_wait(*args, ns=None):
    ns = ns or "/s" + uuid.uuid4().hex[:10]
    proc = Proc("sim_arm", "-p", "model:=planar2", "-p", "publish_rate:=100.0", *args, ns=ns)
    return proc, ns


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_clean_exit_on_signal(sig):
    if not rclpy.ok():
        rclpy.init()
    proc, ns = _start_and_wait()
    client = Client(ns)
    try:
        assert client.spin_until(lambda: len(client.js) > 5, START_TIMEOUT), proc.log()
    finally:
        client.close()
    rc, took = proc.stop(sig)
    print(f"sim_arm exit on {sig.name}: rc={rc} in {took:.3f} s")
    assert rc == 0, proc.log()            # its own exit: proc.stop escalates only after 20 s
    assert "Traceback" not in proc.log()


@pytest.mark.parametrize("args,word", [(("-p", "model:=no_such_arm"), "model"),
                                       (("-p", "integrator:=verlet"), "integrator"),
                                       (("-p", "kp:=[1.0, 2.0, 3.0]"), "kp"),
                                       (("-p", "timestep:=-1.0"), "timestep"),
                                       (("-p", "clock:=moon"), "clock"),
                                       (("-p", "payload_at:=[1.0]"), "payload_at"),           # and no mass
                                       (("-p", "payload_mass:=1.0", "-p", "payload_at:=[2.0, 1.0]"), "payload_at"),
                                       (("-p", "payload_mass:=1.0", "-p", "payload_com:=[0.1]"), "payload_com"),
                                       (("-p", "payload_mass:=1.0", "-p", "payload_inertia:=[1.0, 0.0, 0.0, 0.0, 0.0, 0.0]"),
                                        "payload_inertia")])
def test_bad_startup_parameter_exits_naming_it(args, word):
    proc, _ = _start_and_wait(*args)
    rc = proc.proc.wait(timeout=60.0)            # exits by itself
    assert rc == 2 and word in proc.log() and "Traceback" not in proc.log(), proc.log()


def test_rerun_save_records_the_sim(tmp_path):
    from rerun_support import read_scalars
    if not rclpy.ok():
        rclpy.init()
    rrd = tmp_path / "sim.rrd"
    proc, ns = _start_and_wait("-p", f"rerun:=save:{rrd}")
    client = Client(ns)
    try:
        assert client.spin_until(lambda: len(client.js) > 30, START_TIMEOUT), proc.log()
    finally:
        client.close()
    rc, _ = proc.stop(timeout=30.0)
    assert rc == 0, proc.log()
    series = read_scalars(rrd)
    q = [k for k in series if k.startswith("/sim/") or k.startswith("sim/")]
    assert q, list(series)
    key = next(k for k in q if k.endswith("shoulder/q"))
    stamps, values = series[key]
    assert len(values) > 20 and np.all(np.isfinite(values)) and np.all(np.diff(stamps) > 0)


# ---- trajectory_publisher ---------------------------------------------------------------------
def test_trajectory_publisher_and_speed_change():
    """With no ramp, every point satisfies q̈ = -(2π f s)² (q - home): the speed scale is in the data."""
    from ledyn_ros.sim.trajectory import SinusoidTrajectory
    if not rclpy.ok():
        rclpy.init()
    ns = "/s" + uuid.uuid4().hex[:10]
    proc = Proc("trajectory_publisher", "-p", "model:=stanford", "-p", "rate:=50.0",
                "-p", "ramp_time:=0.0", "-p", "speed_scale:=2.0", ns=ns)
    node = rclpy.create_node("traj_test_" + uuid.uuid4().hex[:6], namespace=ns)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    got = []
    node.create_subscription(JointTrajectory, f"{ns}/reference", got.append, qos.REFERENCE)
    robot = load_model("stanford")
    ref = SinusoidTrajectory(robot)

    def spin_until(cond, timeout=START_TIMEOUT):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)
            if cond():
                return True
        return False

    def check(msgs, s):
        for m in msgs:
            assert list(m.joint_names) == robot.joint_names and len(m.points) == 1
            p = m.points[0]
            q, qd, qdd = (np.array(x) for x in (p.positions, p.velocities, p.accelerations))
            w = 2 * np.pi * ref.frequency * s
            assert np.allclose(qdd, -w * w * (q - ref.home), atol=1e-9)
            assert np.allclose(((q - ref.home) / ref.amplitude) ** 2 + (qd / (ref.amplitude * w)) ** 2, 1.0)
            assert 0.305 <= q[2] <= 1.27                               # the prismatic joint, metres

    try:
        assert spin_until(lambda: len(got) > 10), proc.log()
        check(got[-10:], 2.0)
        cli = node.create_client(SetParameters, f"{ns}/trajectory_publisher/set_parameters")
        assert cli.wait_for_service(timeout_sec=30.0)
        for value, ok in ((-1.0, False), (3.0, True)):
            fut = cli.call_async(SetParameters.Request(parameters=[
                Parameter("speed_scale", Parameter.Type.DOUBLE, value).to_parameter_msg()]))
            assert spin_until(fut.done, 30.0)
            assert fut.result().results[0].successful is ok
        n0 = len(got)
        assert spin_until(lambda: len(got) > n0 + 10)
        check(got[-5:], 3.0)
        stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got]
        assert all(b > a for a, b in zip(stamps, stamps[1:]))
    finally:
        node.destroy_node()
        rc, _ = proc.stop()
    assert rc == 0, proc.log()


def test_sim_clock_mode_publishes_clock_with_the_state_stamps():
    from rosgraph_msgs.msg import Clock
    if not rclpy.ok():
        rclpy.init()
    proc, ns = _start_and_wait("-p", "clock:=sim", "-p", "real_time_factor:=0.5")
    client = Client(ns)
    clocks = []
    client.node.create_subscription(Clock, f"{ns}/clock", clocks.append, 2000)     # a deep queue: 200 Hz
    try:
        def instants():
            c = {m.clock.sec * 10**9 + m.clock.nanosec for m in clocks}
            return c, [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in client.js]
        # the same instants: more than 10 of them in both (under load this client's /clock
        # subscription was seen to match 0.3 s after its joint_states one, so wait for them)
        assert client.spin_until(lambda: len(instants()[0] & set(instants()[1])) > 10, START_TIMEOUT), proc.log()
        c, s = instants()
        # on the 100 Hz grid of sim time (a best-effort sample may be missing, never a slip)
        assert all(b > a and abs((b - a + 5_000_000) % 10_000_000 - 5_000_000) < 1000
                   for a, b in zip(s[-10:], s[-9:]))
    finally:
        client.close()
        rc, _ = proc.stop()
    assert rc == 0


def test_clock_rate_sets_the_clock_grid_apart_from_the_states():
    """clock_rate (issue 27): /clock on its own grid of sim time (here 50 Hz beside 100 Hz states),
    every tick a state's stamp; the tracking error of the published states in the diagnostics."""
    from rosgraph_msgs.msg import Clock
    if not rclpy.ok():
        rclpy.init()
    proc, ns = _start_and_wait("-p", "clock:=sim", "-p", "clock_rate:=50.0", "-p", "status_period:=0.25")
    client = Client(ns)
    clocks = []
    client.node.create_subscription(Clock, f"{ns}/clock", clocks.append, 2000)     # a deep queue: 200 Hz
    try:
        assert client.spin_until(lambda: len(clocks) > 15 and len(client.js) > 30, START_TIMEOUT), proc.log()
        c = [m.clock.sec * 10**9 + m.clock.nanosec for m in clocks]
        s = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in client.js}
        assert all(b > a and abs((b - a + 10_000_000) % 20_000_000 - 10_000_000) < 1000
                   for a, b in zip(c[-10:], c[-9:]))                     # a 20 ms grid (reliable: none lost)
        assert len(set(c) & s) >= 5                                      # the same instants as states
        assert client.spin_until(lambda: int(client.diag.get("tracking_error_samples", 0)) > 0)
        d = client.diag
        rms, peak = float(d["tracking_error_rms_rad"]), float(d["tracking_error_max_rad"])
        assert int(d["tracking_error_samples"]) % 2 == 0                 # whole states of planar2 (2 joints)
        assert 0.0 <= rms <= peak and math.isfinite(peak)
        assert float(d["wall_time_s"]) > 0 and float(d["sim_time_s"]) > 0
    finally:
        client.close()
        rc, _ = proc.stop()
    assert rc == 0


def test_trajectory_publisher_follows_the_sim_clock():
    """With use_sim_time the reference goes out at `rate` Hz of the sim's time, on its clock ticks,
    stamped with them — whatever the real-time factor (here the sim at half real time)."""
    from rosgraph_msgs.msg import Clock
    if not rclpy.ok():
        rclpy.init()
    proc, ns = _start_and_wait("-p", "clock:=sim", "-p", "real_time_factor:=0.5", "-p", "clock_rate:=200.0")
    traj = Proc("trajectory_publisher", "-p", "model:=planar2", "-p", "rate:=100.0", "-p", "use_sim_time:=true",
                "-r", f"/clock:={ns}/clock", ns=ns)
    client = Client(ns)
    got, clocks = [], []
    client.node.create_subscription(JointTrajectory, f"{ns}/reference", got.append, qos.REFERENCE)
    client.node.create_subscription(Clock, f"{ns}/clock", clocks.append, 2000)     # a deep queue: 200 Hz
    try:
        assert client.spin_until(lambda: len(got) > 30, START_TIMEOUT), traj.log() + proc.log()
        st = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got[-21:]]
        # 100 Hz of sim time: each point on the first tick (5 ms apart) at or after its 10 ms grid
        # point, so most 10 ms after the last; more after ticks lost on a loaded machine (rclpy's
        # time source keeps one, best effort), 5 ms after a late one
        gaps = [b - a for a, b in zip(st, st[1:])]
        assert all(g > 0 and g % 5_000_000 == 0 for g in gaps), gaps
        assert sorted(gaps)[len(gaps) // 2] == 10_000_000, gaps
        def ticks():
            return {m.clock.sec * 10**9 + m.clock.nanosec for m in clocks}
        # stamped with clock ticks: on the sim's 5 ms grid, the phase of the ticks this client got, and
        # none later than one it got (the ticks may come in here after the points made of them).
        # Not looked up one by one: /clock is best effort, and under load this client's /clock
        # subscription was seen to match a second after the points it takes had been made
        assert client.spin_until(lambda: bool(clocks) and max(ticks()) >= st[-1], 10.0), (st[-1], len(clocks))
        phase = {t % 5_000_000 for t in ticks()}
        assert len(phase) == 1 and {s % 5_000_000 for s in st} == phase, (phase, st)
    finally:
        client.close()
        traj.stop()
        rc, _ = proc.stop()
    assert rc == 0


def test_a_sim_that_stays_behind_warns_once_saying_what_to_change():
    from ledyn_ros.ros import sim_arm_node

    class Log:
        def __init__(self):
            self.lines = []

        def warning(self, text):
            self.lines.append(text)

    node = sim_arm_node.SimArmNode.__new__(sim_arm_node.SimArmNode)   # only what _watch_rtf reads
    log = Log()
    node.get_logger = lambda: log
    node.real_time_factor, node.period, node.pub_period, node.clock_mode = 1.0, 1e-3, 1e-3, "sim"
    node._periods, node._slow_s, node._slow_sum, node._warned_slow = 0, 0.0, 0.0, False
    for rtf in [0.1, 0.5, 0.5, 0.5, 0.5, 1.0, 0.5, 0.5, 0.5, 0.5]:   # start-up, then 4 s slow, recovered
        node._watch_rtf(rtf, 1.0)
    assert log.lines == []
    node._watch_rtf(0.6, 1.0)                                       # the 5th second slow in a row
    assert len(log.lines) == 1
    assert "real-time factor 0.52 for 5 s" in log.lines[0] and "publish_rate" in log.lines[0]
    for _ in range(20):
        node._watch_rtf(0.3, 1.0)
    assert len(log.lines) == 1                                      # once


def test_payload_parameters_pick_up_and_put_down_at_their_sim_times():
    """The sim's own payload from parameters: nothing before payload_at[0], carried (at its COM, the
    gains unchanged) until payload_at[1], then nothing; the effort it publishes is what holds it."""
    if not rclpy.ok():
        rclpy.init()
    ns = "/s" + uuid.uuid4().hex[:10]
    proc = Proc("sim_arm", "-p", "model:=puma560", "-p", "publish_rate:=200.0", "-p", "status_period:=0.1",
                "-p", "payload_mass:=2.0", "-p", "payload_com:=[0.0, 0.01, 0.05]", "-p", "payload_at:=[3.0, 4.0]",
                ns=ns)
    client = Client(ns)
    seen = []                                     # (sim time, payload_kg, kp) of each status

    def record():
        d = client.diag
        if d and (not seen or seen[-1][0] != d["sim_time_s"]):
            seen.append((float(d["sim_time_s"]), d["payload_kg"], d["kp"], d["payload_changes"],
                         d["payload_com_m"]))
        return bool(seen) and seen[-1][0] > 4.6
    try:
        assert client.spin_until(record, START_TIMEOUT + 60), proc.log()
    finally:
        client.close()
        rc, _ = proc.stop()
    assert rc == 0, proc.log()
    before = [s for s in seen if s[0] < 2.95]       # (3 s before the pick-up: this client's discovery)
    held = [s for s in seen if 3.05 < s[0] < 3.95]
    after = [s for s in seen if s[0] > 4.05]
    assert before and held and after, seen
    assert {s[1] for s in before} == {"0.0"} and {s[3] for s in before} == {"0"}
    assert {s[1] for s in held} == {"2.0"} and {s[4] for s in held} == {"0.0 0.01 0.05"}
    assert {s[1] for s in after} == {"0.0"} and {s[3] for s in after} == {"2"}
    # the same gains throughout: those of the arm carrying the 2 kg (the bare wrist's would not hold it)
    assert len({s[2] for s in seen}) == 1 and seen[0][2] != _bare_gains()
    assert "picked up 2.0 kg" in proc.log() and "put the payload down" in proc.log()


def _bare_gains() -> str:
    """The bare PUMA 560's derived gains as the sim's diagnostics show them."""
    from ledyn_ros.sim import SimArm, build_sim_model, default_home
    return str(np.round(SimArm(build_sim_model(MODEL), q0=default_home(MODEL)).kp, 6).tolist())
