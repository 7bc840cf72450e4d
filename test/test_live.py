"""The live loop as a user wires it: the commands doc/sim.md shows (three processes, and
``ledyn_live``), run as written for ~10 s with this test's own subscriber: no divergence, the node
answers at least 99 % of the states that drive it, the arm tracks within a stated bound; ledyn_live
stops cleanly after --duration and on Ctrl-C, names a process that dies, refuses bad arguments;
launch/live.launch.py names only executables, parameters and topics that exist."""
from __future__ import annotations

import ast
import math
import os
import runpy
import shlex
import signal
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import psutil
import pytest

from ledyn_ros.bags import topics
from ledyn_ros.executables import EXECUTABLES
from ledyn_ros.experiments.live import plan
from ledyn_ros.experiments.supervisor import Supervisor
from ledyn_ros.ros.params import SPECS
from test_doc_commands import doc_block

pytestmark = pytest.mark.timeout(400)
ROOT = Path(__file__).resolve().parents[1]
RUN_S = 10.0
ANSWERED = 0.99               # share of the driving states the node answers
# q_ref − q over every joint and sample once the feed-forward flows: the loop holds. Measured here:
# RMS 5e-3 .. 4e-2 rad, max 0.07 .. 0.56 rad (the latter with the machine so loaded that the sim ran at
# a quarter of real time and the feed-forward went stale); an unstable wiring leaves this far behind
# (all three parts from joint_states with the wall clock: 16 rad within 5 s)
TRACKING_RMS_RAD = 0.1
TRACKING_MAX_RAD = 1.0
START_TIMEOUT = 120.0         # 2 busy cores: the node compiles its kernels at start-up


def shell_env():
    return dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
                PYTHONUNBUFFERED="1")


class Watch:
    """This test's own subscriber: the node's and the sim's diagnostics, the sim's tracking error."""

    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState

        from ledyn_ros.ros import qos
        self.rclpy = rclpy
        if not rclpy.ok():
            rclpy.init()
        self.node = rclpy.create_node("test_live_watch")
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self.diag, self.errors, self.ff_seen = {}, [], False
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, qos.DIAGNOSTICS)
        self.node.create_subscription(JointState, "/sim_arm/tracking_error", self._on_error, qos.OUTPUT)

    def _on_diag(self, msg):
        for st in msg.status:
            for who in ("inverse_dynamics", "sim_arm"):
                if st.name.startswith(f"/{who}:"):
                    self.diag[who] = {kv.key: kv.value for kv in st.values}

    def _on_error(self, msg):
        if any(f != 0.0 for f in msg.effort):          # the node's feed-forward reaches the arm
            self.ff_seen = True
        if self.ff_seen:
            self.errors.append(list(msg.position))

    def spin(self, seconds, until=None):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.05)
            if until is not None and until():
                return True
        return False

    def close(self):
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def check_the_loop(watch: Watch, alive) -> dict:
    """Wait for the feed-forward, watch RUN_S seconds, check the three criteria; the numbers."""
    up = watch.spin(START_TIMEOUT, until=lambda: not alive() or (watch.ff_seen and "inverse_dynamics" in watch.diag))
    assert alive(), "a process of the loop exited during start-up"
    assert up, f"no feed-forward reached the arm within {START_TIMEOUT} s: {watch.diag}"
    node0 = dict(watch.diag["inverse_dynamics"])
    watch.errors.clear()
    watch.spin(RUN_S, until=lambda: not alive())
    assert alive(), "a process of the loop exited"
    watch.spin(3.0)                                  # the diagnostics of the last period
    node, sim = watch.diag["inverse_dynamics"], watch.diag["sim_arm"]
    src = node["state_source"]
    assert src == "reference"
    received = int(node[f"received.{src}"]) - int(node0[f"received.{src}"])
    computed = int(node["computed_total"]) - int(node0["computed_total"])
    errs = [e for row in watch.errors for e in row]
    rms = math.sqrt(sum(e * e for e in errs) / len(errs))
    worst = max(abs(e) for e in errs)
    figures = dict(divergences=int(sim["divergences"]), received=received, computed=computed, rms=rms,
                   max=worst, samples=len(watch.errors), rtf=sim["real_time_factor"])
    print(f"live loop: {figures}")
    assert figures["divergences"] == 0, figures
    assert received > 100 and computed >= ANSWERED * received, figures
    assert len(watch.errors) > 100, figures
    assert rms < TRACKING_RMS_RAD and worst < TRACKING_MAX_RAD, figures
    return figures


@pytest.fixture
def ros():
    if os.environ.get("LEDYN_IN_NETNS") != "1":
        pytest.fail("ROS tests start rclpy: run them inside scripts/netns-run (make test)")
    watch = Watch()
    yield watch
    watch.close()


# ---- the documented commands -------------------------------------------------------------------
def test_the_documented_three_commands_are_the_plan():
    """doc/sim.md shows exactly the processes ledyn_live and the launch file start."""
    block = doc_block("doc/sim.md", "-p use_sim_time:=true &")
    assert block.options == {"by": "test_live.py"}
    assert [c.rstrip(" &") for c in block.commands if not c.startswith("wait")] == \
        [p.command_line() for p in plan()]


def test_the_documented_wiring_runs_stably_and_tracks(ros, tmp_path):
    block = doc_block("doc/sim.md", "-p use_sim_time:=true &")
    sup = Supervisor(tmp_path / "logs", env=shell_env(), cwd=ROOT)
    try:
        # each command as written, by bash, all at once (the doc's three terminals)
        started = [sup.start(f"doc_{k}", ["bash", "-c", f"exec {c.rstrip(' &')}"])
                   for k, c in enumerate(c for c in block.commands if not c.startswith("wait"))]
        check_the_loop(ros, lambda: all(c.alive() for c in started))
    finally:
        codes = sup.close()
    assert all(rc == 0 for rc in codes.values()), (codes, [c.tail() for c in sup.children])


def test_ledyn_live_as_documented_runs_stably_and_stops_by_itself(ros, tmp_path):
    block = doc_block("doc/sim.md", "ledyn_live --model")
    assert block.options == {"by": "test_live.py"}
    (command,) = block.commands
    assert "--duration" in command
    duration = float(shlex.split(command)[shlex.split(command).index("--duration") + 1])
    assert duration >= RUN_S + 20, "the documented run must leave time for start-up and the watch"
    proc = live_proc(["bash", "-c", f"exec {command} --out {tmp_path / 'out'}"])
    check_the_loop(ros, lambda: proc.poll() is None)
    out, _ = proc.communicate(timeout=duration + 60)
    assert proc.returncode == 0, out
    for name in ("sim_arm", "inverse_dynamics", "trajectory_publisher"):
        assert f"started {name} (pid" in out, out
    assert "stopped cleanly" in out and "tracking error RMS" in out, out


# ---- ledyn_live's exits ----------------------------------------------------------------------------
_LIVE: list = []


def live_proc(argv) -> subprocess.Popen:
    """ledyn_live started by a test; stopped (with every process below it) after the test, whatever
    happened: a leftover loop in the root namespace would disturb the tests after it."""
    proc = subprocess.Popen(argv, cwd=ROOT, env=shell_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    _LIVE.append(proc)
    return proc


@pytest.fixture(autouse=True)
def no_loop_left_behind():
    yield
    while _LIVE:
        proc = _LIVE.pop()
        try:
            below = psutil.Process(proc.pid).children(recursive=True)
        except psutil.Error:
            below = []
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)             # ledyn_live stops its children itself
            try:
                proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()
        for p in below:
            try:
                p.kill()
            except psutil.Error:
                pass


def start_live(tmp_path, *args):
    return live_proc([sys.executable, "-m", "ledyn_ros.experiments.live", "--out", str(tmp_path / "out"), *args])


def wait_ready(tmp_path, timeout=START_TIMEOUT):
    """Until ledyn_live's three processes have started (each has logged; the node is ready)."""
    logs = {n: tmp_path / "out" / f"{n}.log" for n in ("sim_arm", "inverse_dynamics", "trajectory_publisher")}
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        text = {n: p.read_text(errors="replace") if p.exists() else "" for n, p in logs.items()}
        if all(text.values()) and "ready:" in text["inverse_dynamics"]:
            return
        time.sleep(0.2)
    raise AssertionError(f"ledyn_live's processes not up within {timeout} s: {text}")


def wait_children(proc, names, timeout=START_TIMEOUT) -> dict:
    """The pids of the named children once all run (ledyn_live's own children)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = {}
        for c in psutil.Process(proc.pid).children(recursive=True):
            try:
                cmd = " ".join(c.cmdline())
            except psutil.Error:
                continue
            for n in names:
                if EXECUTABLES[n].split(":")[0] in cmd:
                    found[n] = c.pid
        if len(found) == len(names):
            return found
        assert proc.poll() is None, proc.stdout.read()
        time.sleep(0.2)
    raise AssertionError(f"children {names} not all seen")


def gone(pids) -> bool:
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                return False
        except psutil.NoSuchProcess:
            pass
    return True


def test_ctrl_c_stops_everything_cleanly(ros, tmp_path):
    """Also the payload: ledyn_live's --payload reaches both the node and the sim arm."""
    proc = start_live(tmp_path, "--payload", "1.5", "--payload-com", "0,0,0.05")
    pids = wait_children(proc, ["sim_arm", "inverse_dynamics", "trajectory_publisher"])
    wait_ready(tmp_path)

    def carried() -> bool:
        node, sim = ros.diag.get("inverse_dynamics", {}), ros.diag.get("sim_arm", {})
        return node.get("payload_mass_kg") == "1.5" and sim.get("payload_kg") == "1.5"
    assert ros.spin(START_TIMEOUT, until=carried), ros.diag
    assert ros.diag["inverse_dynamics"]["payload_com_m"] == "0.0 0.0 0.05", ros.diag
    ros.spin(3.0)                                   # running a while
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, out
    assert "interrupted" in out and "stopped cleanly" in out, out
    assert gone(pids.values())


def test_a_process_that_dies_is_named_and_the_rest_stopped(ros, tmp_path):
    proc = start_live(tmp_path, "--duration", "120")
    pids = wait_children(proc, ["sim_arm", "inverse_dynamics", "trajectory_publisher"])
    os.kill(pids["trajectory_publisher"], signal.SIGKILL)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 1, out
    assert "trajectory_publisher exited" in out, out
    assert gone(pids.values())


@pytest.mark.parametrize("args, word", [(["--model", "no_such_arm"], "--model"), (["--payload", "-1"], "--payload"),
                                        (["--rerun", "nowhere"], "--rerun"), (["--speed-scale", "fast"], "--speed-scale"),
                                        (["--payload-com", "1,2"], "--payload-com"),
                                        (["--excitation", "/nonexistent/exc.yaml"], "--excitation: /nonexistent/exc.yaml"),
                                        (["--truth-model", "no_such_arm"], "--truth-model"),
                                        (["--truth-model", "planar2"], "--truth-model: joints")])
def test_bad_arguments_exit_2_before_starting_anything(tmp_path, args, word):
    proc = start_live(tmp_path, *args)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 2 and word in out, out
    assert not (tmp_path / "out").exists()


# ---- the launch file -------------------------------------------------------------------------------
def fake_launch(monkeypatch) -> dict:
    """Stand-ins for the launch and launch_ros packages (no wheel here) that record what the launch
    file builds."""
    made = {"nodes": [], "arguments": {}}

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

    def declare(name, default_value=None, description=""):
        made["arguments"][name] = default_value
        return ("argument", name)

    def node(**kw):
        made["nodes"].append(kw)
        return ("node", kw["executable"])

    mods = {"launch": {"LaunchDescription": lambda entities: ("description", list(entities))},
            "launch.actions": {"DeclareLaunchArgument": declare},
            "launch.substitutions": {"LaunchConfiguration": LaunchConfiguration},
            "launch_ros": {}, "launch_ros.actions": {"Node": node}}
    for name, attrs in mods.items():
        m = types.ModuleType(name)
        m.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, m)
    made["LaunchConfiguration"] = LaunchConfiguration
    return made


def test_the_launch_file_names_only_what_exists(monkeypatch):
    path = ROOT / "launch" / "live.launch.py"
    ast.parse(path.read_text())
    made = fake_launch(monkeypatch)
    kind, entities = runpy.run_path(str(path))["generate_launch_description"]()
    assert kind == "description" and len(entities) == len(made["arguments"]) + 3
    assert [n["executable"] for n in made["nodes"]] == [p.executable for p in plan()]
    for n in made["nodes"]:
        assert n["package"] == "ledyn_ros" and n["executable"] in EXECUTABLES
        spec = SPECS[n["executable"]]
        (params,) = n["parameters"]
        for name, value in params.items():
            if name == "use_sim_time":                    # every rclpy node has it
                assert value is True
                continue
            assert name in spec.names(), f"{n['executable']} has no parameter {name!r}"
            if isinstance(value, made["LaunchConfiguration"]):
                assert value.name in made["arguments"], f"launch argument {value.name!r} not declared"
                value = type(spec[name].default)(made["arguments"][value.name])
            assert spec.check(name, value) is None, (name, value)
    # the sim applies what the node publishes
    sim = next(n for n in made["nodes"] if n["executable"] == "sim_arm")
    assert dict(sim["remappings"]) == {topics.EFFORT_COMMAND: f"/inverse_dynamics/{topics.EFFORT_COMMAND}"}


# ---- the monitor's figures (issue 27) ---------------------------------------------------------------
def _monitor():
    from ledyn_ros.experiments.live import Monitor
    m = Monitor.__new__(Monitor)            # what the status figures use, without an rclpy node
    m.names = {"node": "/inverse_dynamics", "sim": "/sim_arm"}
    m.diag, m.err_sq, m.err_n, m.err_max = {}, 0.0, 0, 0.0
    m._seen, m._slow, m._warned = 0, [], False
    return m


def _sim_status(**values):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    st = DiagnosticStatus(name="/sim_arm: simulated puma560",
                          values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
    return DiagnosticArray(status=[st])


def test_the_monitor_sums_the_sims_tracking_error_from_its_diagnostics():
    m = _monitor()
    m._on_diag(_sim_status(tracking_error_rms_rad="2.000e-03", tracking_error_max_rad="5.000e-03",
                           tracking_error_samples=600))
    m._on_diag(_sim_status(tracking_error_rms_rad="1.000e-03", tracking_error_max_rad="9.000e-03",
                           tracking_error_samples=1200))
    m._on_diag(_sim_status(tracking_error_rms_rad="nan", tracking_error_max_rad="0.000e+00",
                           tracking_error_samples=0))                  # a period without states
    m._on_diag(_sim_status(real_time_factor="1.0"))                    # an older sim: no figures
    assert m.err_n == 1800 and m.err_max == 9e-3
    assert math.isclose(math.sqrt(m.err_sq / m.err_n), math.sqrt((600 * 4e-6 + 1200 * 1e-6) / 1800))
    line = m.status_line(4.0)
    assert "tracking error RMS 1.41e-03, max 9.00e-03 rad" in line and m.err_n == 0


def test_a_loop_below_real_time_is_said_once_with_what_to_change():
    m = _monitor()
    said = []
    for rtf in ["0.2", "0.5", "0.5", "0.99", "0.6", "0.7"]:             # start-up, 2 slow, recovered, 2 slow
        m.diag["sim"] = {"real_time_factor": rtf}
        said.append(m.slow_warning())
    assert said == [None] * 6
    m.diag["sim"] = {"real_time_factor": "0.8"}
    text = m.slow_warning()                                            # the third status line slow in a row
    assert text and "0.60-0.80 of real time" in text and "--publish-rate" in text
    for _ in range(5):
        assert m.slow_warning() is None                                # once


# ---- the payload the node is not told about (issue 25 item 3) --------------------------------------
MASS, COM = 2.0, (0.0, 0.0, 0.05)
MASS_TOL, COM_TOL = 0.02, 0.01     # the goals: mass within 2 %, COM within 1 cm
EMPTY_KG = 0.05                    # with nothing picked up, never a payload above this
SIM_LIMIT_S = 25.0                 # of sim time, at most, for each run


class PayloadWatch:
    """Every status of the node, the sim and the estimator as it arrives, with the sim time last heard."""

    def __init__(self, ros):
        self.ros, self.seen = ros, []          # (who, sim time s, values)
        self.sim_time = 0.0
        ros.node.create_subscription(type(_diag_msg()), "/diagnostics", self._on_diag, _diag_qos())

    def _on_diag(self, msg):
        for st in msg.status:
            for who in ("inverse_dynamics", "sim_arm", "payload_estimator"):
                if st.name.startswith(f"/{who}:"):
                    values = {kv.key: kv.value for kv in st.values}
                    if who == "sim_arm":
                        self.sim_time = float(values["sim_time_s"])
                    self.seen.append((who, self.sim_time, values))

    def last(self, who) -> dict:
        return next((v for w, _, v in reversed(self.seen) if w == who), {})

    def node_mass(self, values=None) -> float:
        return float((values or self.last("inverse_dynamics")).get("payload_mass_kg", "nan"))

    def node_carries(self, mass, com) -> bool:
        node = self.last("inverse_dynamics")
        m = self.node_mass(node)
        if not (abs(m - mass) <= MASS_TOL * mass):
            return False
        c = [float(x) for x in node["payload_com_m"].split()]
        return max(abs(a - b) for a, b in zip(c, com)) <= COM_TOL and node["payload_from"] == "/payload_estimator"

    def until(self, cond, alive, limit_s=SIM_LIMIT_S) -> bool:
        """Spin until ``cond()``, a process gone, or ``limit_s`` of sim time."""
        def done():
            return cond() or not alive() or self.sim_time > limit_s
        self.ros.spin(START_TIMEOUT + 3 * limit_s, until=done)
        return cond()


def _diag_msg():
    from diagnostic_msgs.msg import DiagnosticArray
    return DiagnosticArray()


def _diag_qos():
    from ledyn_ros.ros import qos
    return qos.DIAGNOSTICS


def _run_live_payload(tmp_path, *args):
    """ledyn_live with the estimator and the sim's payload; until its processes run."""
    proc = start_live(tmp_path, "--estimate-payload", "--duration", "600", *args)
    wait_children(proc, ["sim_arm", "inverse_dynamics", "trajectory_publisher", "payload_estimator"])
    return proc


def _stop_cleanly(proc):
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, out
    assert "payload_estimator stopped cleanly" in out or "stopped cleanly" in out, out
    return out


def test_live_pick_up_the_node_ends_up_carrying_what_the_sim_picked_up(ros, tmp_path):
    pick = 6.0                   # the node is up (it compiles its kernels) a few seconds into sim time
    w = PayloadWatch(ros)
    proc = _run_live_payload(tmp_path, "--sim-payload", str(MASS), "--sim-payload-com", "0,0,0.05",
                             "--sim-payload-at", str(pick))
    alive = lambda: proc.poll() is None                                      # noqa: E731
    got = w.until(lambda: w.sim_time > pick and w.node_carries(MASS, COM), alive, pick + 20.0)
    at = w.sim_time
    assert alive(), proc.stdout.read()
    node = w.last("inverse_dynamics")
    print(f"pick-up at {pick} s: the node carries {node.get('payload_mass_kg')} kg at {node.get('payload_com_m')} "
          f"from {node.get('payload_from')} by sim time {at:.1f} s; estimator {w.last('payload_estimator')}")
    told = [(round(t, 1), v["payload_mass_kg"]) for who, t, v in w.seen if who == "inverse_dynamics" and t > pick - 1]
    print(f"what the node carried after the pick-up (sim time, kg): {told}")
    assert got, (node, w.last("payload_estimator"), w.last("sim_arm"))
    # before the pick-up the node carried nothing (statuses stamped, by the sim's last, 1 s before it)
    before = [w.node_mass(v) for who, t, v in w.seen if who == "inverse_dynamics" and t < pick - 1.0]
    assert before and max(before) <= EMPTY_KG, before
    # the status lines say it: ledyn_live prints one every 2 s of wall time from the sims's last status,
    # so let two of them pass (≥ 4 s of wall, as sim time runs at most as fast) before stopping
    w.until(lambda: w.sim_time > at + 4.5, alive, at + 5.0)
    assert "payload: sim 2.0 kg" in _stop_cleanly(proc)


def test_live_put_down_the_node_lets_go_when_the_sim_does(ros, tmp_path):
    drop = 10.0
    w = PayloadWatch(ros)
    proc = _run_live_payload(tmp_path, "--sim-payload", str(MASS), "--sim-payload-com", "0,0,0.05",
                             "--sim-payload-at", f"0,{drop}")
    alive = lambda: proc.poll() is None                                      # noqa: E731
    assert w.until(lambda: w.node_carries(MASS, COM), alive, drop), (w.last("inverse_dynamics"), w.sim_time)
    carried_at = w.sim_time
    let_go = w.until(lambda: w.sim_time > drop and w.node_mass() <= EMPTY_KG, alive, drop + 12.0)
    print(f"put-down at {drop} s: carried by {carried_at:.1f} s, let go by {w.sim_time:.1f} s: "
          f"{w.last('inverse_dynamics').get('payload_mass_kg')} kg")
    assert alive()
    assert let_go, (w.last("inverse_dynamics"), w.last("payload_estimator"))
    assert w.last("sim_arm")["payload_kg"] == "0.0"
    _stop_cleanly(proc)


def test_live_nothing_picked_up_no_payload_is_ever_published(ros, tmp_path):
    w = PayloadWatch(ros)
    proc = _run_live_payload(tmp_path)
    alive = lambda: proc.poll() is None                                      # noqa: E731
    w.until(lambda: False, alive, 15.0)
    assert alive() and w.sim_time > 15.0, w.sim_time
    node = [v for who, _, v in w.seen if who == "inverse_dynamics"]
    est = [v for who, _, v in w.seen if who == "payload_estimator"]
    assert node and est, w.seen[-3:]
    assert max(w.node_mass(v) for v in node) <= EMPTY_KG, [v.get("payload_mass_kg") for v in node]
    published = [float(v["published_mass_kg"]) for v in est if v.get("published_mass_kg", "(none)") != "(none)"]
    assert all(m <= EMPTY_KG for m in published), published
    assert int(est[-1]["used_total"]) > 1000                           # it did estimate all along
    _stop_cleanly(proc)


def test_live_pick_up_the_rerun_plots_show_the_estimate_converging_and_the_tracking_error(ros, tmp_path):
    """--estimate-payload --rerun save:FILE: FILE.payload.rrd (read back here) holds the estimator's
    mass, COM, σ and state against time beside what the sim and the node carry, and the tracking
    error before and after the pick-up; the estimate converges to what the sim picked up."""
    from rerun_support import read_scalars
    pick = 6.0                   # as above: the node is up a few seconds into sim time
    rrd = tmp_path / "live.rrd"
    w = PayloadWatch(ros)
    proc = _run_live_payload(tmp_path, "--sim-payload", str(MASS), "--sim-payload-com", "0,0,0.05",
                             "--sim-payload-at", str(pick), "--rerun", f"save:{rrd}")
    alive = lambda: proc.poll() is None                                      # noqa: E731
    got = w.until(lambda: w.sim_time > pick and w.node_carries(MASS, COM), alive, pick + 20.0)
    assert got, (w.last("inverse_dynamics"), w.last("payload_estimator"), w.sim_time)
    held = w.sim_time
    w.until(lambda: w.sim_time > held + 2.0, alive)                          # 2 s of points while holding
    out = _stop_cleanly(proc)
    assert f"payload plots (estimate, sim, node, tracking error) to {tmp_path / 'live.payload.rrd'}" in out, out
    data = read_scalars(tmp_path / "live.payload.rrd")
    t_sim, m_sim = data["/payload/mass/sim"]
    assert m_sim[0] == 0.0 and m_sim[-1] == MASS and np.all(np.diff(m_sim) >= 0)    # one pick-up
    t_pick = t_sim[np.argmax(m_sim == MASS)]
    t_est, m_est = data["/payload/mass/estimate"]
    # one clock: the sim's points (start + sim time) and the estimator's (its /clock stamps) end together
    assert abs(int(t_sim[-1]) - int(t_est[-1])) < 3e9, (t_sim[-1], t_est[-1])
    before = (t_est > t_pick - 1_250_000_000) & (t_est < t_pick - 250_000_000)
    assert before.any() and np.all(m_est[before] < 0.5 * MASS), m_est[before]     # not yet: it converges after
    # converged: over the last second (4 statuses) the estimate's median is within the goals
    # (the running estimate wobbles while the estimator suspects a change; what it published does not)
    after = t_est >= t_est[-1] - 1_000_000_000
    assert t_est[after].min() > t_pick and abs(np.median(m_est[after]) - MASS) <= MASS_TOL * MASS, m_est[after]
    for axis, want in zip("xyz", COM):
        t_c, c = data[f"/payload/com/{axis}/estimate"]
        assert abs(np.median(c[t_c >= t_est[-1] - 1_000_000_000]) - want) <= COM_TOL, (axis, c[-5:])
        assert data[f"/payload/com/{axis}/sim"][1][-1] == want
    t_node, m_node = data["/payload/mass/node"]
    assert np.all(m_node[t_node < t_pick - 1_000_000_000] <= EMPTY_KG)     # before: nothing told
    assert abs(m_node[-1] - MASS) <= MASS_TOL * MASS                         # after: the estimate
    # the state is plotted all along (0 converging, 1 idle, 2 holding; the estimator suspects a change
    # at these speeds for most of its statuses, so which one the last is, is not asserted)
    t_state, state = data["/payload/state"]
    assert set(state) <= {0.0, 1.0, 2.0} and (t_state < t_pick).any() and (t_state > t_pick).any(), state
    t_sig, sig = data["/payload/sigma/mass"]
    assert np.median(sig[t_sig >= t_est[-1] - 1_000_000_000]) < 0.01 * MASS, sig[-5:]
    t_err, err = data["/tracking_error/rms"]
    assert (t_err < t_pick).any() and (t_err > t_pick).any() and np.all(err >= 0), (t_err, t_pick)
    assert any(k.startswith("/torque/") for k in read_scalars(rrd))          # the node's own file beside it


def test_estimate_payload_wiring_and_refusals(tmp_path):
    procs = plan(sim_payload=(2.0, (0.0, 0.0, 0.05)), sim_payload_at=(3.0, 9.0), estimate_payload=True)
    assert [p.executable for p in procs] == ["sim_arm", "inverse_dynamics", "trajectory_publisher",
                                             "payload_estimator"]
    sim, node, _, est = procs
    assert sim.parameters["payload_mass"] == 2.0 and sim.parameters["payload_at"] == [3.0, 9.0]
    assert "payload_com:=[0.0,0.0,0.05]" in sim.command_line()
    assert "payload_publishers:=[payload_estimator]" in node.command_line()
    assert est.parameters == {"model": "puma560", "use_sim_time": True}
    for name, p in zip(("sim_arm", "inverse_dynamics", "payload_estimator"), (sim, node, est)):
        for k, v in p.parameters.items():
            if k != "use_sim_time":
                assert k in SPECS[name].names(), (name, k)
    for args, word in [(["--estimate-payload", "--payload", "1"], "--payload"),
                       (["--sim-payload-at", "3"], "--sim-payload-at"),
                       (["--sim-payload", "1", "--sim-payload-at", "5,2"], "--sim-payload-at"),
                       (["--sim-payload-com", "0,0,1"], "--sim-payload-com")]:
        proc = start_live(tmp_path, *args)
        out, _ = proc.communicate(timeout=120)
        assert proc.returncode == 2 and word in out, (args, out)
        assert not (tmp_path / "out").exists()


# ---- the excitation mode (issue 24, item 6) -----------------------------------------------------
def test_the_excitation_file_goes_to_the_trajectory_publisher_only():
    base, exc = plan(), plan(excitation="traj.yaml")
    assert [p.parameters for p in exc[:2]] == [p.parameters for p in base[:2]]
    assert exc[2].parameters == {**base[2].parameters, "excitation_file": "traj.yaml"}


def test_the_truth_model_goes_to_the_sim_only():
    base, truth = plan(), plan(truth_model="truth.urdf")
    assert truth[0].parameters == {**base[0].parameters, "model": "truth.urdf"}
    assert [p.parameters for p in truth[1:]] == [p.parameters for p in base[1:]]


def test_ledyn_live_follows_an_excitation_file(ros, tmp_path):
    import yaml
    from test_pipeline_session import puma_friction_urdf
    from ledyn_ros.dynamics import load_model
    from ledyn_ros.identify.excitation import model_limits, random_trajectory
    model = load_model("puma560")
    traj = random_trajectory(model, 4.0, 3, model_limits(model, velocity=1.0, acceleration=3.0), use=0.5)
    path = tmp_path / "exc.yaml"
    path.write_text(yaml.safe_dump({"joint_names": list(model.joint_names), **traj.to_dict()}))
    truth = tmp_path / "truth.urdf"                 # the sim's arm: puma560 with joint friction
    truth.write_text(puma_friction_urdf())
    proc = start_live(tmp_path, "--excitation", str(path), "--truth-model", str(truth), "--duration", "12")
    out, _ = proc.communicate(timeout=180)
    assert proc.returncode == 0, out
    assert f"excitation_file:={path}" in out and f"sim_arm --ros-args -p model:={truth}" in out, out
    log = (tmp_path / "out" / "trajectory_publisher.log").read_text(errors="replace")
    assert f"excitation {path}: period 4.0 s, 3 harmonics" in log, log
