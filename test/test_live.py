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
    block = doc_block("doc/sim.md", "ledyn_live ")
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
