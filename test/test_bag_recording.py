"""BagRecorder: an ordinary rosbag2 MCAP bag, read back with rosbags (a reader this project did
not write); chunks closed by time; bad input and I/O failures never raise or corrupt the bag."""
import json
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.serialization import deserialize_message, serialize_message

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import InertiaStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ledyn_ros.bags.reader import BagStream
from ledyn_ros.ros import qos as node_qos
from ledyn_ros.ros import recording
from ledyn_ros.ros.recording import SEPARATOR, BagRecorder

TOPICS = {
    "joint_states": (JointState, qos_profile_sensor_data),
    "reference": (JointTrajectory, node_qos.REFERENCE),
    "payload": (InertiaStamped, node_qos.PAYLOAD),
    "/inverse_dynamics/effort_command": (Float64MultiArray, node_qos.OUTPUT),
    "/diagnostics": (DiagnosticArray, node_qos.DIAGNOSTICS),
}


def make_messages(rng, n=60):
    """(topic, msg, stamp_ns) with odd string/array lengths (CDR padding in every position)."""
    out = []
    for i in range(n):
        t = 1_700_000_000_000_000_000 + i * 1_000_000
        k = 1 + i % 7
        names = [f"j{'x' * (i % 5)}{j}" for j in range(k)]
        js = JointState(name=names, position=rng.normal(size=k).tolist(),
                        velocity=rng.normal(size=k).tolist(), effort=rng.normal(size=k).tolist()[: i % (k + 1)])
        js.header.stamp.sec, js.header.stamp.nanosec = t // 10**9, t % 10**9
        js.header.frame_id = "f" * (i % 3)
        out.append(("joint_states", js, t))
        if i % 3 == 0:
            tr = JointTrajectory(joint_names=names)
            tr.header.stamp = js.header.stamp
            tr.points = [JointTrajectoryPoint(positions=rng.normal(size=k).tolist(),
                                              velocities=rng.normal(size=k).tolist(),
                                              accelerations=rng.normal(size=k).tolist())]
            out.append(("reference", tr, t))
        if i % 10 == 0:
            p = InertiaStamped()
            p.header.stamp = js.header.stamp
            p.header.frame_id = "link6"
            p.inertia.m = float(i) / 10
            p.inertia.com.z = 0.05
            p.inertia.izz = 1e-3
            out.append(("payload", p, t))
        out.append(("/inverse_dynamics/effort_command", Float64MultiArray(data=rng.normal(size=k).tolist()), t))
        if i % 4 == 0:
            d = DiagnosticArray(status=[DiagnosticStatus(level=b"\x01", name="ledyn" * (i % 3),
                                                         values=[KeyValue(key="rate", value=str(i))])])
            d.header.stamp = js.header.stamp
            out.append(("/diagnostics", d, t))
    return out


def record(tmp_path, msgs, **kw):
    rec = BagRecorder(str(tmp_path / "bags"), prefix="t", **kw)
    assert rec.error is None, rec.error
    for topic, (cls, qos) in TOPICS.items():
        assert rec.add_topic(topic, cls, qos)
        assert rec.add_topic(topic, cls, qos)          # idempotent
    assert rec.add_metadata("ledyn_ros", {"model": "puma560", "payload_model": "paper",
                                          "state_source": "joint_states", "joint_names": "a,b"})
    for k, (topic, msg, t) in enumerate(msgs):
        assert rec.write(topic, msg, t + 1000, t), rec.error
    assert rec.close()
    assert rec.close()                                  # idempotent
    return rec


def test_rosbags_reads_every_message_back(tmp_path, rng):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    msgs = make_messages(rng)
    rec = record(tmp_path, msgs, chunk_size=4096)
    published = {}
    for topic, msg, t in msgs:
        published.setdefault(topic, []).append((msg, t))
    assert rec.counts == {t: len(v) for t, v in published.items()}
    assert rec.path.parent == tmp_path / "bags" and rec.path.name.startswith("t_")
    assert rec.mcap_path == rec.path / f"{rec.path.name}_0.mcap"

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(rec.path) as reader:                     # reads metadata.yaml, then the mcap file
        assert reader.message_count == len(msgs)
        conns = {c.topic: c for c in reader.connections}
        assert set(conns) == set(TOPICS)
        for topic, (cls, qos) in TOPICS.items():
            c = conns[topic]
            assert c.msgtype == recording.type_name_of(cls)
            assert c.msgcount == len(published[topic])
            offered = c.ext.offered_qos_profiles
            assert len(offered) == 1
            assert offered[0].reliability.value == int(qos.reliability)
            assert offered[0].durability.value == int(qos.durability)
            assert offered[0].depth == qos.depth
        seen = {t: 0 for t in TOPICS}
        for conn, log_time, raw in reader.messages():
            msg, stamp = published[conn.topic][seen[conn.topic]]
            decoded = store.deserialize_cdr(raw, conn.msgtype)      # strict: no trailing bytes
            assert log_time == stamp + 1000
            assert deserialize_message(bytes(raw), type(msg)) == msg
            # rclpy's bytes with the uninitialised tail it appends cut off (its padding bytes
            # are not deterministic either, so compare lengths and content, not bytes)
            assert len(raw) <= len(serialize_message(msg))
            if conn.topic == "joint_states":
                assert list(decoded.name) == list(msg.name)
                np.testing.assert_array_equal(decoded.position, msg.position)
            seen[conn.topic] += 1
        assert seen == {t: len(v) for t, v in published.items()}


def test_mcap_layout_is_what_rosbag2_writes(tmp_path, rng):
    msgs = make_messages(rng, 40)
    rec = record(tmp_path, msgs, chunk_size=2048)
    with open(rec.mcap_path, "rb") as f:
        reader = make_reader(f)
        header, summary = reader.get_header(), reader.get_summary()
        assert header.profile == "ros2"
        assert summary.statistics.message_count == len(msgs)
        assert len(summary.chunk_indexes) > 1
        assert {ci.compression for ci in summary.chunk_indexes} <= {"zstd", "lz4"}
        schemas = {s.name: s for s in summary.schemas.values()}
        assert set(schemas) == {recording.type_name_of(c) for c, _ in TOPICS.values()}
        for s in schemas.values():
            assert s.encoding == "ros2msg"
        js = schemas["sensor_msgs/msg/JointState"].data.decode()
        assert js.startswith("# This is a message that holds data")
        assert f"\n{SEPARATOR}\nMSG: std_msgs/Header\n" in js
        assert f"\n{SEPARATOR}\nMSG: builtin_interfaces/Time\n" in js
        assert js.count("MSG: ") == 2                 # each dependency once
        diag = schemas["diagnostic_msgs/msg/DiagnosticArray"].data.decode()
        assert "MSG: diagnostic_msgs/DiagnosticStatus" in diag and "MSG: diagnostic_msgs/KeyValue" in diag
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr"
            q = yaml.safe_load(ch.metadata["offered_qos_profiles"])
            assert isinstance(q, list) and set(q[0]) >= {"history", "depth", "reliability", "durability",
                                                         "deadline", "lifespan", "liveliness"}
            assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["ledyn_ros"]["model"] == "puma560"
        assert yaml.safe_load(meta["rosbag2"]["serialized_metadata"])["message_count"] == len(msgs)
    info = yaml.safe_load((rec.path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 8 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == [rec.mcap_path.name]
    assert info["message_count"] == len(msgs)
    assert {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]} == rec.counts
    assert info["custom_data"]["ledyn_ros.model"] == "puma560"


def test_chunks_close_by_time_without_new_messages(tmp_path):
    rec = BagRecorder(str(tmp_path), chunk_seconds=0.1)
    rec.add_topic("joint_states", JointState, qos_profile_sensor_data)
    for i in range(10):
        assert rec.write("joint_states", JointState(name=["a"], position=[float(i)]), i + 1, i + 1)
    # the bag is still open; the background timer must hand the open chunk to the file
    deadline, got = time.monotonic() + 10.0, 0
    while time.monotonic() < deadline and got < 10:
        with open(rec.mcap_path, "rb") as f:
            got = 0
            try:
                for r in StreamReader(f).records:
                    got += type(r).__name__ == "Message"
            except Exception:  # noqa: BLE001 - the file is unfinished: reading stops at its end
                pass
        time.sleep(0.02)
    assert got == 10
    assert rec.close()


def test_bad_input_is_refused_and_the_bag_stays_good(tmp_path):
    from rosbags.rosbag2 import Reader
    rec = BagRecorder(str(tmp_path))
    assert rec.add_topic("joint_states", JointState, qos_profile_sensor_data)
    assert not rec.add_topic("bogus", object, None)                # not a message class
    assert rec.error and "bogus" in rec.error
    assert not rec.write("joint_states", Float64MultiArray(data=[1.0]), 1, 1)   # wrong type
    assert "JointState" in rec.error
    assert not rec.write("joint_states", JointState(), -5, 1)      # negative time
    assert not rec.write("nowhere", b"\x00\x01\x00\x00", 1, 1)     # bytes to an unknown topic
    assert rec.write("joint_states", JointState(name=["a"]), 10, 10)
    assert rec.write("other", JointState(name=["b"]), 11, 11)      # unknown topic, a message: added
    assert rec.close()
    assert not rec.write("joint_states", JointState(), 12, 12)     # closed
    with Reader(rec.path) as reader:
        assert reader.message_count == 2
        assert {c.topic for c in reader.connections} == {"joint_states", "other"}


def test_never_overwrites_an_existing_bag(tmp_path, monkeypatch):
    import datetime as real

    class Frozen(real.datetime):
        @classmethod
        def now(cls, tz=None):
            return real.datetime(2026, 1, 2, 3, 4, 5, 678901)

    monkeypatch.setattr(recording._dt, "datetime", Frozen)
    first = BagRecorder(str(tmp_path))
    assert first.error is None
    assert first.path.name == "ledyn_20260102_030405_678901"
    second = BagRecorder(str(tmp_path))
    assert second.error and "already exists" in second.error
    assert not second.add_topic("joint_states", JointState, 10)
    assert not second.write("joint_states", JointState(), 1, 1)
    assert not second.close()
    first.add_topic("joint_states", JointState, 10)
    assert first.write("joint_states", JointState(), 1, 1)
    assert first.close()
    with open(first.mcap_path, "rb") as f:
        assert make_reader(f).get_summary().statistics.message_count == 1


@pytest.mark.parametrize("where", ["under_a_file", "proc"])
def test_unwritable_bag_dir_gives_an_error_not_an_exception(tmp_path, where):
    if where == "under_a_file":
        (tmp_path / "file").write_text("x")
        bag_dir = str(tmp_path / "file" / "bags")
    else:
        bag_dir = "/proc/ledyn_no_such_dir/bags"
    rec = BagRecorder(bag_dir)
    assert rec.error and "cannot create bag" in rec.error
    assert not rec.ok
    assert not rec.add_topic("joint_states", JointState, 10)
    assert not rec.write("joint_states", JointState(), 1, 1)
    assert not rec.close()


DISK_FULL_SCRIPT = r"""
import json, random, sys
from sensor_msgs.msg import JointState
from ledyn_ros.ros.recording import BagRecorder
rec = BagRecorder(sys.argv[1], chunk_size=2048, chunk_seconds=0.05)
rec.add_topic("joint_states", JointState, 10)
ok = failed = 0
for i in range(400):
    m = JointState(name=["joint_%d" % j for j in range(64)], position=[random.random() for _ in range(64)])
    if rec.write("joint_states", m, i + 1, i + 1):
        ok += 1
    else:
        failed += 1
closed = rec.close()
print(json.dumps({"ok": ok, "failed": failed, "error": rec.error, "closed": closed,
                  "mcap": str(rec.mcap_path)}))
sys.stdout.flush()
# the bag as far as it got is still readable
from ledyn_ros.bags.reader import BagStream
s = BagStream(rec.mcap_path)
n = sum(1 for _ in s.messages())
print(json.dumps({"readable": n, "complete": s.report.complete}))
"""


@pytest.mark.timeout(120)
@pytest.mark.needs_netns      # a tiny tmpfs in a mount namespace of its own (unshare -m)
def test_disk_full_is_an_error_and_the_process_keeps_going(tmp_path):
    if shutil.which("unshare") is None:
        pytest.fail("unshare (util-linux) is needed for the tiny-tmpfs disk-full test")
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    script = tmp_path / "fill.py"
    script.write_text(DISK_FULL_SCRIPT)
    cmd = ["unshare", "-m", "sh", "-c",
           f"mount -t tmpfs -o size=48k ledyn_tiny {mnt} && exec {sys.executable} {script} {mnt}/bags"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=100)
    assert p.returncode == 0, p.stderr
    lines = [json.loads(x) for x in p.stdout.splitlines() if x.startswith("{")]
    res, back = lines[0], lines[1]
    assert res["ok"] > 0 and res["failed"] > 0
    assert res["ok"] + res["failed"] == 400
    assert "No space left" in res["error"] and "disk full" in res["error"]
    assert res["closed"] is False
    assert 0 < back["readable"] <= res["ok"] and back["complete"] is False


def test_message_definitions_come_from_the_installed_share_dirs():
    text = recording.message_definition("trajectory_msgs/msg/JointTrajectory")
    blocks = text.split(f"\n{SEPARATOR}\n")
    heads = [b.splitlines()[0] for b in blocks[1:]]
    assert heads == ["MSG: std_msgs/Header", "MSG: builtin_interfaces/Time",
                     "MSG: trajectory_msgs/JointTrajectoryPoint", "MSG: builtin_interfaces/Duration"]
    assert recording.type_name_of(JointState) == "sensor_msgs/msg/JointState"
    assert recording.type_name_of("std_msgs/Float64MultiArray") == "std_msgs/msg/Float64MultiArray"
    with pytest.raises(recording.RecordingError):
        recording.message_definition("no_such_pkg/msg/Nothing")
    q = yaml.safe_load(recording.offered_qos_yaml(node_qos.PAYLOAD))[0]
    assert q["reliability"] == int(ReliabilityPolicy.RELIABLE)
    assert q["durability"] == int(DurabilityPolicy.TRANSIENT_LOCAL)
    assert q["deadline"] == {"sec": 9223372036, "nsec": 854775807}
    assert BagStream  # the reader used by the analysis is importable without rclpy state
