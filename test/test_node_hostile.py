"""Hostile and careless input to the node: robot_description that is no URDF, stamps from the far
future or a clock that went back, samples rejected after their estimate, the input queue at a
signal, who may publish the model and the payload, garbage bytes on every input.
"""
import os
import signal
import sys
import time

import numpy as np
import pytest
import rclpy
from mcap.reader import make_reader
from rclpy.serialization import serialize_message
from geometry_msgs.msg import InertiaStamped
from std_msgs.msg import String

from ledyn_ros.dynamics import ModelError, load_model
from ledyn_ros.dynamics.urdf_export import to_urdf
from ledyn_ros.ros import qos
from ledyn_ros.ros.inverse_dynamics_node import (DESCRIPTION_MAX_BYTES, ERROR_MAX_CHARS, bounded,
                                                 description_model, node_matches)
from node_support import (REFERENCE_COMMAND, Client, NodeProcess, Stamps, check_outputs, init_rclpy, live_node,
                               shutdown_rclpy, stamp_origin, unique_ns)

pytestmark = pytest.mark.timeout(300)

MODEL = load_model("puma560")
NAMES = MODEL.joint_names
SEC = 1_000_000_000


# ---- pure parts ---------------------------------------------------------------------------------
_watching: list = []          # while it holds a list, every file this process opens is appended to it


def _audit(event, args):
    if event == "open" and _watching:
        _watching[0].append(args[0])


def _watch_opens() -> list:
    """The paths this process opens from now on (Python's audit hook 'open': builtins.open, os.open,
    io, pathlib), until ``_watching.clear()``; the hook stays, idle."""
    if not getattr(_audit, "installed", False):
        sys.addaudithook(_audit)
        _audit.installed = True
    opened: list = []
    _watching[:] = [opened]
    return opened


def test_robot_description_is_urdf_text_only(tmp_path):
    secret = tmp_path / "secret.yaml"
    secret.write_text("api_key: s3cr3t-value\n")
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    opened = _watch_opens()
    for text in ("stanford", "puma560", str(secret), str(fifo), "/dev/zero", "config/puma560.yaml"):
        opened.clear()
        with pytest.raises(ModelError, match="not URDF text") as exc:
            description_model(text)
        files = [p for p in opened if not str(p).endswith((".py", ".pyc", ".so"))]   # (imports aside)
        assert not files, (text, files)                        # no name, path, FIFO or device opened
        assert "s3cr3t" not in str(exc.value) and "api_key" not in str(exc.value)
    opened.clear()
    open(secret).close()
    assert [p for p in opened if str(p) == str(secret)]        # the watch sees an open
    _watching.clear()
    assert description_model(to_urdf(MODEL)).n == 6
    with pytest.raises(ModelError, match="more than the"):
        description_model("<robot" + " " * DESCRIPTION_MAX_BYTES + "/>")


def test_errors_from_hostile_text_are_bounded():
    huge_joint = ('<robot name="r"><link name="a"/><joint name="' + "B" * 100_000 + '" type="revolute">'
                  '<parent link="a"/><child link="zz"/></joint></robot>')
    with pytest.raises(ModelError) as exc:
        description_model(huge_joint)
    assert len(str(exc.value)) < ERROR_MAX_CHARS + 100, len(str(exc.value))
    assert "more characters]" in str(exc.value)
    assert bounded("x" * 10) == "x" * 10


def test_node_names_in_an_allowed_list():
    assert node_matches(["robot_state_publisher"], "/arm/robot_state_publisher")
    assert node_matches(["/arm/robot_state_publisher"], "/arm/robot_state_publisher")
    assert not node_matches(["/other/robot_state_publisher"], "/arm/robot_state_publisher")
    assert not node_matches(["robot_state"], "/robot_state_publisher")


# ---- the live node ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def live():
    with live_node(NAMES, stamp_origin()) as running:
        yield running


def rejected(client, reason) -> int:
    return int(client.wait_diag(lambda v: True)[f"rejected.{reason}"])


def answer_to(client, stamps, rng, t=None):
    q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
    t = stamps.fresh() if t is None else t
    client.publish_js(NAMES, q, qd, t)
    check_outputs(client.wait_outputs(t), MODEL, q, qd, np.zeros(6), NAMES)
    return t


def test_a_far_future_stamp_is_rejected_and_locks_nothing_out(live, rng):
    proc, client, stamps = live
    before = rejected(client, "stamp_future")
    far = (2**31 - 1) * SEC
    client.publish_js(NAMES, np.zeros(6), np.zeros(6), far)
    answer_to(client, stamps, rng)
    answer_to(client, stamps, rng)
    assert not client.answered(far)
    client.wait_diag(lambda v: int(v["rejected.stamp_future"]) == before + 1)
    # nanosec >= 1e9 is no stamp (it used to be read as extra seconds)
    m = client.js_msg(NAMES, np.zeros(6), np.zeros(6), stamps.fresh())
    m.header.stamp.nanosec = 1_999_999_999
    before = rejected(client, "stamp_range")
    client.pub_js.publish(m)
    answer_to(client, stamps, rng)
    client.wait_diag(lambda v: int(v["rejected.stamp_range"]) == before + 1)
    assert proc.alive()


def test_stamps_that_jump_back_restart_the_order_check(live, rng):
    """A large step back (a restarted sender or clock) is a clock reset: answered at once, with a
    new estimate; ten small steps back in a row restart the order check too."""
    proc, client, stamps = live
    resets = int(client.wait_diag(lambda v: True)["clock_reset"])
    answer_to(client, stamps, rng)
    stamps.t -= 30 * SEC
    answer_to(client, stamps, rng, stamps.next())                        # q̈ = 0: a new estimate
    client.wait_diag(lambda v: int(v["clock_reset"]) == resets + 1)
    # a stamp 0.5 s ahead, then the stream 0.5 s behind it: nine rejected, the tenth restarts
    ahead = answer_to(client, stamps, rng)
    stamps.t = ahead - SEC // 2
    before = rejected(client, "stamp_backwards")
    sent = [stamps.next(SEC // 1000) for _ in range(10)]
    for t in sent:
        client.publish_js(NAMES, np.zeros(6), np.zeros(6), t)
        client.spin_for(0.01)
    client.wait_outputs(sent[-1])
    assert not any(client.answered(t) for t in sent[:-1])
    client.wait_diag(lambda v: int(v["rejected.stamp_backwards"]) == before + 9
                     and int(v["clock_reset"]) == resets + 2)
    answer_to(client, stamps, rng)


def test_switching_state_source_restarts_the_order_check(live, rng):
    proc, client, stamps = live
    answer_to(client, stamps, rng)
    t_late = stamps.t
    stamps.t -= SEC // 2                                            # behind: stamp_backwards
    for value in ("reference", "joint_states"):
        assert client.set_parameters(state_source=value)[0].successful
    answer_to(client, stamps, rng, stamps.next())
    assert stamps.t < t_late


@pytest.mark.parametrize("source", ["joint_states", "reference"])
def test_a_sample_rejected_after_its_estimate_touches_nothing(rng, source):
    """q̇ = 1e200 makes the torques overflow (rejected): the next good sample is differenced against
    the last good one, and its stamp is checked against the last good stamp."""
    with live_node(NAMES, stamp_origin()) as (proc, client, stamps):
        if source == "reference":
            assert client.set_parameters(state_source="reference")[0].successful
            client.warm_up(lambda t: client.publish_ref(NAMES, np.zeros(6), np.zeros(6), np.zeros(6), t), stamps)
        q1, qd1 = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
        t1 = stamps.fresh()
        bad, t_bad = np.full(6, 1e200), t1 + 20_000_000
        t2 = t1 + 10_000_000                                      # after the good one, before the bad one
        q2, qd2, qdd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
        before = rejected(client, "non_finite")
        if source == "joint_states":
            client.publish_js(NAMES, q1, qd1, t1)
            client.wait_outputs(t1)
            client.publish_js(NAMES, q1, bad, t_bad)
            client.wait_diag(lambda v: int(v["rejected.non_finite"]) == before + 1)
            client.publish_js(NAMES, q2, qd2, t_bad + 10_000_000)
            check_outputs(client.wait_outputs(t_bad + 10_000_000), MODEL, q2, qd2,
                          (qd2 - qd1) / ((t_bad + 10_000_000 - t1) * 1e-9), NAMES)
        else:
            client.publish_ref(NAMES, q1, qd1, qdd, t1)
            client.wait_outputs(t1)
            client.publish_ref(NAMES, q1, bad, qdd, t_bad)
            client.wait_diag(lambda v: int(v["rejected.non_finite"]) == before + 1)
            client.publish_ref(NAMES, q2, qd2, qdd, t2)
            check_outputs(client.wait_outputs(t2), MODEL, q2, qd2, qdd, NAMES, terms=REFERENCE_COMMAND)
        assert not client.answered(t_bad)


def test_robot_description_refuses_names_paths_and_floods(tmp_path, rng):
    init_rclpy()
    ns = unique_ns()
    proc = NodeProcess("-p", "model:=robot_description", "-p", "diagnostics_period:=0.2", ns=ns)
    client = Client(ns)
    secret = tmp_path / "secret.yaml"
    secret.write_text("api_key: s3cr3t-value\n")
    try:
        client.wait_connected(proc, inputs=("js", "payload", "description"))
        client.pub_description.publish(String(data=to_urdf(MODEL)))
        values = client.wait_diag(lambda v: v["model"] == "puma560")
        assert values["model_from"].startswith("robot_description topic (from /test_client_"), values
        stamps = Stamps(stamp_origin())
        client.warm_up(lambda t: client.publish_js(NAMES, np.zeros(6), np.zeros(6), t), stamps)
        for text in ("stanford", str(secret)):
            client.pub_description.publish(String(data=text))
            values = client.wait_diag(lambda v: "not URDF text" in v["model_error"])
            assert values["model"] == "puma560" and "s3cr3t" not in values["model_error"]
            res = client.set_parameters(robot_description=text)[0]
            assert not res.successful and "not URDF text" in res.reason and "s3cr3t" not in res.reason
        # a URDF whose error would quote 100 000 characters: bounded everywhere
        flood = ('<robot name="r"><link name="a"/><joint name="' + "B" * 100_000 + '" type="revolute">'
                 '<parent link="a"/><child link="zz"/></joint></robot>')
        client.pub_description.publish(String(data=flood))
        values = client.wait_diag(lambda v: "more characters]" in v["model_error"])
        assert len(values["model_error"]) < ERROR_MAX_CHARS + 100 and values["model"] == "puma560"
        res = client.set_parameters(robot_description=flood)[0]
        assert not res.successful and len(res.reason) < ERROR_MAX_CHARS + 100
        answer_to(client, stamps, rng)
        assert max(len(line) for line in proc.log().splitlines()) < 2 * ERROR_MAX_CHARS
    finally:
        client.close()
        proc.close()
        shutdown_rclpy()


def test_only_allowed_nodes_change_the_payload_and_garbage_is_counted(rng):
    init_rclpy()
    ns = unique_ns()
    allowed = "payload_source_" + ns[2:]
    proc = NodeProcess("-p", f"payload_publishers:=[{allowed}]", "-p", "diagnostics_period:=0.2", ns=ns)
    client = Client(ns)
    other = rclpy.create_node(allowed, namespace=ns)
    try:
        client.wait_connected(proc)
        stamps = Stamps(stamp_origin())
        client.warm_up(lambda t: client.publish_js(NAMES, np.zeros(6), np.zeros(6), t), stamps)
        assert "any node may publish on payload" not in proc.log()
        client.publish_payload(2.0, frame=MODEL.links[-1].name)
        values = client.wait_diag(lambda v: int(v["rejected.unauthorized"]) == 1)
        assert values["payload_mass_kg"] == "0.0" and values["payload_from"] == "(none)"
        assert "(unauthorized)" in proc.log() and "payload from /test_client_" in proc.log()
        # garbage bytes on payload and reference (state_source reference for the latter)
        client.pub_payload.publish(b"\x00\x01\x00\x00\xff\xff\xff\x7fgarbage")
        client.wait_diag(lambda v: int(v["rejected.malformed"]) == 1)
        # the client's publisher leaves; the allowed node's payload is taken and named
        client.node.destroy_publisher(client.pub_payload)
        client.pub_payload = other.create_publisher(InertiaStamped, f"{ns}/payload", qos.PAYLOAD)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            client.publish_payload(2.0, frame=MODEL.links[-1].name)
            rclpy.spin_once(other, timeout_sec=0)
            if client.spin_until(lambda: client.diag_values().get("payload_mass_kg") == "2.0", 0.5):
                break
        values = client.wait_diag(lambda v: v["payload_mass_kg"] == "2.0")
        assert values["payload_from"] == f"{ns}/{allowed}", values["payload_from"]
        q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
        t = stamps.fresh()
        client.publish_js(NAMES, q, qd, t)
        check_outputs(client.wait_outputs(t), MODEL.with_payload(2.0, com=(0, 0, 0), inertia=np.zeros((3, 3))),
                      q, qd, np.zeros(6), NAMES)
        assert client.set_parameters(state_source="reference")[0].successful
        raw = bytes(serialize_message(client.js_msg(NAMES, np.zeros(6), np.zeros(6), stamps.fresh())))
        client.pub_ref.publish(raw[:12])
        client.wait_diag(lambda v: int(v["rejected.malformed"]) == 2)
        assert proc.alive()
    finally:
        other.destroy_node()
        client.close()
        proc.close()
        shutdown_rclpy()


def test_anyone_may_publish_by_default_with_a_warning(live):
    proc, client, stamps = live
    assert "any node may publish on payload" in proc.log()
    client.publish_payload(0.0, frame=MODEL.links[-1].name)
    values = client.wait_diag(lambda v: v["payload_from"] != "(none)")
    assert values["payload_from"].startswith("/test_client_"), values["payload_from"]


def test_a_signal_answers_what_was_already_received(rng, tmp_path):
    """SIGINT while references queue up: every one received before the signal is answered and
    recorded, the last one included."""
    with live_node(NAMES, stamp_origin(), "-p", "record:=true", "-p", f"bag_dir:={tmp_path}") as (proc, client, stamps):
        assert client.set_parameters(state_source="reference")[0].successful
        client.warm_up(lambda t: client.publish_ref(NAMES, np.zeros(6), np.zeros(6), np.zeros(6), t), stamps)
        q, qd, qdd = (rng.uniform(-1, 1, 6) for _ in range(3))
        sent = [stamps.next(1_000_000) for _ in range(300)]
        for t in sent:                                    # faster than the node answers: a queue builds
            client.publish_ref(NAMES, q, qd, qdd, t)
        proc.proc.send_signal(signal.SIGINT)
        while proc.alive():
            client.spin_for(0.05)
        client.spin_for(0.5)
        assert proc.proc.returncode == 0, proc.log()
        assert client.answered(sent[-1]), "the last reference sent before the signal was not answered"
        bags = sorted(tmp_path.rglob("*.mcap"))
        assert len(bags) == 1, list(tmp_path.rglob("*"))
        with open(bags[0], "rb") as f:                  # the mcap library's reader, not ours
            topics = {}
            for _, channel, message in make_reader(f).iter_messages():
                topics.setdefault(channel.topic.rsplit("/", 1)[-1], set()).add(message.publish_time)
        assert sent[-1] in topics["reference"] and sent[-1] in topics["total"]


def test_a_simulated_clock_that_jumps_back_restarts_the_order_check(rng):
    """use_sim_time: /clock going back (a sim reset) restarts the order check and the estimate at
    once, even for a step back smaller than clock_reset_step; counted as clock_reset."""
    from rosgraph_msgs.msg import Clock
    from ledyn_ros.ros.conversions import time_msg
    init_rclpy()
    ns = unique_ns()
    proc = NodeProcess("-p", "use_sim_time:=true", "-p", "diagnostics_period:=0.2", ns=ns)
    client = Client(ns)
    pub_clock = client.node.create_publisher(Clock, "/clock", 10)
    try:
        client.wait_connected(proc)
        assert client.spin_until(lambda: pub_clock.get_subscription_count() >= 1, 30)
        stamps = Stamps(1000 * SEC)

        def tick(t):
            pub_clock.publish(Clock(clock=time_msg(t)))
            client.spin_for(0.05)
        tick(stamps.t)
        client.warm_up(lambda t: (tick(t), client.publish_js(NAMES, np.zeros(6), np.zeros(6), t)), stamps)
        t_last = stamps.fresh()
        tick(t_last)
        answer_to(client, stamps, rng, t_last)
        resets = int(client.wait_diag(lambda v: True)["clock_reset"])
        # the clock goes back 0.4 s: the next state, 0.4 s before the last one, is answered
        t_back = t_last - 400_000_000
        tick(t_back)
        client.wait_diag(lambda v: int(v["clock_reset"]) >= resets + 1)
        answer_to(client, stamps, rng, t_back)
        assert "the node's clock jumped by -0.4" in proc.log(), proc.log()
    finally:
        client.close()
        proc.close()
        shutdown_rclpy()
