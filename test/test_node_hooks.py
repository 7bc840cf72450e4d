"""The node's recording and Rerun hooks: `record` writes an MCAP bag of everything received and
published (read back here with rosbags and mcap, readers this project did not write), `rerun:=save:`
writes an .rrd; an unwritable bag_dir or an absent viewer is reported and the node computes on.
"""
import signal
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from ledyn_ros.bags.stamps import stamp_ns
from ledyn_ros.dynamics import load_model, split_torques
from ledyn_ros.pipeline.session import Config
from node_support import (Client, NodeProcess, Stamps, check_outputs, init_rclpy, shutdown_rclpy,
                               stamp_origin, unique_ns)

pytestmark = pytest.mark.timeout(300)

MODEL = load_model("puma560")
NAMES = MODEL.joint_names


@pytest.fixture(scope="module")
def ros():
    init_rclpy()
    yield
    shutdown_rclpy()


def test_record_and_rerun_save(ros, tmp_path, rng):
    wall_start = time.time_ns()
    ns = unique_ns()
    bag_dir, rrd = tmp_path / "bags", tmp_path / "live.rrd"
    proc = NodeProcess("-p", "record:=true", "-p", f"bag_dir:={bag_dir}", "-p", f"rerun:=save:{rrd}",
                       "-p", "diagnostics_period:=0.2", ns=ns)
    client = Client(ns)
    try:
        client.wait_connected(proc)
        stamps = Stamps(stamp_origin())
        client.warm_up(lambda t: client.publish_js(NAMES, np.zeros(6), np.zeros(6), t), stamps)
        client.publish_payload(0.5, (0.0, 0.0, 0.02), np.eye(3) * 1e-4, "link_6")
        client.wait_diag(lambda v: float(v["payload_mass_kg"]) == 0.5)
        loaded = MODEL.with_payload(0.5, com=(0.0, 0.0, 0.02), inertia=np.eye(3) * 1e-4)
        sent = []
        for k in range(5):
            q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
            t = stamps.fresh()
            client.publish_js(NAMES, q, qd, t)
            check_outputs(client.wait_outputs(t), loaded, q, qd, np.zeros(6), NAMES)
            sent.append((t, q, qd))
        values = client.wait_diag(lambda v: True)
        assert values["recorder"].startswith("recording to"), values["recorder"]
        assert values["rerun"] == f"saving to {rrd}"
        # the node answers (and records) what it had received before it stops: listen until it exited
        proc.proc.send_signal(signal.SIGTERM)
        while proc.alive():
            client.spin_for(0.05)
        client.spin_for(0.5)
        rc, _ = proc.stop(signal.SIGTERM)
        assert rc == 0, proc.log()
    finally:
        client.close()
        proc.close()

    (bag,) = list(bag_dir.iterdir())
    assert bag.name.startswith("inverse_dynamics_")
    n_total = len(client.got["total"])
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts[f"{ns}/inverse_dynamics/total"] == n_total
        for part in ("inertial", "coriolis", "gravity", "coriolis_error", "effort_command"):
            assert counts[f"{ns}/inverse_dynamics/{part}"] == n_total, part
        assert counts[f"{ns}/joint_states"] >= n_total
        assert counts[f"{ns}/payload"] == 1
        assert counts["/diagnostics"] >= 1
        totals, inputs = {}, {}
        # every message of every topic decodes with rosbags, which refuses a CDR of the wrong size:
        # the node records raw bytes (its input as received, its outputs as rendered, cdr.py)
        for conn, log_time, raw in reader.messages():
            m = reader.deserialize(raw, conn.msgtype)
            if conn.topic == f"{ns}/inverse_dynamics/total":
                totals[stamp_ns(m.header.stamp)] = np.asarray(m.effort)
            elif conn.topic == f"{ns}/joint_states":
                inputs[stamp_ns(m.header.stamp)] = (m.name, m.position,
                                                                                        m.velocity)
    for t, q, qd in sent:
        np.testing.assert_allclose(totals[t], split_torques(loaded, q, qd, np.zeros(6)).total, rtol=0, atol=1e-9)
        names, q_rec, qd_rec = inputs[t]
        assert list(names) == NAMES and np.array_equal(q_rec, q) and np.array_equal(qd_rec, qd)

    (mcap_file,) = list(bag.glob("*.mcap"))
    with open(mcap_file, "rb") as f:
        r = make_reader(f)
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata()}
        got = meta["ledyn_ros"]
        assert {k: got[k] for k in ("model", "payload_model", "state_source", "joint_names")} == {
            "model": "puma560", "payload_model": "rigid_body", "state_source": "joint_states",
            "joint_names": ",".join(NAMES)}
        # and what the analysis needs to rebuild the node's session (analysis.session_replay)
        assert Config.from_metadata(got) == Config(joint_names=tuple(NAMES))
        f.seek(0)
        for schema, channel, message in make_reader(f).iter_messages(topics=[f"{ns}/inverse_dynamics/total"]):
            assert message.publish_time in totals          # publish time = the state's stamp
            assert wall_start <= message.log_time <= time.time_ns()   # log time = when it was published

    from rerun_support import read_scalars
    series = read_scalars(rrd)
    stamps_j1, totals_j1 = series[f"/torque/{NAMES[0]}/total"]
    for t, q, qd in sent:
        (i,) = np.nonzero(stamps_j1 == t)[0]
        assert totals_j1[i] == pytest.approx(split_torques(loaded, q, qd, np.zeros(6)).total[0], abs=1e-9)
    # the state each sample belongs to is logged beside it (and drives the 3D pose)
    stamps_q, q_j1 = series[f"/state/{NAMES[0]}/q"]
    for t, q, qd in sent:
        (i,) = np.nonzero(stamps_q == t)[0]
        assert q_j1[i] == pytest.approx(q[0], abs=1e-12)


def test_unwritable_bag_dir_and_absent_viewer_do_not_stop_the_node(ros, tmp_path, rng):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    ns = unique_ns()
    proc = NodeProcess("-p", "record:=true", "-p", f"bag_dir:={blocker}/bags",
                       "-p", "rerun:=connect:rerun+http://127.0.0.1:9/proxy", "-p", "diagnostics_period:=0.2",
                       ns=ns)
    client = Client(ns)
    try:
        client.wait_connected(proc)
        stamps = Stamps(stamp_origin())
        client.warm_up(lambda t: client.publish_js(NAMES, np.zeros(6), np.zeros(6), t), stamps)
        q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
        t = stamps.fresh()
        client.publish_js(NAMES, q, qd, t)
        check_outputs(client.wait_outputs(t), MODEL, q, qd, np.zeros(6), NAMES)
        values = client.wait_diag(lambda v: True)
        assert values["recorder"].startswith("error") and str(blocker) in values["recorder"], values["recorder"]
        assert values["rerun"].startswith("error"), values["rerun"]
        assert "recording requested but not available" in proc.log()
        rc, _ = proc.stop(signal.SIGINT)
        assert rc == 0, proc.log()
    finally:
        client.close()
        proc.close()


def test_a_lost_viewer_shows_in_diagnostics_and_a_new_one_is_streamed_to(ros, tmp_path, rng):
    """rerun:=connect:<port> to a real viewer process (the rerun executable, saving what it gets);
    the viewer stops: /diagnostics says lost, WARN; a new one starts on the port: the node
    reconnects by itself and the new viewer gets styling, layout and samples."""
    import socket

    from rerun_support import SavingViewer, wait_rows

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    first = SavingViewer(tmp_path / "first.rrd", port)
    second = None
    ns = unique_ns()
    proc = NodeProcess("-p", f"rerun:=connect:{port}", "-p", "diagnostics_period:=0.2", ns=ns)
    client = Client(ns)
    try:
        client.wait_connected(proc)
        stamps = Stamps(stamp_origin())
        client.warm_up(lambda t: client.publish_js(NAMES, np.zeros(6), np.zeros(6), t), stamps)

        def feed_until(pred, timeout_s=120.0):
            # samples at ~20 Hz while waiting for diagnostics that satisfy pred
            deadline = time.monotonic() + timeout_s
            while True:
                client.publish_js(NAMES, rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6), stamps.next())
                client.spin_until(lambda: False, 0.05)
                if client.diagnostics and pred(client.diag_values()):
                    return dict(client.diag_values(), _level=client.diagnostics[-1].level)
                assert time.monotonic() < deadline, client.diag_values()
        values = feed_until(lambda v: v["rerun"].startswith("streaming to"))
        assert values["rerun"] == f"streaming to rerun+http://127.0.0.1:{port}/proxy"
        first.stop()
        values = feed_until(lambda v: v["rerun"].startswith("lost"))
        assert f"no viewer at rerun+http://127.0.0.1:{port}/proxy" in values["rerun"]
        assert values["_level"] == DiagnosticStatus.WARN and "dropped" in values["rerun"]
        second = SavingViewer(tmp_path / "second.rrd", port)
        values = feed_until(lambda v: "1 reconnect(s)" in v["rerun"])
        after = []
        for _ in range(20):                                  # samples for the new viewer
            after.append(stamps.next())
            client.publish_js(NAMES, rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6), after[-1])
            client.spin_until(lambda: False, 0.05)
        wait_rows(second.path, f"/torque/{NAMES[0]}/total", 1)
        rc, _ = proc.stop(signal.SIGINT)
        assert rc == 0, proc.log()
    finally:
        client.close()
        proc.close()
        first.stop()
        if second is not None:
            second.stop()
    from rerun_support import read_entities, read_scalars
    t = read_scalars(second.path)[f"/torque/{NAMES[0]}/total"][0]
    assert set(after) & set(t), (after, t)
    ents = read_entities(second.path)
    assert ents[f"/torque/{NAMES[0]}/total"]["static"] and "/__properties" in ents
