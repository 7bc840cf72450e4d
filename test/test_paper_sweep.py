"""paper_sweep through the real node over real topics (Fast DDS on loopback): every answer equals the
core's to 1e-9, the node's bag holds exactly the sweep (read with rosbags, not our reader), and a
node in the wrong mode, no node, a bad model or bad arguments fail with a clear message."""
from __future__ import annotations

import csv
import os

import numpy as np
import pytest

from ledyn_ros.experiments.supervisor import Supervisor, command
from ledyn_ros.dynamics import load_model, split_torques

pytestmark = pytest.mark.timeout(240)

SPEEDS = (0.5, 3.0)
LOADS = (0.0, 2.0)


@pytest.fixture
def children(tmp_path):
    if os.environ.get("LEDYN_IN_NETNS") != "1":
        pytest.fail("ROS tests start rclpy: run them inside scripts/netns-run (make test)")
    ch = Supervisor(tmp_path / "logs")
    yield ch
    ch.stop_all()
    for c in ch.children:
        assert c.proc.poll() is not None, f"{c.name} still running"


def start_node(children, tmp_path, model="stanford", state_source="reference"):
    return children.start("inverse_dynamics", command(
        "inverse_dynamics", "--ros-args", "-p", f"model:={model}", "-p", f"state_source:={state_source}",
        "-p", "payload_model:=paper", "-p", "record:=true", "-p", f"bag_dir:={tmp_path / 'bags'}",
        "-p", "diagnostics_period:=0.2"))


def sweep(children, tmp_path, *args, timeout=120.0):
    c = children.run("paper_sweep", command("paper_sweep", *args), timeout)
    return c.proc.returncode, c.log_path.read_text(errors="replace")


def test_sweep_answers_equal_the_core_and_the_bag_holds_them(children, tmp_path):
    node = start_node(children, tmp_path)
    out = tmp_path / "sweep.csv"
    rc, text = sweep(children, tmp_path, "--model", "stanford", "--speeds", "0.5,3", "--loads", "0,2",
                     "--out", str(out))
    assert rc == 0, text + "\n--- node ---\n" + node.tail()
    assert "4 operating points" in text

    model = load_model("stanford")
    rows = list(csv.DictReader(out.open()))
    assert [(float(r["load_kg"]), float(r["v"])) for r in rows] == [(l, v) for l in LOADS for v in SPEEDS]
    for r in rows:
        load, v = float(r["load_kg"]), float(r["v"])
        m = model.with_payload(load, payload_model="paper") if load > 0 else model
        n = model.n
        # q = 0.4 for every joint, the prismatic joint 3 included (0.4 m, v m/s, v m/s²)
        want = split_torques(m, np.full(n, 0.4), np.full(n, v), np.full(n, v)).total
        got = np.array([float(r[f"total_{i + 1}"]) for i in range(n)])
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
    # the payload makes a difference at the hand (else the check above would prove little)
    assert abs(float(rows[2]["total_5"]) - float(rows[0]["total_5"])) > 1e-3

    children.stop(node)
    assert node.proc.returncode == 0, node.tail()
    bags = list((tmp_path / "bags").iterdir())
    assert len(bags) == 1
    from rosbags.highlevel import AnyReader
    with AnyReader([bags[0]]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts["/reference"] == 4 and counts["/payload"] == 2
        assert counts["/inverse_dynamics/total"] == 4 and counts["/inverse_dynamics/coriolis"] == 4
        totals = {}
        conns = [c for c in reader.connections if c.topic == "/inverse_dynamics/total"]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            totals[msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec] = np.asarray(msg.effort)
    for r in rows:
        np.testing.assert_array_equal(totals[int(r["stamp_ns"])],
                                      [float(r[f"total_{i + 1}"]) for i in range(model.n)])


def test_a_node_fed_from_joint_states_is_refused(children, tmp_path):
    start_node(children, tmp_path, state_source="joint_states")
    rc, text = sweep(children, tmp_path, "--model", "stanford", "--speeds", "1", "--loads", "0",
                     "--timeout", "30")
    assert rc == 1 and "state_source" in text


def test_a_different_model_on_the_node_is_refused(children, tmp_path):
    start_node(children, tmp_path, model="puma560")
    rc, text = sweep(children, tmp_path, "--model", "stanford", "--speeds", "1", "--loads", "0",
                     "--timeout", "30")
    assert rc == 1 and "puma560" in text


def test_no_node_times_out_clearly(children, tmp_path):
    rc, text = sweep(children, tmp_path, "--model", "stanford", "--timeout", "1.5")
    assert rc == 1 and "timed out" in text and "/inverse_dynamics" in text


@pytest.mark.parametrize("args, match", [
    (["--model", "no_such_arm"], "model"),
    (["--speeds", "fast"], "--speeds"),
    (["--speeds", "nan"], "--speeds"),
    (["--loads", "-1"], "--loads"),
    (["--timeout", "0"], "--timeout"),
])
def test_bad_arguments_exit_2_with_a_message(children, tmp_path, args, match):
    rc, text = sweep(children, tmp_path, *args, timeout=60.0)
    assert rc == 2 and match in text
