"""Issue 11's engine: bags cut into tasks (ranges of whole MCAP chunks), run in this process or on
a Dask cluster, merged exactly. The tables (text, markdown, csv, the --out files) are byte-identical
between the unsplit one-process run, the split one-process run, ``--workers 1``, ``--workers 2`` and
a ``dask scheduler`` with two ``dask worker`` processes started here (all on 127.0.0.1), for a bag
of the node and a bag of plain JointStates with ``--model`` (issue 18), each with a damaged chunk
in the middle; a worker killed while tasks run is replaced and its task rerun, the result unchanged;
an unreachable scheduler is an error naming it; bad values exit 2."""
from __future__ import annotations

import os
import shlex
import signal
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import robot_bags as rb
from test_doc_commands import doc_block
from ledyn_ros.analysis import cli, fleet
from ledyn_ros.bags.reader import BagError, BagStream, ChunkStream, read_summary, resolve_mcap
from ledyn_ros.dynamics import load_model, split_torques

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
DASK = str(Path(sys.executable).parent / "dask")
TASK_BYTES = 200_000           # small tasks: each bag below is cut into several
MODEL = load_model("puma560")


def damage_middle_chunk(mcap: Path) -> int:
    """Flip bytes inside the data of the middle chunk, its record framing intact (so a sequential
    read skips it and goes on); the chunk's ordinal. An uncompressed chunk without a CRC (rosbags
    writes 0: none) first gets its true CRC, so that the damage is what a reader can see."""
    import struct
    import zlib
    with open(mcap, "rb") as f:
        summary = read_summary(f)
    victim = summary.chunks[len(summary.chunks) // 2]
    data = bytearray(mcap.read_bytes())
    o = victim.offset + 1 + 8 + 24                 # opcode, length, start/end time, uncompressed size
    crc, = struct.unpack_from("<I", data, o)
    clen, = struct.unpack_from("<I", data, o + 4)
    compression = bytes(data[o + 8:o + 8 + clen])
    records = o + 8 + clen + 8
    if compression == b"" and crc == 0:
        struct.pack_into("<I", data, o, zlib.crc32(data[records:victim.offset + victim.length]))
    mid = victim.offset + victim.length - 200
    for k in range(16):
        data[mid + k] ^= 0xA5
    mcap.write_bytes(bytes(data))
    return victim.ordinal


def node_bag(root: Path) -> Path:
    """A run as the node records it (joint_states in, the split out), 12 s at 1 kHz, loads 0 -> 1
    -> 2 kg early on (so late ranges find the payload in effect far before their warm-up), small
    chunks; the middle chunk damaged."""
    from ledyn_ros.ros.recording import BagRecorder
    from synthetic_run import record_split_run
    rec = BagRecorder(str(root), prefix="node", chunk_size=64 * 1024)
    rec.add_metadata("ledyn_ros", {"model": "puma560", "payload_model": "paper",
                                   "state_source": "joint_states", "joint_names": ",".join(MODEL.joint_names)})
    N = 12_000
    k = np.arange(N)
    t = k / 1000.0
    amp = 0.2 + 2.5 * t[:, None] / t[-1]
    ph = np.linspace(0, np.pi, MODEL.n)
    q = 0.4 + amp / 2.0 * np.sin(2.0 * t[:, None] + ph)
    qd = amp * np.cos(2.0 * t[:, None] + ph)
    qdd = -2.0 * amp * np.sin(2.0 * t[:, None] + ph)
    loads = np.where(t < 0.5, 0.0, np.where(t < 1.5, 1.0, 2.0))
    split = type(split_torques(MODEL, q[:2], qd[:2], qdd[:2]))(
        *(np.empty_like(q) for _ in range(4)))
    for load in (0.0, 1.0, 2.0):
        sel = loads == load
        m = MODEL.with_payload(load, payload_model="paper") if load else MODEL
        s = split_torques(m, q[sel], qd[sel], qdd[sel])
        for name in ("inertial", "coriolis", "gravity", "total"):
            getattr(split, name)[sel] = getattr(s, name)
    record_split_run(rec, MODEL.joint_names, 1000 * 10**9 + k * 10**6, q, qd, qdd, split, loads=loads,
                     state_source="joint_states", log_delay_ns=50_000)
    assert rec.close(), rec.error
    damage_middle_chunk(rec.mcap_path)
    return rec.path


def robot_bag(root: Path) -> Path:
    """What ``ros2 bag record`` leaves on a robot (written with rosbags): /joint_states at 1 kHz
    with efforts, in the robot's joint order, a camera topic that fills the chunks, a payload
    message early on, a few messages out of order and repeated; the middle chunk damaged."""
    t_ns, q, qd, qdd = rb.sinusoid(6, 12_000)
    s = split_torques(MODEL, q, qd, qdd)
    perm = [3, 0, 5, 1, 4, 2]
    names = [MODEL.joint_names[k] for k in perm]
    T = rb.ROS2.types
    image = T["sensor_msgs/msg/CompressedImage"]
    msgs = []
    for i in range(len(t_ns)):
        msgs.append(("/joint_states", "sensor_msgs/msg/JointState",
                     rb.joint_state(rb.ROS2, int(t_ns[i]), names, q[i][perm], qd[i][perm],
                                    s.total[i][perm] + 0.1), int(t_ns[i])))
        if i == 300:
            msgs.append(("/payload", "geometry_msgs/msg/InertiaStamped",
                         rb.inertia_stamped(rb.ROS2, int(t_ns[i]), 1.5, ""), int(t_ns[i])))
        if i % 33 == 0:
            hdr = msgs[-1][2].header
            msgs.append(("/camera/image/compressed", "sensor_msgs/msg/CompressedImage",
                         image(header=hdr, format="jpeg", data=np.full(20_000, i % 251, np.uint8)), int(t_ns[i])))
    for i in range(1000, len(msgs) - 10, 997):       # swapped neighbours: out of order, then a repeat
        msgs[i], msgs[i + 1] = msgs[i + 1], msgs[i]
        msgs.insert(i + 5, msgs[i + 4])
    path = rb.write_bag(root / "robot", "mcap", msgs)
    damage_middle_chunk(resolve_mcap(path))
    return path


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet")
    return node_bag(d / "node"), robot_bag(d)


def tables(bags, tmp_path, label, *extra, fmt="text", out=True, model=True):
    """(exit code, stdout, {--out file: bytes}, stderr) of ledyn_tables on both bags."""
    args = [str(b) for b in bags] + ["--no-progress", "--format", fmt, "--no-figures"]
    if model:
        args += ["--model", "puma560"]
    out_dir = tmp_path / f"out_{label}"
    if out:
        args += ["--out", str(out_dir)]
    p = subprocess.run([PY, "-m", "ledyn_ros.analysis.cli", *args, *extra], capture_output=True, text=True,
                       cwd=ROOT)
    files = {str(f.relative_to(out_dir)): f.read_bytes() for f in sorted(out_dir.rglob("*")) if f.is_file()} \
        if out else {}
    return p.returncode, p.stdout, files, p.stderr.replace(str(out_dir), "OUT")


def test_plan_cuts_large_bags_into_ranges_of_whole_chunks(bags):
    node, robot = bags
    tasks = fleet.plan([node, robot], TASK_BYTES, options=fleet.Options(model="puma560"))
    for index, bag in enumerate((node, robot)):
        mine = [t for t in tasks if t.index == index]
        with open(resolve_mcap(bag), "rb") as f:
            summary = read_summary(f)
        assert len(mine) >= 4, "the bag is cut into several tasks"
        owned = [k for t in mine for k in range(*t.owned)]
        assert owned == [c.ordinal for c in summary.chunks]            # every chunk owned once, in order
        assert sum(t.owned_bytes for t in mine) == summary.size       # every byte accounted for once
        for t in mine:
            first, stop = t.owned
            read = [c.ordinal for c in t.spans]
            assert read == list(range(read[0], read[-1] + 1)) and read[0] <= first and read[-1] >= stop - 1
            before = [c for c in t.spans if c.ordinal < first]
            analysed = {cid for cid, ch in summary.channels.items()
                        if fleet.route(ch.topic, summary.type_of(cid), True, None)[0] not in (None, "payload")
                        or fleet.route(ch.topic, summary.type_of(cid), True, None)[1]} - \
                {cid for cid, ch in summary.channels.items() if ch.topic.endswith("payload")}
            present = {cid for c in t.spans if first <= c.ordinal < stop for cid, n in c.counts if n} & analysed
            for cid in present:   # warm-up: 4096 messages of each analysed channel, or the bag's start
                assert read[0] == 1 or sum(c.count(cid) for c in before) >= 4096
        late = [t for t in mine if t.spans[0].ordinal > 1]
        assert late and all(t.payload_spans for t in late), "the payload in effect is found before the warm-up"
    # the cut does not depend on who runs it, and a small bag is one whole task
    assert fleet.plan([node, robot], TASK_BYTES) == fleet.plan([node, robot], TASK_BYTES)
    assert [t.owned for t in fleet.plan([node], None)] == [None]


def test_planning_reads_remote_bags_at_once_and_plans_the_same(bags, tmp_path, monkeypatch):
    """Remote bags (here fsspec's in-memory filesystem) are looked at up to PLAN_THREADS at once —
    two of them meet at a barrier, which a one-at-a-time planner never passes — and the plan, the
    errors and their order are those of the one-thread planner, and of the same bags on disk."""
    import dataclasses
    import threading

    import fsspec

    from ledyn_ros.bags.locations import expand_bags
    node, robot = bags
    mem, root = fsspec.filesystem("memory"), f"/plan_{os.getpid()}"
    for name, bag in (("a_node", node), ("b_robot", robot)):
        for f in Path(bag).iterdir():
            mem.pipe(f"{root}/{name}/{f.name.replace(Path(bag).name, name)}", f.read_bytes())
    try:
        remote = expand_bags([f"memory://{root}/"])
        assert [r.is_local for r in remote] == [False, False]
        listed = remote[1]                       # a bag listed, then deleted before it was planned
        gone = dataclasses.replace(listed, url=listed.url + "_gone", name="gone", data_url=listed.data_url + "_gone")
        refs = [remote[0], gone, remote[1], remote[0]]
        one_errors, many_errors = {}, {}
        one = fleet.plan(refs, TASK_BYTES, errors=one_errors, threads=1)
        meet, look, names, arrivals = threading.Barrier(2, timeout=20), fleet._look, set(), []

        def looked_at_once(bag, target):
            names.add(threading.current_thread().name)
            arrivals.append(bag)
            if len(arrivals) <= 2:
                meet.wait()              # the first two bags are inside _look together, or this raises
            return look(bag, target)
        monkeypatch.setattr(fleet, "_look", looked_at_once)
        many = fleet.plan(refs, TASK_BYTES, errors=many_errors, threads=8)
        assert all(n.startswith("ledyn-plan") for n in names) and len(names) >= 2, names
        assert many == one and len(many) > 3 * len(refs)
        assert many_errors == one_errors and list(one_errors) == [1] and "b_robot.mcap_gone: cannot open" in one_errors[1]
        with pytest.raises(BagError, match="b_robot.mcap_gone"):
            fleet.plan(refs, TASK_BYTES, threads=8)
        local = fleet.plan([node, robot], TASK_BYTES)
        assert [(t.index, t.owned, t.byte_span, t.spans) for t in local] == \
               [(t.index, t.owned, t.byte_span, t.spans) for t in fleet.plan(remote, TASK_BYTES)]
    finally:
        mem.rm(root, recursive=True)


def test_chunk_ranges_read_what_the_sequential_read_reads(bags):
    node, _ = bags
    seq = BagStream(node)
    want = [(m.topic, m.log_time, m.data) for m in seq.messages()]
    with open(resolve_mcap(node), "rb") as f:
        summary = read_summary(f)
        chunks = summary.chunks
        got, reports = [], []
        for a in range(0, len(chunks), 3):
            s = ChunkStream(node, summary)
            mine = range(chunks[a].ordinal, chunks[min(a + 3, len(chunks)) - 1].ordinal + 1)
            got += [(m.topic, m.log_time, m.data) for _, own, m in s.messages(f, chunks[max(0, a - 1):a + 4], mine)
                    if own]
            reports.append(s.report)
    assert got == want
    assert seq.report.bad_chunks == 1
    assert sum(r.bad_chunks for r in reports) == 1 and sum(r.messages for r in reports) == seq.report.messages
    assert [x for r in reports for x in r.skipped] == seq.report.skipped      # same ordinal, same reason
    assert sum(r.chunks for r in reports) == seq.report.chunks


def test_an_unfinished_bag_is_one_task_read_as_before(bags, tmp_path, capsys):
    node, _ = bags
    data = resolve_mcap(node).read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])                   # no summary: SIGKILLed recorder
    with open(cut, "rb") as f:
        assert read_summary(f) is None
    assert [t.owned for t in fleet.plan([cut], TASK_BYTES)] == [None]
    assert cli.main([str(cut), "--no-progress", "--task-bytes", str(TASK_BYTES)]) == 0
    split = capsys.readouterr()
    assert cli.main([str(cut), "--no-progress"]) == 0
    assert capsys.readouterr() == split
    assert "truncated" in split.err


@pytest.fixture(scope="module")
def reference(bags, tmp_path_factory):
    """The unsplit one-process run (one task per bag: the sequential read, as before issue 11)."""
    tmp = tmp_path_factory.mktemp("reference")
    got = {fmt: tables(bags, tmp, fmt, "--task-bytes", str(2**40), fmt=fmt, out=fmt == "text")
           for fmt in ("text", "markdown", "csv")}
    for code, out, files, err in got.values():
        assert code == 0, err
    code, out, files, err = got["text"]
    assert "1 damaged chunk(s) skipped" in out and out.count("damaged chunk") >= 2     # both bags
    assert "Computed with model puma560 from the recorded joint states" in out
    assert "stamp_backwards" in out and "Measured effort minus the computed total" in out
    assert "loads seen 0, 1, 2 kg" in out
    assert {"tables.md", "effort_robot.csv"} <= set(files)
    return got


@pytest.mark.parametrize("mode", ["split", "workers1", "workers2"])
def test_tables_are_identical_split_and_on_local_workers(bags, tmp_path, reference, mode):
    extra = {"split": [], "workers1": ["--workers", "1"], "workers2": ["--workers", "2"]}[mode]
    got = tables(bags, tmp_path, mode, "--task-bytes", str(TASK_BYTES), *extra)
    assert got[0] == 0, got[3]
    assert got[1:3] == reference["text"][1:3]
    assert got[3] == reference["text"][3]                          # the warnings and "wrote" lines too
    if mode != "workers1":
        for fmt in ("markdown", "csv"):
            code, out, _, err = tables(bags, tmp_path, fmt, "--task-bytes", str(TASK_BYTES), *extra,
                                       fmt=fmt, out=False)
            assert code == 0, err
            assert out == reference[fmt][1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop(procs) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def test_tables_are_identical_on_a_dask_scheduler_and_two_dask_workers(bags, tmp_path, reference):
    """doc/fleet.md's block, as written: a ``dask scheduler``, two ``dask worker`` processes (all on
    127.0.0.1; a free port for 8786, the test's bags for bags/fleet), the wait, ledyn_tables."""
    assert Path(DASK).is_file(), "the dask CLI is in the venv"
    port = free_port()
    block = doc_block("doc/fleet.md", "dask scheduler")
    procs, ran = [], None
    logs = tmp_path / "logs"
    logs.mkdir()
    try:
        for k, cmd in enumerate(block.commands):
            cmd = cmd.replace("8786", str(port)).replace(".venv/bin/", str(Path(PY).parent) + "/")
            words = shlex.split(cmd.rstrip("& "))
            if "ledyn_tables" in words[0]:
                words = [PY, "-m", "ledyn_ros.analysis.cli"] + [w for w in words[1:] if w != "bags/fleet"] \
                    + [str(b) for b in bags] + ["--model", "puma560", "--no-figures", "--task-bytes",
                                                str(TASK_BYTES), "--out", str(tmp_path / "out_dask")]
            if cmd.endswith("&"):
                assert "--host" in words and words[words.index("--host") + 1] == "127.0.0.1"
                procs.append(subprocess.Popen(words, stdout=subprocess.DEVNULL, stderr=open(logs / str(k), "w"),
                                              start_new_session=True, cwd=ROOT))
            else:
                ran = subprocess.run(words, capture_output=True, text=True, cwd=ROOT, timeout=900)
                assert ran.returncode == 0, ran.stderr
        assert [p.poll() for p in procs] == [None, None, None], "scheduler and workers still up"
        files = {str(f.relative_to(tmp_path / "out_dask")): f.read_bytes()
                 for f in sorted((tmp_path / "out_dask").rglob("*")) if f.is_file()}
        assert (ran.stdout, files) == reference["text"][1:3]
        assert ran.stderr.replace(str(tmp_path / "out_dask"), "OUT") == reference["text"][3]
        assert "Receive client connection" in (logs / "0").read_text()          # it went through this scheduler
        assert sum("Registered to:" in (logs / str(k)).read_text() for k in (1, 2)) == 2
    finally:
        stop(procs)
    assert all(p.returncode is not None for p in procs)


def test_a_worker_killed_mid_run_is_replaced_and_the_result_unchanged(bags):
    from distributed import Client, LocalCluster
    options = fleet.Options(model="puma560")
    tasks = fleet.plan(list(bags), TASK_BYTES, options=options)
    want = fleet.merged(fleet.run_tasks(tasks, options))
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as cluster, Client(cluster) as client:
        pids = client.run(os.getpid)
        results, killed = [], None
        for r in fleet.run_tasks(tasks, options, scheduler=cluster.scheduler_address):
            results.append(r)
            if killed is None:
                busy = {w: ks for w, ks in client.processing().items() if ks}
                victim = sorted(busy)[0] if busy else None
                if victim is not None:
                    killed = (victim, list(busy[victim]))
                    os.kill(pids[victim], signal.SIGKILL)
        assert killed is not None, "a worker was busy when it was killed"
        stories = [cluster.scheduler.story(k) for k in killed[1]]
        # the killed worker's task was taken off it and processed again elsewhere
        assert any(sum(1 for ev in st if ev[2] == "processing") >= 2 for st in stories), stories
        assert pids[killed[0]] not in client.run(os.getpid).values()
    got = fleet.merged(results)
    assert sorted(got) == sorted(want)
    for k in want:
        assert fingerprint(got[k]) == fingerprint(want[k])


def fingerprint(r: fleet.TaskResult) -> tuple:
    """What the tables print of a bag's merged result."""
    rows = (lambda acc: acc.rows() if acc is not None else None)
    return (r.report.summary(), r.run.samples, rows(r.run.binned), r.run.paper_rows(), r.states.summary(),
            rows(r.states.binned), rows(r.states.effort))


def test_an_unreachable_scheduler_is_an_error_naming_it(bags, tmp_path):
    node, _ = bags
    address = f"tcp://127.0.0.1:{free_port()}"                    # nothing listens there
    p = subprocess.run([PY, "-m", "ledyn_ros.analysis.cli", str(node), "--no-progress", "--scheduler", address],
                       capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 2
    assert address in p.stderr and "cannot connect within 10 s" in p.stderr
    assert p.stdout == ""                                          # no fallback to a local run
    p = subprocess.run([PY, "-m", "ledyn_ros.analysis.cli", str(node), "--no-progress", "--scheduler", "nohost"],
                       capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 2 and "--scheduler nohost: not a scheduler address" in p.stderr and not p.stdout


@pytest.mark.parametrize("bad", [["--workers", "0"], ["--workers", "-1"], ["--workers", "two"],
                                 ["--task-bytes", "0"], ["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"],
                                 ["--workers", "2", "--rrd", "x.rrd"]])
def test_bad_fleet_arguments_exit_2(bags, capsys, bad):
    with pytest.raises(SystemExit) as e:
        cli.main([str(bags[0]), "--no-progress", *bad])
    assert e.value.code == 2
    assert bad[0] in capsys.readouterr().err
