"""``ledyn_live --one-process`` (issue 27): the same loop as the processes, in one.

Both loops are run with the node recording, watched from outside by this test's own node: the graph
an outside reader sees (topics, types, who publishes and subscribes with which QoS, each node's
services) and the diagnostics' keys are the same — except the in-process nodes' ``/clock``
subscriptions, which the one process replaces by handing them the sim's clock directly; the node
answers the same references with the same torques, bit for bit, and each bag's outputs are what its
recorded inputs give offline (``analysis.session_replay``); ``--duration`` ends it with exit 0,
Ctrl-C too; what cannot work in one process is refused before anything starts."""
from __future__ import annotations

import signal
import sys
import time
from pathlib import Path

import pytest

from ledyn_ros.bags.reader import BagStream
from test_live import (ROOT, START_TIMEOUT, Watch, check_the_loop, live_proc,  # noqa: F401 - the fixture
                       no_loop_left_behind)

pytestmark = pytest.mark.timeout(600)
DURATION_S = 40.0              # each loop's --duration: start-up (the node compiles), the watch, the end
OURS = ("/sim_arm", "/inverse_dynamics", "/trajectory_publisher", "/ledyn_live")
MATCHED = 200                  # references both loops answered, at least


def _live(*args):
    return live_proc([sys.executable, "-m", "ledyn_ros.experiments.live", *args])


def _qos(info):
    q = info.qos_profile
    return (q.reliability.name, q.durability.name, q.history.name, q.depth)


def outside_view(node) -> dict:
    """What a reader outside sees of the loop's nodes: per topic, its types and the publishers and
    subscriptions of our nodes (with QoS; /clock's subscriptions left out), and each node's services."""
    view = {}
    for name, types in node.get_topic_names_and_types():
        ends = []
        for kind, infos in (("pub", node.get_publishers_info_by_topic(name)),
                            ("sub", node.get_subscriptions_info_by_topic(name))):
            for i in infos:
                who = (i.node_namespace.rstrip("/") + "/" + i.node_name)
                if who in OURS and not (kind == "sub" and name == "/clock"):
                    ends.append((kind, who, i.topic_type, _qos(i)))
        if ends:
            view[name] = (tuple(types), tuple(sorted(ends)))
    for who in OURS:
        view[f"services of {who}"] = tuple(sorted(
            (n, tuple(t)) for n, t in node.get_service_names_and_types_by_node(who[1:], "/")))
    return view


def bag_answers(bag_dir: Path) -> dict:
    """{(q, q̇, q̈) of a reference: ~/total's efforts} from the node's bag."""
    (folder,) = list(bag_dir.iterdir())
    stream = BagStream(folder)
    refs, totals = {}, {}
    for m in stream.messages():
        if m.topic == "/reference":
            msg = stream.decode(m)
            pt = msg.points[0]
            refs[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = (
                tuple(pt.positions), tuple(pt.velocities), tuple(pt.accelerations))
        elif m.topic == "/inverse_dynamics/total":
            msg = stream.decode(m)
            totals[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = tuple(msg.effort)
    assert refs and totals, (len(refs), len(totals))
    return {refs[k]: v for k, v in totals.items() if k in refs}


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    """Each loop run once, watched from outside: {mode: dict(view, diag keys, bag, output, exit)}."""
    import os
    if os.environ.get("LEDYN_IN_NETNS") != "1":
        pytest.fail("ROS tests start rclpy: run them inside scripts/netns-run (make test)")
    tmp = tmp_path_factory.mktemp("one_process")
    watch = Watch()
    runs = {}
    try:
        for mode, extra in (("processes", ["--out", str(tmp / "logs")]), ("one process", ["--one-process"])):
            bags = tmp / mode.replace(" ", "_")
            watch.spin(1.0)                   # what the last run left queued, then forgotten
            proc = _live("--duration", str(DURATION_S), "--record", "--bag-dir", str(bags), *extra)
            watch.diag.clear()
            watch.errors.clear()
            watch.ff_seen = False
            figures = check_the_loop(watch, lambda: proc.poll() is None)
            view = outside_view(watch.node)
            keys = {who: sorted(k for k in d if not k.startswith(("rejected", "received_")))
                    for who, d in watch.diag.items()}
            out, _ = proc.communicate(timeout=DURATION_S + 120)
            runs[mode] = dict(view=view, keys=keys, bags=bags, out=out, exit=proc.returncode, figures=figures)
    finally:
        watch.close()
    return runs


def test_one_process_runs_the_loop_and_stops_after_its_duration(both):
    run = both["one process"]
    assert run["exit"] == 0, run["out"]
    for name in ("sim_arm", "inverse_dynamics", "trajectory_publisher"):
        assert f"ledyn_live: {name} in this process" in run["out"], run["out"]
    assert "the clock handed to 2 node(s) directly" in run["out"], run["out"]
    assert "stopped cleanly" in run["out"] and "tracking error RMS" in run["out"], run["out"]
    assert both["processes"]["exit"] == 0, both["processes"]["out"]


def test_one_process_looks_the_same_from_outside(both):
    one, many = both["one process"], both["processes"]
    assert set(one["view"]) == set(many["view"])
    for key in many["view"]:
        assert one["view"][key] == many["view"][key], key
    assert "/inverse_dynamics/effort_command" in one["view"] and "/clock" in one["view"]
    assert one["keys"] == many["keys"] and set(one["keys"]) == {"sim_arm", "inverse_dynamics"}


def test_one_process_answers_the_same_references_bit_for_bit(both):
    from ledyn_ros.analysis.session_replay import replay
    one, many = (bag_answers(both[m]["bags"]) for m in ("one process", "processes"))
    common = set(one) & set(many)
    print(f"answers: one process {len(one)}, processes {len(many)}, same references {len(common)}")
    assert len(common) >= MATCHED, (len(one), len(many), len(common))
    for ref in common:
        assert one[ref] == many[ref], ref                     # every float of ~/total, bit for bit
    for m in ("one process", "processes"):
        (bag,) = list(both[m]["bags"].iterdir())
        r = replay(bag)
        assert r.samples > MATCHED and r.outputs["total"] == r.recorded["total"], m   # offline, bit for bit


def test_one_process_ctrl_c_stops_it_cleanly(tmp_path):
    proc = _live("--one-process")
    deadline = time.monotonic() + START_TIMEOUT
    lines = []
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        lines.append(line)
        if "real-time factor" in line or not line:
            break
    assert any("real-time factor" in ln for ln in lines), "".join(lines)
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0, "".join(lines) + out
    assert "stopped cleanly" in out, out


@pytest.mark.parametrize("args, word", [(["--out", "logs"], "--out: with --one-process there are no child"),
                                        (["--estimate-payload", "--rerun", "save:p.rrd"], "the payload plots")])
def test_what_cannot_run_in_one_process_is_refused(tmp_path, args, word):
    proc = _live("--one-process", *args)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 2 and word in out, out
    assert not (ROOT / "logs").exists()


def test_one_process_with_the_estimator_the_node_carries_what_the_sim_does():
    """--estimate-payload: payload_estimator in the process too, the one the node takes its payload from."""
    import re
    proc = _live("--one-process", "--estimate-payload", "--sim-payload", "2", "--sim-payload-com", "0,0,0.05",
                 "--duration", "40")
    out, _ = proc.communicate(timeout=240)
    assert proc.returncode == 0, out
    assert "payload_estimator in this process" in out and "the clock handed to 3 node(s)" in out, out
    told = re.findall(r"payload: sim 2\.0 kg, node ([\d.eE+-]+) kg from /payload_estimator", out)
    assert told and abs(float(told[-1]) - 2.0) <= 0.02 * 2.0, out[-3000:]      # issue 25's goal: within 2 %
