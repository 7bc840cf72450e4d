"""Hostile or careless files and paths: a recorder prefix that leaves bag_dir, ledyn_tables writing
over a folder, the table benchmark's bag folder, YAML model files that used to escape the model
error, a decompression bomb in a bag, the bag of a killed recorder (repaired for other readers)."""
import subprocess
import sys
from pathlib import Path

from ledyn_ros.analysis import cli as tables_cli
from ledyn_ros.ros.params import RECORDER
from ledyn_ros.experiments.supervisor import command
from node_support import ROOT


def test_a_recorder_prefix_with_a_path_is_refused(tmp_path):
    spec = RECORDER.by_name["prefix"]
    for bad in ("../x", "a/b", "..", "", "x\\y"):
        assert "plain name" in (spec.reason(bad) or ""), bad
    assert spec.reason("ledyn_run") is None
    bag_dir = tmp_path / "bags"
    out = subprocess.run([sys.executable, "-m", "ledyn_ros.ros.recorder_node", "joint_states", "--bag-dir",
                          str(bag_dir), "--prefix", "../escaped"], capture_output=True, text=True, timeout=120,
                         cwd=ROOT)
    assert out.returncode == 2, out.stdout + out.stderr
    assert "prefix must be a plain name" in out.stderr, out.stderr
    assert not list(tmp_path.rglob("escaped*"))


def test_ledyn_tables_does_not_write_over_a_folder(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    keep = out / "tables.md"
    keep.write_text("mine\n")
    assert tables_cli.main([str(tmp_path / "no_such_bag"), "--out", str(out), "--no-progress"]) == 2
    assert "not an empty folder" in capsys.readouterr().err
    assert keep.read_text() == "mine\n"
    # --force passes the check (and then fails on the missing bag, nothing else)
    assert tables_cli.main([str(tmp_path / "no_such_bag"), "--out", str(out), "--no-progress", "--force"]) == 1
    assert "not an empty folder" not in capsys.readouterr().err


def test_the_table_benchmark_uses_a_folder_of_its_own(tmp_path):
    """A bag planted where the benchmark used to look (/tmp/ledyn_bench) is not used."""
    planted = tmp_path / "ledyn_bench" / "bench_0.005min_planted"
    planted.mkdir(parents=True)
    (planted / "metadata.yaml").write_text("planted\n")
    env = {"TMPDIR": str(tmp_path), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    out = subprocess.run([sys.executable, "benchmarks/bench_tables.py", "--minutes", "0.005", "--modes", "raw"],
                         capture_output=True, text=True, timeout=300, cwd=ROOT, env=env)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "planted" not in out.stdout and "(generated in" in out.stdout, out.stdout
    line = next(x for x in out.stdout.splitlines() if x.startswith("bag: "))
    assert line.startswith(f"bag: {tmp_path}/ledyn_bench_"), line
    assert not [p for p in tmp_path.iterdir() if p.name.startswith("ledyn_bench_")]   # removed afterwards


# ---- YAML model files -------------------------------------------------------------------------------
PUMA_YAML = (ROOT / "config" / "puma560.yaml").read_text()


def alias_bomb() -> str:
    lines = ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, 10):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]")
    return "\n".join(lines) + "\nname: *a9\n"


def model_text(old: str, new: str) -> str:
    assert old in PUMA_YAML, old
    return PUMA_YAML.replace(old, new, 1)


HOSTILE_YAML = {
    "latin1": (b"name: puma\xe9560\n", "not UTF-8: byte 0xe9", None),
    "deep": (("[" * 5000 + "]" * 5000).encode(), "nested more than", None),
    "alias_bomb": (alias_bomb().encode(), "aliases are not accepted", None),
    "joint_name_list": (model_text("name: joint_1", "name: [joint_1, x]").encode(),
                        "must be a non-empty string", "field 'name'"),
    "model_name_mapping": (model_text("name: puma560", "name: {a: 1}").encode(), "must be a non-empty string",
                           "field 'name'"),
    "duplicate_key": (model_text("name: puma560", "name: puma560\nname: other").encode(), "appears twice", None),
}


def limits_case(limits: str) -> bytes:
    return model_text("  - name: joint_1\n", f"  - name: joint_1\n    limits: {limits}\n").encode()


def test_yaml_model_files_that_used_to_escape_the_model_error(tmp_path):
    import tracemalloc
    from ledyn_ros.dynamics import ModelError, load_model
    cases = dict(HOSTILE_YAML)
    cases["limits_order"] = (limits_case("{lower: 2.0, upper: -2.0}"), "lower 2 is above upper -2",
                             "field 'limits.lower'")
    cases["limits_velocity"] = (limits_case("{velocity: -1.0}"), "must be >= 0", "field 'limits.velocity'")
    for case, (data, message, where) in cases.items():
        path = tmp_path / f"{case}.yaml"
        path.write_bytes(data)
        try:
            load_model(str(path))
        except ModelError as exc:
            text = str(exc)
        else:
            raise AssertionError(f"{case}: loaded")
        tracemalloc.start()                              # (slows the parser: measured on a second load)
        try:
            load_model(str(path))
        except ModelError:
            pass
        finally:
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
        assert peak < 50e6, (case, peak)
        assert text.startswith(str(path)) and message in text, (case, text)
        assert where is None or where in text, (case, text)
        assert len(text) < 600, (case, len(text))
    for special in ("/dev/zero",):
        try:
            load_model(special)
        except ModelError as exc:
            assert "not a regular file" in str(exc) or "unknown model" in str(exc), str(exc)


def test_the_node_exits_2_naming_a_hostile_model_file(tmp_path):
    path = tmp_path / "bomb.yaml"
    path.write_text(alias_bomb())
    out = subprocess.run([sys.executable, "-m", "ledyn_ros.ros.inverse_dynamics_node", "--ros-args", "-p",
                          f"model:={path}"], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 2, out.stdout + out.stderr
    assert f"parameter 'model': {path}" in out.stderr and "aliases are not accepted" in out.stderr, out.stderr


# ---- bags -------------------------------------------------------------------------------------------
def bomb_bag(path, declared: int, real: int):
    """An MCAP whose one zstd chunk holds ``real`` zero bytes compressed and declares ``declared``."""
    import zstandard
    from mcap.data_stream import RecordBuilder
    from mcap.records import Chunk, Header
    from ledyn_ros.bags.reader import MCAP_MAGIC
    comp = zstandard.ZstdCompressor(level=3).compressobj()
    block = bytes(2**20)
    data = b"".join(comp.compress(block) for _ in range(real // 2**20)) + comp.flush()
    b = RecordBuilder()
    Header(profile="ros2", library="test").write(b)
    Chunk(compression="zstd", data=data, message_end_time=0, message_start_time=0, uncompressed_crc=0,
          uncompressed_size=declared).write(b)
    path.write_bytes(MCAP_MAGIC + b.end())
    return len(data)


# The child's own peak resident memory: VmHWM belongs to the address space exec made (getrusage's
# ru_maxrss would carry the forking test process's peak into the child).
PEAK_RSS = ("def peak_rss_mb():\n"
            "    for line in open('/proc/self/status'):\n"
            "        if line.startswith('VmHWM:'):\n"
            "            return int(line.split()[1]) / 1024\n")


def test_a_decompression_bomb_is_refused_unread(tmp_path):
    import json
    path = tmp_path / "bomb.mcap"
    size = bomb_bag(path, 2**30, 2**30)
    assert size < 100_000                                        # ~33 kB declaring 1 GiB
    code = (PEAK_RSS + "import json, sys; from ledyn_ros.bags.reader import BagStream; "
            "s = BagStream(sys.argv[1]); n = sum(1 for _ in s.messages()); "
            "print(json.dumps({'n': n, 'bad': s.report.bad_chunks, 'skipped': s.report.skipped, "
            "'rss_mb': peak_rss_mb()}))")
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=120,
                         cwd=ROOT)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["bad"] == 1 and "more than the" in r["skipped"][0] and "not decompressed" in r["skipped"][0], r
    assert r["rss_mb"] < 400, r                                  # the 1 GiB was never allocated
    # ledyn_tables says so and goes on
    out = subprocess.run([sys.executable, "-m", "ledyn_ros.analysis.cli", str(path), "--no-progress"],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 1 and "more than the 67108864 accepted; not decompressed" in out.stderr, \
        out.stdout + out.stderr


KILLED_RECORDER = """
import os, signal, sys
from sensor_msgs.msg import JointState
from ledyn_ros.ros.recording import BagRecorder
from ledyn_ros.ros.conversions import state_msg, time_msg
rec = BagRecorder(sys.argv[1], prefix="killed", chunk_size=4096)
rec.add_topic("/joint_states", JointState)
rec.add_metadata("ledyn_ros", {"model": "puma560"})
for i in range(300):
    t = 1_000_000_000 + i * 1_000_000
    rec.write("/joint_states", state_msg(time_msg(t), ["a", "b"], [0.1 * i, 0.2], [0.3, 0.4]), t, t)
rec.flush()
print(rec.path, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_bag_from_a_killed_recorder_is_repaired_for_other_readers(tmp_path):
    import hashlib
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader
    out = subprocess.run([sys.executable, "-c", KILLED_RECORDER, str(tmp_path)], capture_output=True, text=True,
                         timeout=120, cwd=ROOT)
    assert out.returncode == -9, out.stderr
    bag = Path(out.stdout.strip().splitlines()[-1])
    mcap_file = next(bag.glob("*.mcap"))
    original = hashlib.sha256(mcap_file.read_bytes()).hexdigest()
    assert not (bag / "metadata.yaml").exists()

    def rosbags_count(path):
        with AnyReader([path]) as reader:
            return sum(1 for _ in reader.messages())

    def mcap_count(path):
        with open(path, "rb") as f:
            return sum(1 for _ in make_reader(f).iter_messages())
    # before: neither reader that this project did not write reads it whole
    for count in (lambda: rosbags_count(bag), lambda: mcap_count(mcap_file)):
        try:
            n = count()
        except Exception:  # noqa: BLE001 - each fails in its own way
            n = None
        assert n != 300
    run = command("ledyn_bag_repair", str(bag))               # the installed executable's entry point
    out = subprocess.run(run, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    fixed = bag.with_name(bag.name + "_repaired")
    assert f"wrote {fixed} (300 messages" in out.stdout, out.stdout
    assert rosbags_count(fixed) == 300
    assert mcap_count(next(fixed.glob("*.mcap"))) == 300
    with AnyReader([fixed]) as reader:
        msgs = [reader.deserialize(raw, conn.msgtype) for conn, _, raw in reader.messages()]
        assert [round(float(m.position[0]), 9) for m in msgs] == [round(0.1 * i, 9) for i in range(300)]
        assert reader.topics["/joint_states"].msgtype == "sensor_msgs/msg/JointState"
    import yaml
    meta = yaml.safe_load((fixed / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == 300 and meta["custom_data"]["ledyn_ros.model"] == "puma560"
    # never overwriting: a second repair is refused; the original is untouched
    again = subprocess.run(run, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert again.returncode == 2 and "already exists; not overwritten" in again.stderr, again.stderr
    assert hashlib.sha256(mcap_file.read_bytes()).hexdigest() == original
