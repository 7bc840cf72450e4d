"""Helpers of the node tests (no tests here): the node as a child process, and a test-side client.

The node runs as its own process (``inverse_dynamics``, started by the package's supervisor,
``ledyn_ros.experiments.supervisor``) under a unique namespace, so tests never hear each other.
Everything runs inside scripts/netns-run, which the child processes inherit. Waiting is always polling for a condition, with a generous timeout.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import InertiaStamped
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from trajectory_msgs.msg import JointTrajectory

from ledyn_ros.dynamics import coriolis_error_pct, split_torques
from ledyn_ros.experiments.supervisor import Supervisor, command
from ledyn_ros.ros import qos
from ledyn_ros.ros.conversions import float_array, payload_msg, reference_msg, stamp_ns, time_msg

ROOT = Path(__file__).resolve().parents[1]
NODE_CMD = command("inverse_dynamics")
JS_OUTPUTS = ("total", "inertial", "coriolis", "gravity", "coriolis_error")
OUTPUTS = JS_OUTPUTS + ("effort_command",)
TOL = 1e-9
START_TIMEOUT = 60.0          # 2 shared cores: a cold rclpy start can take several seconds
ANSWER_TIMEOUT = 30.0         # a hang guard, not a timing: a busy machine can stall the node seconds


def unique_ns() -> str:
    return "/t" + uuid.uuid4().hex[:10]


class NodeProcess:
    """The node (or another executable: ``cmd``) as a child process of the package's supervisor;
    its stdout and stderr (the ROS log) go to a file."""

    def __init__(self, *ros_args: str, ns: str | None, cmd=None, env=None, cwd=ROOT):
        """``ns``: the namespace the node is started in (None: the root namespace)."""
        self.ns = ns
        self._log_dir = tempfile.mkdtemp(prefix="ledyn_test_")
        remap = ["-r", f"__ns:={ns}"] if ns else []
        args = list(cmd or NODE_CMD) + ["--ros-args", *remap, *ros_args]
        self._supervisor = Supervisor(self._log_dir, env=dict(os.environ, PYTHONUNBUFFERED="1",
                                                              RCUTILS_LOGGING_BUFFERED_STREAM="0"), cwd=cwd)
        self.child = self._supervisor.start("process", args, env=env)
        self.proc = self.child.proc

    def log(self) -> str:
        return self.child.log()

    def alive(self) -> bool:
        return self.child.alive()

    def stop(self, sig=signal.SIGINT, timeout: float = 20.0) -> tuple[int, float]:
        """Send ``sig`` and wait; returns (exit status, seconds from the signal to the exit)."""
        if self.proc.poll() is not None:
            return self.proc.returncode, 0.0
        t0 = time.monotonic()
        self._supervisor.send(self.child, sig)
        try:
            rc = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self._supervisor.stop(self.child)
            raise AssertionError(f"process did not stop within {timeout} s of {sig!r}:\n{self.log()}")
        return rc, time.monotonic() - t0

    def close(self):
        """Stopped (SIGINT, SIGTERM, SIGKILL) if still running; its log removed."""
        self._supervisor.close()
        shutil.rmtree(self._log_dir, ignore_errors=True)


class Client:
    """Publishes the node's inputs and collects its outputs, keyed by stamp."""

    def __init__(self, ns: str | None, node_name: str = "inverse_dynamics"):
        ns = ns or ""
        self.ns = ns
        self.prefix = f"{ns}/{node_name}"
        self.node = rclpy.create_node("test_client_" + uuid.uuid4().hex[:8])
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        n = self.node
        self.pub_js = n.create_publisher(JointState, f"{ns}/joint_states", qos.JOINT_STATES)
        self.pub_ref = n.create_publisher(JointTrajectory, f"{ns}/reference", qos.REFERENCE)
        self.pub_payload = n.create_publisher(InertiaStamped, f"{ns}/payload", qos.PAYLOAD)
        self.pub_description = n.create_publisher(String, f"{ns}/robot_description", qos.ROBOT_DESCRIPTION)
        self.got: dict[str, list] = {name: [] for name in OUTPUTS}
        self.diagnostics: list = []
        self._subs = []
        for name in JS_OUTPUTS:
            self._subs.append(n.create_subscription(JointState, f"{self.prefix}/{name}",
                                                    lambda m, k=name: self.got[k].append(m), qos.OUTPUT))
        self._subs.append(n.create_subscription(Float64MultiArray, f"{self.prefix}/effort_command",
                                                lambda m: self.got["effort_command"].append(m), qos.OUTPUT))
        self._subs.append(n.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, qos.DIAGNOSTICS))
        self._param_client = n.create_client(SetParameters, f"{self.prefix}/set_parameters")
        self._get_client = n.create_client(GetParameters, f"{self.prefix}/get_parameters")

    def _on_diag(self, msg):
        for s in msg.status:
            if s.name.startswith(self.prefix + ":"):
                self.diagnostics.append(s)

    # ---- waiting ------------------------------------------------------------------------------
    def spin_until(self, cond, timeout: float = ANSWER_TIMEOUT) -> bool:
        end = time.monotonic() + timeout
        while True:
            if cond():
                return True
            if time.monotonic() > end:
                return False
            self.executor.spin_once(timeout_sec=0.02)

    def spin_for(self, seconds: float):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def wait_connected(self, process: NodeProcess | None = None, timeout: float = START_TIMEOUT,
                       inputs=("js", "ref", "payload")):
        """Until the node's subscriptions match our publishers and its publishers our subscriptions."""
        pubs = {"js": self.pub_js, "ref": self.pub_ref, "payload": self.pub_payload,
                "description": self.pub_description}

        def ready():
            if process is not None and not process.alive():
                raise AssertionError(f"node exited with {process.proc.returncode}:\n{process.log()}")
            return (all(pubs[k].get_subscription_count() >= 1 for k in inputs)
                    and all(s.get_publisher_count() >= 1 for s in self._subs[:len(OUTPUTS)]))
        assert self.spin_until(ready, timeout), "node did not connect" + (f":\n{process.log()}" if process else "")

    def warm_up(self, publish, stamps, timeout: float = START_TIMEOUT):
        """Publish ``publish(t_ns)`` every 0.2 s until the node answers one on all five of its
        per-state outputs.

        Our side can see the node's reader before the node's reader has matched our writer, and a
        sample sent in between is dropped; likewise the node can see our ``~/total`` reader before
        the others, and it computes and writes the other outputs only for readers it sees (a
        sample then has ``~/total`` alone). After one answer on every output both sides are matched.
        """
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            t = stamps.fresh()
            publish(t)
            if self.spin_until(lambda: self.answered_on_all(t), 0.2):
                return t
        raise AssertionError("the node never answered a warm-up message on all its outputs")

    def outputs_at(self, t_ns: int) -> dict | None:
        """All six outputs stamped ``t_ns`` (effort_command paired by arrival order), or None."""
        out = {}
        for name in JS_OUTPUTS:
            hits = [m for m in self.got[name] if stamp_ns(m.header.stamp) == t_ns]
            if not hits:
                return None
            out[name] = hits[-1]
        idx = [i for i, m in enumerate(self.got["total"]) if stamp_ns(m.header.stamp) == t_ns][-1]
        if len(self.got["effort_command"]) <= idx:
            return None
        out["effort_command"] = self.got["effort_command"][idx]
        return out

    def wait_outputs(self, t_ns: int, timeout: float = ANSWER_TIMEOUT) -> dict:
        result = {}

        def have():
            r = self.outputs_at(t_ns)
            if r is not None:
                result.update(r)
            return r is not None
        assert self.spin_until(have, timeout), f"no complete answer stamped {t_ns}"
        return result

    def answered(self, t_ns: int) -> bool:
        """An answer stamped ``t_ns`` on any output."""
        return any(stamp_ns(m.header.stamp) == t_ns for name in JS_OUTPUTS for m in self.got[name])

    def answered_on_all(self, t_ns: int) -> bool:
        """An answer stamped ``t_ns`` on every per-state output."""
        return all(any(stamp_ns(m.header.stamp) == t_ns for m in self.got[name]) for name in JS_OUTPUTS)

    def diag_values(self, status=None) -> dict:
        status = status or (self.diagnostics[-1] if self.diagnostics else None)
        return {kv.key: kv.value for kv in status.values} if status is not None else {}

    def wait_diag(self, pred, timeout: float = START_TIMEOUT, since: int | None = None) -> dict:
        """The first diagnostics values received from now on (or from message index ``since``, e.g.
        ``len(client.diagnostics)`` taken before a burst) for which ``pred(values)`` holds."""
        start = len(self.diagnostics) if since is None else since
        found = {}

        def check():
            for s in self.diagnostics[start:]:
                v = self.diag_values(s)
                if pred(v):
                    found.update(v, _level=s.level, _message=s.message)
                    return True
            return False
        assert self.spin_until(check, timeout), (f"diagnostics never matched; last: "
                                                 f"{self.diag_values()}")
        return found

    # ---- parameters ---------------------------------------------------------------------------
    def set_parameters(self, **values):
        """Set parameters on the node over its service; returns the list of SetParametersResult."""
        assert self.spin_until(lambda: self._param_client.service_is_ready(), START_TIMEOUT), \
            "set_parameters service not available"
        req = SetParameters.Request()
        # an empty list is a string array here (rclpy would guess a byte array)
        req.parameters = [(Parameter(k, Parameter.Type.STRING_ARRAY, []) if isinstance(v, list) and not v
                           else Parameter(k, value=v)).to_parameter_msg() for k, v in values.items()]
        fut = self._param_client.call_async(req)
        assert self.spin_until(fut.done, ANSWER_TIMEOUT), "set_parameters did not answer"
        return fut.result().results

    def get_parameters(self, *names) -> dict:
        assert self.spin_until(lambda: self._get_client.service_is_ready(), START_TIMEOUT), \
            "get_parameters service not available"
        req = GetParameters.Request()
        req.names = list(names)
        fut = self._get_client.call_async(req)
        assert self.spin_until(fut.done, ANSWER_TIMEOUT), "get_parameters did not answer"
        return {n: Parameter.from_parameter_msg(ParameterMsg(name=n, value=v)).value
                for n, v in zip(names, fut.result().values)}

    # ---- publishing ---------------------------------------------------------------------------
    @staticmethod
    def js_msg(names, q, qd, t_ns: int, effort=None) -> JointState:
        m = JointState()
        m.header.stamp = time_msg(t_ns)
        m.name = list(names)
        m.position = float_array(q) if len(q) else float_array([])
        m.velocity = float_array(qd) if len(qd) else float_array([])
        if effort is not None:
            m.effort = float_array(effort)
        return m

    def publish_js(self, names, q, qd, t_ns: int, effort=None):
        m = self.js_msg(names, q, qd, t_ns, effort)
        self.pub_js.publish(m)
        return m

    def publish_ref(self, names, q, qd, qdd, t_ns: int, from_start_ns: int = 0, points: bool = True):
        m = reference_msg(names, q, qd, qdd, t_ns, from_start_ns)
        if not points:
            m.points = []
        self.pub_ref.publish(m)
        return m

    def publish_payload(self, mass, com=(0.0, 0.0, 0.0), inertia=None, frame="link_6"):
        m = payload_msg(mass, com, inertia, frame_id=frame)
        self.pub_payload.publish(m)
        return m

    def close(self):
        self.executor.remove_node(self.node)
        self.node.destroy_node()


def stamp_origin() -> int:
    """Where a test's stamps start: an hour before now, so that the 2 s steps of ``Stamps.fresh``
    never run past the node's stamp_future_limit (60 s ahead of its clock)."""
    return time.time_ns() - 3600 * 1_000_000_000


class Stamps:
    """Increasing stamps; ``fresh()`` leaves a gap longer than acceleration_max_dt (a new estimate)."""

    def __init__(self, start_ns: int):
        self.t = start_ns

    def next(self, dt_ns: int = 10_000_000) -> int:
        self.t += dt_ns
        return self.t

    def fresh(self) -> int:
        return self.next(2_000_000_000)


JS_COMMAND = ("coriolis", "gravity")            # ~/effort_command by default, driven by joint_states
REFERENCE_COMMAND = ("inertial", "coriolis", "gravity")     # ... and driven by the reference


def expected(model, q, qd, qdd, terms=JS_COMMAND) -> dict:
    s = split_torques(model, q, qd, qdd)
    out = {"inertial": s.inertial, "coriolis": s.coriolis, "gravity": s.gravity, "total": s.total,
           "coriolis_error": coriolis_error_pct(s),
           "effort_command": sum(getattr(s, t) for t in terms)}
    return out


def check_outputs(outs: dict, model, q, qd, qdd, names, terms=JS_COMMAND):
    """Every output against the core's split of the same state, to 1e-9, names and fields as promised."""
    exp = expected(model, q, qd, qdd, terms)
    stamps = {stamp_ns(outs[k].header.stamp) for k in JS_OUTPUTS}
    assert len(stamps) == 1, stamps
    for name in JS_OUTPUTS:
        m = outs[name]
        assert list(m.name) == list(names), (name, list(m.name))
        assert len(m.position) == 0 and len(m.velocity) == 0
        got = np.asarray(m.effort)
        if name == "coriolis_error":
            # |C/F|·100 of the parts the node published (each held to the core at TOL): against the
            # core's own ratio, a total near zero would turn rounding (1e-16) into 1e-9 differences
            own = coriolis_error_pct(coriolis=np.asarray(outs["coriolis"].effort),
                                     total=np.asarray(outs["total"].effort))
            np.testing.assert_allclose(got, own, rtol=1e-13, atol=0, err_msg=name)
            continue
        assert np.all(np.isfinite(got)), (name, got)
        np.testing.assert_allclose(got, exp[name], rtol=0, atol=TOL, err_msg=name)
    cmd = outs["effort_command"]
    np.testing.assert_allclose(np.asarray(cmd.data), exp["effort_command"], rtol=0, atol=TOL,
                               err_msg="effort_command")
    assert cmd.layout.dim[0].size == len(names)


_USERS = [0]      # live_node() may nest (a test's own node inside a module's): shut down with the last


def init_rclpy():
    if not rclpy.ok():
        rclpy.init()
    _USERS[0] += 1


def shutdown_rclpy():
    _USERS[0] = max(0, _USERS[0] - 1)
    if _USERS[0] == 0:
        rclpy.try_shutdown()


@contextlib.contextmanager
def live_node(names, stamp_origin_ns: int, *node_args):
    """A node process (``diagnostics_period:=0.2`` plus ``node_args``) in a namespace of its own, a
    connected client, and stamps from ``stamp_origin_ns``; warmed up with zero joint states."""
    init_rclpy()
    ns = unique_ns()
    proc = NodeProcess("-p", "diagnostics_period:=0.2", *node_args, ns=ns)
    client = Client(ns)
    try:
        client.wait_connected(proc)
        stamps = Stamps(stamp_origin_ns)
        n = len(names)
        client.warm_up(lambda t: client.publish_js(names, np.zeros(n), np.zeros(n), t), stamps)
        yield proc, client, stamps
    finally:
        client.close()
        proc.close()
        shutdown_rclpy()
