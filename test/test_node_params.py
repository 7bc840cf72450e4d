"""Start-up parameters: a params file (reference input, Stanford arm, renamed joints, eq. 18 payload,
a partial command), bad start-up values (exit non-zero naming the parameter), and SIGINT/SIGTERM.
"""
import signal
import subprocess
import textwrap
import time

import numpy as np
import pytest

from ledyn_ros.dynamics import load_model
from node_support import (NODE_CMD, ROOT, Client, NodeProcess, Stamps, check_outputs, init_rclpy,
                               shutdown_rclpy, stamp_origin, unique_ns)

pytestmark = pytest.mark.timeout(300)

STANFORD = load_model("stanford")
RENAMED = ["waist", "shoulder", "boom", "wrist_1", "wrist_2", "flange"]


@pytest.fixture(scope="module")
def ros():
    init_rclpy()
    yield
    shutdown_rclpy()


def test_params_file_reference_input(ros, tmp_path, rng):
    ns = unique_ns()
    params = tmp_path / "params.yaml"
    params.write_text(textwrap.dedent(f"""\
        {ns}/inverse_dynamics:
          ros__parameters:
            model: stanford
            joint_names: {RENAMED}
            state_source: reference
            payload_model: paper
            command_terms: [gravity, inertial]
            diagnostics_period: 0.2
        """))
    proc = NodeProcess("--params-file", str(params), ns=ns)
    client = Client(ns)
    try:
        client.wait_connected(proc, inputs=("ref", "payload"))
        # joint_states not used (state_source reference, no record): not even subscribed
        assert client.pub_js.get_subscription_count() == 0
        z = np.zeros(6)
        stamps = Stamps(stamp_origin())
        client.warm_up(lambda t: client.publish_ref(RENAMED, z, z, z, t), stamps)
        values = client.wait_diag(lambda v: True)
        assert (values["model"], values["state_source"], values["payload_model"], values["command_terms"]) == \
            ("stanford", "reference", "paper", "gravity,inertial")

        client.publish_payload(1.0, frame="link_6")      # eq. 18: the last link scaled by (m6 + 1)/m6
        client.wait_diag(lambda v: float(v["payload_mass_kg"]) == 1.0)
        model = STANFORD.with_payload(1.0, payload_model="paper")
        order = [3, 0, 5, 1, 4, 2]
        for from_start in (0, 50_000_000):
            q, qd, qdd = rng.uniform(-1, 1, 6), rng.uniform(-2, 2, 6), rng.uniform(-3, 3, 6)
            t = stamps.next()
            client.publish_ref([RENAMED[i] for i in order], q[order], qd[order], qdd[order], t, from_start)
            # stamped with the time the first point describes: header stamp + time_from_start
            outs = client.wait_outputs(t + from_start)
            check_outputs(outs, model, q, qd, qdd, RENAMED, terms=("gravity", "inertial"))
        # the model's own names are unknown to this node now
        tb = stamps.next()
        client.publish_ref(STANFORD.joint_names, q, qd, qdd, tb)
        client.wait_diag(lambda v: int(v["rejected.unknown_joint"]) == 1)
        assert not client.answered(tb)
        rc, _ = proc.stop(signal.SIGINT)
        assert rc == 0, proc.log()
    finally:
        client.close()
        proc.close()


def test_shipped_params_file_loads(ros, rng):
    """config/inverse_dynamics.yaml, keyed by the node's default name: started in the root namespace."""
    proc = NodeProcess("--params-file", str(ROOT / "config" / "inverse_dynamics.yaml"), ns=None)
    client = Client(None)
    try:
        client.wait_connected(proc)
        model = load_model("puma560")
        stamps = Stamps(stamp_origin())
        client.warm_up(lambda t: client.publish_js(model.joint_names, np.zeros(6), np.zeros(6), t), stamps)
        # joint_names defaults to [], so the explicit list shows the file was read
        got = client.get_parameters("joint_names", "model", "state_source", "executor")
        assert got == {"joint_names": model.joint_names, "model": "puma560", "state_source": "joint_states",
                       "executor": "events"}
        q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
        t = stamps.fresh()
        client.publish_js(model.joint_names, q, qd, t)
        check_outputs(client.wait_outputs(t), model, q, qd, np.zeros(6), model.joint_names)
    finally:
        client.close()
        proc.close()


def start_and_fail(*ros_args) -> subprocess.Popen:
    return subprocess.Popen(NODE_CMD + ["--ros-args", "-r", f"__ns:={unique_ns()}", *ros_args],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)


BAD_STARTS = [
    (("-p", "state_source:=sideways"), "'state_source'"),
    (("-p", "acceleration_cutoff_hz:=-5.0"), "'acceleration_cutoff_hz'"),
    (("-p", "acceleration_max_dt:=fast"), "'acceleration_max_dt'"),
    (("-p", "model:=no_such_arm"), "'model'"),
    (("-p", "joint_names:=[a,b]"), "'joint_names'"),
    (("-p", "command_terms:=[gravity,damping]"), "'command_terms'"),
    (("-p", "payload_model:=cloud"), "'payload_model'"),
    (("-p", "rerun:=nowhere"), "'rerun'"),
    (("-p", "joint_states_depth:=0"), "'joint_states_depth'"),
    (("-p", "joint_states_depth:=2.5"), "'joint_states_depth'"),
]


def test_bad_start_up_parameters_exit_non_zero_naming_them():
    procs = [(start_and_fail(*args), name) for args, name in BAD_STARTS]    # all at once: one wait
    for p, name in procs:
        out, _ = p.communicate(timeout=120)
        assert p.returncode not in (0, None), out
        assert f"parameter {name}" in out, out
        assert "Traceback" not in out, out


@pytest.mark.parametrize("executor", ["events", "single_threaded"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_the_node_cleanly_while_it_computes(ros, sig, executor, rng):
    ns = unique_ns()
    proc = NodeProcess("-p", f"executor:={executor}", ns=ns)
    client = Client(ns)
    try:
        client.wait_connected(proc)
        names = load_model("puma560").joint_names
        stamps = Stamps(stamp_origin())
        client.warm_up(lambda t: client.publish_js(names, np.zeros(6), np.zeros(6), t), stamps)
        n0 = len(client.got["total"])
        for _ in range(30):                          # traffic flowing when the signal comes
            client.publish_js(names, rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6), stamps.next(2_000_000))
            client.spin_for(0.002)
        assert client.spin_until(lambda: len(client.got["total"]) > n0 + 5)
        t0 = time.monotonic()
        proc.proc.send_signal(sig)
        while proc.alive() and time.monotonic() - t0 < 20:
            client.publish_js(names, rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6), stamps.next(2_000_000))
            client.spin_for(0.002)
        seconds = time.monotonic() - t0
        rc, _ = proc.stop(sig)
        assert rc == 0, proc.log()                   # its own exit (proc.stop escalates after 20 s)
        print(f"inverse_dynamics stopped on {sig.name} in {seconds:.2f} s")   # reported, not timed
        assert "Traceback" not in proc.log() and "Exception" not in proc.log(), proc.log()
    finally:
        client.close()
        proc.close()


def test_a_command_with_the_inertial_part_of_an_estimated_acceleration_is_warned_about(ros):
    """Driven by joint_states, the default command is coriolis + gravity and nothing is said; asked for
    the inertial part too, the node says at start what that does to an arm it commands."""
    warned = NodeProcess("-p", "command_terms:=[inertial, coriolis, gravity]", ns=unique_ns())
    quiet = NodeProcess(ns=unique_ns())
    try:
        deadline = time.monotonic() + 120
        while not all("ready:" in p.log() for p in (warned, quiet)) and time.monotonic() < deadline:
            assert warned.alive() and quiet.alive(), warned.log() + quiet.log()
            time.sleep(0.1)
        assert "command = inertial + coriolis + gravity" in warned.log(), warned.log()
        assert "includes the inertial part" in warned.log(), warned.log()
        assert "command = coriolis + gravity" in quiet.log(), quiet.log()
        assert "includes the inertial part" not in quiet.log(), quiet.log()
    finally:
        warned.close()
        quiet.close()
