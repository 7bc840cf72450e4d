"""``ledyn_tables --parquet DIR``: the per-sample table, read back with pyarrow and with DuckDB.

A bag of the node (recorded split; with ``--model`` also recomputed and computed from its states)
and a bag that rosbags wrote as a robot's recorder would (JointState with efforts, ``--model``):
row count = samples × joints, values equal to what the bag recorded and to ``split_torques`` run
independently on the same states, one Hive partition per bag, counts that agree with the tables'
binned counts; the folder rules (refused when not empty, ``--force``, colliding bag names); a part
appears whole or not at all (a writer killed mid-part leaves nothing a reader sees); row groups and
memory bounded."""
from __future__ import annotations

import csv
import io
import os
import re
import signal
import subprocess
import sys
import textwrap
import tracemalloc
from pathlib import Path

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest

import robot_bags as rb
from test_doc_commands import doc_block
from test_tables_sweep import sweep_bag
from ledyn_ros.analysis import cli, parquet
from test_bag_locations import aws_env, loopback_only  # noqa: F401 - fixtures: dummy AWS keys; loopback only
from ledyn_ros.dynamics import coriolis_error_pct, load_model, split_torques
from ledyn_ros.ros.recording import BagRecorder
from synthetic_run import record_split_run

MODEL = load_model("puma560")
NAMES = list(MODEL.joint_names)
N_NODE = 2500
LOAD = 1.5


def node_bag(folder: Path, rng, prefix="node"):
    """A reference-driven run as the node records it: random states, the load 0 -> 1.5 kg half way,
    the state messages in another joint order than the outputs. Returns (bag, stamps, q, qd, qdd,
    split, loads)."""
    rec = BagRecorder(str(folder), prefix=prefix, chunk_size=16384)
    rec.add_metadata("ledyn_ros", {"model": "puma560", "payload_model": "rigid_body",
                                   "state_source": "reference", "joint_names": ",".join(NAMES)})
    n = N_NODE
    q = rng.uniform(-1.5, 1.5, (n, 6))
    qd = rng.uniform(-2.0, 2.0, (n, 6)) * rng.uniform(0, 1, (n, 1))
    qdd = rng.uniform(-2.0, 2.0, (n, 6))
    loads = np.where(np.arange(n) < n // 2, 0.0, LOAD)
    parts = []
    for load, sl in ((0.0, slice(0, n // 2)), (LOAD, slice(n // 2, n))):
        model = MODEL.carrying("rigid_body", load) if load else MODEL
        parts.append(split_torques(model, q[sl], qd[sl], qdd[sl]))
    s = type(parts[0])(*(np.concatenate([getattr(p, k) for p in parts])
                         for k in ("inertial", "coriolis", "gravity", "total")))
    stamps = 3_000_000_000 + np.arange(n, dtype=np.int64) * 1_000_000
    record_split_run(rec, NAMES, stamps, q, qd, qdd, s, loads=loads, state_source="reference",
                     state_order=[2, 5, 0, 4, 1, 3])
    assert rec.close(), rec.error
    return rec.path, stamps, q, qd, qdd, s, loads


@pytest.fixture(scope="module")
def node(tmp_path_factory):
    return node_bag(tmp_path_factory.mktemp("node_bags"), np.random.default_rng(11))


@pytest.fixture(scope="module")
def robot(tmp_path_factory):
    """A robot's /joint_states with efforts (measured while it held 1 kg), written by rosbags."""
    t, q, qd, qdd = rb.sinusoid(6, 2000, rate_hz=500.0)
    held = MODEL.with_payload(1.0, com=(0.0, 0.0, 0.05), payload_model="rigid_body")
    effort = split_torques(held, q, qd, qdd).total
    perm = [4, 1, 0, 5, 3, 2]
    bag = rb.write_bag(tmp_path_factory.mktemp("robot_bags") / "robot_mcap", "mcap", rb.joint_states_messages(
        "mcap", [NAMES[k] for k in perm], t, q[:, perm], qd[:, perm], effort[:, perm]))
    return bag, t, q, qd, qdd, effort


def table(root: Path) -> pa.Table:
    """The whole folder through pyarrow's dataset (Hive partitions), sorted."""
    t = ds.dataset(root, format="parquet", partitioning="hive").to_table()
    for k, f in enumerate(t.schema):
        if pa.types.is_dictionary(f.type):        # strings to sort by
            t = t.set_column(k, f.name, t[f.name].cast(pa.string()))
    return t.sort_by([("bag", "ascending"), ("source", "ascending"), ("stamp", "ascending"),
                      ("joint_index", "ascending")])


def sql(query: str, root: Path):
    con = duckdb.connect()
    try:
        return con.execute(query.replace("PARTS", f"read_parquet('{root}/*/*.parquet', hive_partitioning = true)"))\
            .fetchall()
    finally:
        con.close()


def col(t: pa.Table, name: str, source: str | None = None) -> np.ndarray:
    if source is not None:
        t = t.filter(pc.equal(t["source"], source))
    return t[name].to_numpy(zero_copy_only=False)


def run_cli(argv, capsys=None) -> int:
    rc = cli.main([*map(str, argv), "--no-progress"])
    if capsys is not None:
        capsys.readouterr()
    return rc


# ----------------------------------------------------------------------------------------------
def test_a_node_bag_gives_its_recorded_split_row_by_row(node, tmp_path, capsys):
    bag, stamps, q, qd, qdd, s, loads = node
    root, out = tmp_path / "samples", tmp_path / "tables"
    assert run_cli([bag, "--parquet", root, "--out", out, "--no-figures", "--bin-width", "0.5"], capsys) == 0
    files = sorted(root.rglob("*"))
    assert [p.relative_to(root).as_posix() for p in files if p.is_file()] == \
        [f"bag={bag.name}/part-00000000.parquet"]
    schema = pq.read_schema(files[-1])
    assert schema.remove_metadata() == parquet.SCHEMA
    assert schema.metadata[b"ledyn_ros.bag"] == bag.name.encode()
    t = table(root)
    assert t.num_rows == N_NODE * 6
    assert set(col(t, "source")) == {"recorded"} and set(col(t, "arm")) == {"puma560"}
    assert set(col(t, "bag")) == {bag.name}
    assert list(col(t, "joint")[:6]) == NAMES and list(col(t, "joint_index")[:6]) == [1, 2, 3, 4, 5, 6]
    assert np.array_equal(col(t, "stamp"), np.repeat(stamps, 6))
    assert np.array_equal(col(t, "time").astype("datetime64[ns]").astype(np.int64), np.repeat(stamps, 6))
    # the recorded values, exactly (float64 through CDR), in model joint order
    for name, want in (("q", q), ("qd", qd), ("qdd", qdd), ("inertial", s.inertial), ("coriolis", s.coriolis),
                       ("gravity", s.gravity)):
        assert np.array_equal(col(t, name), want.reshape(-1)), name
    np.testing.assert_allclose(col(t, "total"), s.total.reshape(-1), rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(col(t, "error_pct"), coriolis_error_pct(s).reshape(-1), rtol=1e-10, atol=1e-12)
    assert np.array_equal(col(t, "load_kg"), np.repeat(loads, 6))
    assert np.array_equal(col(t, "speed"), np.repeat(np.abs(qd).max(axis=1), 6))
    assert t["effort"].null_count == t.num_rows               # no measured effort in a node's bag
    # DuckDB reads the same rows; its counts per (load, speed bin) are the binned table's
    assert sql("SELECT count(*), count(DISTINCT stamp), count(DISTINCT joint) FROM PARTS", root) == \
        [(N_NODE * 6, N_NODE, 6)]
    got = sql("SELECT load_kg, floor(speed / 0.5)::INT AS b, count(DISTINCT stamp) FROM PARTS "
              "GROUP BY ALL ORDER BY 1, 2", root)
    binned = list(csv.DictReader(io.StringIO((out / f"binned_{bag.name}.csv").read_text())))
    assert got == [(float(r["load_kg"]), round(float(r["speed_lo"]) / 0.5), int(r["count"])) for r in binned]
    assert sum(c for *_, c in got) == N_NODE
    # the binned table's max per joint is the Parquet's
    mx = dict(sql("SELECT joint_index, max(error_pct) FROM PARTS GROUP BY 1", root))
    for j in range(1, 7):
        assert max(float(r[f"max{j}"]) for r in binned) == pytest.approx(mx[j], rel=1e-12)


def test_with_a_model_the_recomputed_and_the_states_rows_are_the_split_of_their_own_states(node, tmp_path,
                                                                                            capsys):
    bag, stamps, q, qd, qdd, s, loads = node
    root = tmp_path / "samples"
    assert run_cli([bag, "--model", "puma560", "--payload-model", "rigid_body", "--parquet", root], capsys) == 0
    t = table(root)
    counts = dict(sql("SELECT source, count(*) FROM PARTS GROUP BY 1", root))
    # reference-driven: every recorded sample has a full state, so all are recomputed; the bag's
    # joint_states topic is absent (the node's outputs are not states), so no "states" rows
    assert counts == {"recorded": N_NODE * 6, "recomputed": N_NODE * 6}
    for name in ("q", "qd", "qdd", "load_kg", "stamp"):
        assert np.array_equal(col(t, name, "recomputed"), col(t, name, "recorded")), name
    for name in ("inertial", "coriolis", "gravity", "total"):     # same model, same payload model
        np.testing.assert_allclose(col(t, name, "recomputed"), col(t, name, "recorded"), rtol=1e-9, atol=1e-9)
    # and independently: split_torques on the rows' own states, by load
    n = N_NODE
    qq, vv, aa, ll = (col(t, k, "recomputed").reshape(n, 6) for k in ("q", "qd", "qdd", "load_kg"))
    for load in (0.0, LOAD):
        m = ll[:, 0] == load
        want = split_torques(MODEL.carrying("rigid_body", load) if load else MODEL, qq[m], vv[m], aa[m])
        for name in ("inertial", "coriolis", "gravity", "total"):
            np.testing.assert_allclose(col(t, name, "recomputed").reshape(n, 6)[m], getattr(want, name),
                                       rtol=1e-12, atol=1e-10)


def test_a_robot_bag_with_a_model_gives_the_states_rows_and_the_measured_effort(robot, tmp_path, capsys):
    bag, t_ns, q, qd, qdd, effort = robot
    root, out = tmp_path / "samples", tmp_path / "tables"
    assert run_cli([bag, "--model", "puma560", "--payload-model", "rigid_body", "--parquet", root,
                    "--out", out, "--no-figures"], capsys) == 0
    t = table(root)
    N = len(t_ns) - 2                          # central differences: no centred window at the two ends
    assert t.num_rows == N * 6
    assert set(col(t, "source")) == {"states"} and set(col(t, "arm")) == {MODEL.name}
    inner = slice(1, -1)
    assert np.array_equal(col(t, "stamp"), np.repeat(t_ns[inner], 6))
    assert np.array_equal(col(t, "q"), q[inner].reshape(-1))
    assert np.array_equal(col(t, "qd"), qd[inner].reshape(-1))
    assert np.array_equal(col(t, "effort"), effort[inner].reshape(-1))     # measured, in model order
    est = col(t, "qdd").reshape(N, 6)
    assert np.abs(est - qdd[inner]).max() < 1e-3 * np.abs(qdd).max()      # the estimate, near the exact q̈
    # the split of the rows' own states, computed independently, and its error metric
    sp = split_torques(MODEL, q[inner], qd[inner], est)
    for name in ("inertial", "coriolis", "gravity", "total"):
        np.testing.assert_allclose(col(t, name).reshape(N, 6), getattr(sp, name), rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(col(t, "error_pct").reshape(N, 6), coriolis_error_pct(sp), rtol=1e-9, atol=1e-12)
    assert set(col(t, "load_kg")) == {0.0}
    # DuckDB: measured minus computed per joint is the effort table's mean and RMS over the run
    rows = sql("SELECT joint_index, avg(effort - total), sqrt(avg((effort - total)^2)), count(*) FROM PARTS "
               "GROUP BY 1 ORDER BY 1", root)
    overall = list(csv.DictReader(io.StringIO((out / f"effort_{bag.name}.csv").read_text())))[-1]
    assert overall["speed_lo"] == ""
    for j, mean, rms, count in rows:
        assert count == int(overall[f"count{j}"]) == N
        assert mean == pytest.approx(float(overall[f"mean{j}"]), rel=1e-9, abs=1e-12)
        assert rms == pytest.approx(float(overall[f"rms{j}"]), rel=1e-9)
    binned = list(csv.DictReader(io.StringIO((out / f"binned_states_{bag.name}.csv").read_text())))
    got = sql("SELECT floor(speed / 0.25)::INT, count(DISTINCT stamp) FROM PARTS GROUP BY 1 ORDER BY 1", root)
    assert got == [(round(float(r["speed_lo"]) / 0.25), int(r["count"])) for r in binned]


def readme_query() -> str:
    """The SQL of the README's DuckDB example, as written there."""
    (command,) = [c for c in doc_block("README.md", "duckdb").commands if "duckdb" in c]
    return re.search(r'duckdb\.sql\(\\"(.*)\\"\)', command).group(1)


def test_the_readme_query_gives_tables_2_to_4(tmp_path, monkeypatch, capsys):
    bag = sweep_bag(tmp_path, "stanford")
    assert run_cli([bag, "--parquet", tmp_path / "out" / "samples"], capsys) == 0
    _, run = cli.analyse_bag(bag, progress=False)
    want = sorted((r["arm"], r["load_kg"], r["v"], *(round(r[f"E{j}"], 2) for j in range(1, 7)))
                  for r in run.paper_rows())
    assert len(want) == 18
    monkeypatch.chdir(tmp_path)
    got = duckdb.sql(readme_query()).fetchall()
    assert got == want


def js_node_bag(folder: Path, rng):
    """A joint_states-driven run of the node, 1 kHz, small chunks: the states analysis (``--model``)
    has a JointState topic to read, and the bag splits into many tasks."""
    rec = BagRecorder(str(folder), prefix="js", chunk_size=16384)
    rec.add_metadata("ledyn_ros", {"model": "puma560", "payload_model": "rigid_body",
                                   "state_source": "joint_states", "joint_names": ",".join(NAMES)})
    t, q, qd, qdd = rb.sinusoid(6, 3000)
    loads = np.where(np.arange(len(t)) < 1700, 0.0, LOAD)
    s = split_torques(MODEL, q, qd, qdd)
    record_split_run(rec, NAMES, t, q, qd, qdd, s, loads=loads, state_source="joint_states",
                     state_order=[1, 0, 3, 2, 5, 4])
    assert rec.close(), rec.error
    return rec.path


def test_the_same_table_from_one_task_from_chunk_ranges_and_from_two_workers(tmp_path, capsys):
    bag = js_node_bag(tmp_path / "bags", np.random.default_rng(5))
    common = [bag, "--model", "puma560", "--payload-model", "rigid_body"]
    whole, split, dask2 = tmp_path / "whole", tmp_path / "split", tmp_path / "dask2"
    assert run_cli([*common, "--parquet", whole], capsys) == 0
    assert run_cli([*common, "--parquet", split, "--task-bytes", "60000"], capsys) == 0
    assert run_cli([*common, "--parquet", dask2, "--task-bytes", "60000", "--workers", "2"], capsys) == 0
    parts = sorted(p.relative_to(split).as_posix() for p in split.rglob("*.parquet"))
    assert [p.relative_to(whole).as_posix() for p in whole.rglob("*.parquet")] == \
        [f"bag={bag.name}/part-00000000.parquet"]
    assert len(parts) >= 4 and all(p.startswith(f"bag={bag.name}/part-") for p in parts)
    assert sorted(p.relative_to(dask2).as_posix() for p in dask2.rglob("*.parquet")) == parts
    one = table(whole)
    assert set(one["source"].to_pylist()) == {"recorded", "recomputed", "states"}
    for other in (split, dask2):
        t = table(other)
        assert t.num_rows == one.num_rows and t.equals(one), other.name
    q = "SELECT source, count(*), min(error_pct), max(error_pct), max(stamp) FROM PARTS GROUP BY 1 ORDER BY 1"
    assert sql(q, whole) == sql(q, split) == sql(q, dask2)


def test_one_partition_per_bag_and_the_folder_rules(node, robot, tmp_path, capsys):
    root = tmp_path / "samples"
    node_bag_, robot_bag = node[0], robot[0]
    assert run_cli([node_bag_, robot_bag, "--model", "puma560", "--parquet", root], capsys) == 0
    assert sorted(p.name for p in root.iterdir()) == sorted([f"bag={node_bag_.name}", f"bag={robot_bag.name}"])
    before = sql("SELECT bag, source, count(*) FROM PARTS GROUP BY ALL ORDER BY ALL", root)
    assert [b for b, *_ in before] == sorted([node_bag_.name] * 2 + [robot_bag.name])
    # not empty: refused, nothing touched
    stamp = {p: p.stat().st_mtime_ns for p in root.rglob("*.parquet")}
    assert run_cli([node_bag_, "--parquet", root], None) == 2
    assert "not an empty folder" in capsys.readouterr().err
    assert {p: p.stat().st_mtime_ns for p in root.rglob("*.parquet")} == stamp
    # --force: the node bag's partition replaced (not added to), the other bag's kept
    assert run_cli([node_bag_, "--model", "puma560", "--parquet", root, "--force"], capsys) == 0
    assert sql("SELECT bag, source, count(*) FROM PARTS GROUP BY ALL ORDER BY ALL", root) == before
    # two bags of one name: expand_bags puts each one's folder before it, one partition each
    twin = tmp_path / "other" / robot_bag.name
    twin.parent.mkdir()
    twin.symlink_to(robot_bag)
    assert run_cli([robot_bag, twin, "--model", "puma560", "--parquet", tmp_path / "new"], capsys) == 0
    assert sorted(p.name for p in (tmp_path / "new").iterdir()) == sorted(
        [f"bag={robot_bag.parent.name}_{robot_bag.name}", f"bag=other_{robot_bag.name}"])
    with pytest.raises(parquet.ParquetError, match="would collide"):      # what prepare still refuses
        parquet.prepare(tmp_path / "new2", ["run", "run"])
    # a file where the folder should be
    (tmp_path / "afile").write_text("x")
    assert run_cli([robot_bag, "--parquet", tmp_path / "afile"], None) == 2
    assert "not a folder" in capsys.readouterr().err


def test_a_bag_that_cannot_be_read_leaves_no_part(tmp_path, capsys):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a bag at all" * 100)
    root = tmp_path / "samples"
    assert run_cli([junk, "--parquet", root], None) == 1
    assert "ledyn_tables:" in capsys.readouterr().err
    assert list(root.rglob("*")) == []


def block(N: int, n: int, rng, nan_rows=()):
    q, qd, qdd = (rng.normal(size=(N, n)) for _ in range(3))
    parts = [rng.normal(size=(N, n)) for _ in range(3)]
    for i in nan_rows:
        qdd[i] = np.nan
    return (np.arange(N, dtype=np.int64) * 1000, q, qd, qdd, *parts, sum(parts), np.abs(rng.normal(size=(N, n))),
            np.full(N, 2.0))


def test_row_groups_and_memory_are_bounded(tmp_path, rng):
    n, N, blocks = 7, 4096, 40                        # 1.1 M rows: about nine row groups
    w = parquet.PartWriter(tmp_path, "big", start=12)
    peak = 0
    joints = [f"j{k}" for k in range(n)]
    tracemalloc.start()             # numpy's buffers (pyarrow may wrap them) are traced; pyarrow's pool apart
    try:
        for _ in range(blocks):
            w("states", *block(N, n, rng), joints=joints, arm="x", effort=rng.normal(size=(N, n)))
            peak = max(peak, pa.total_allocated_bytes() + tracemalloc.get_traced_memory()[0])
        path = w.close()
        peak = max(peak, tracemalloc.get_traced_memory()[1])
    finally:
        tracemalloc.stop()
    assert path == tmp_path / "bag=big" / "part-00000012.parquet"
    meta = pq.ParquetFile(path).metadata
    assert meta.num_rows == n * N * blocks
    assert meta.num_row_groups >= n * N * blocks // parquet.ROW_GROUP_ROWS
    assert all(meta.row_group(k).num_rows <= parquet.ROW_GROUP_ROWS for k in range(meta.num_row_groups))
    names = [meta.schema.column(k).name for k in range(meta.num_columns)]
    enc = {name: meta.row_group(0).column(k).encodings for k, name in enumerate(names)}
    assert all("BYTE_STREAM_SPLIT" in enc[c] for c in parquet.BYTE_STREAM_SPLIT), enc
    assert all("RLE_DICTIONARY" in enc[c] for c in parquet.DICTIONARY) and "RLE_DICTIONARY" not in enc["q"]
    # what is held while writing: about a row group of columns (and one block's input), not the part
    one_group = parquet.ROW_GROUP_ROWS * len(parquet.SCHEMA) * 8
    assert peak < 3 * one_group < meta.num_rows * len(parquet.SCHEMA) * 8 / 2, (peak, one_group)


def test_unknown_values_are_null_and_shapes_are_checked(tmp_path, rng):
    w = parquet.PartWriter(tmp_path, "nulls")
    w("recorded", *block(10, 3, rng, nan_rows=(0, 4)), joints=["a", "b", "c"], arm="x")
    with pytest.raises(ValueError, match="source"):
        w("bogus", *block(10, 3, rng), joints=["a", "b", "c"], arm="x")
    with pytest.raises(ValueError, match="shape"):
        w("recorded", *block(10, 3, rng), joints=["a", "b"], arm="x")
    t = pq.read_table(w.close())
    assert t.num_rows == 30 and t["qdd"].null_count == 6 and t["q"].null_count == 0
    assert duckdb.sql(f"SELECT count(*) FROM '{tmp_path}/*/*.parquet' WHERE qdd IS NULL").fetchall() == [(6,)]


def test_bag_names_are_partitions_that_read_back(tmp_path, rng):
    name = "run 1=a%b.mcap"
    w = parquet.PartWriter(tmp_path, name)
    w("recorded", *block(4, 2, rng), joints=["a", "b"], arm="x")
    w.close()
    (folder,) = tmp_path.iterdir()
    assert folder.name == "bag=run%201%3Da%25b.mcap"
    assert set(table(tmp_path)["bag"].to_pylist()) == {name}
    assert sql("SELECT DISTINCT bag FROM PARTS", tmp_path) == [(name,)]             # DuckDB decodes it too
    with pytest.raises(parquet.ParquetError, match="would collide"):
        parquet.prepare(tmp_path / "x", ["a.mcap", "b", "a.mcap"])


KILLED = textwrap.dedent("""
    import os, signal, sys
    import numpy as np
    from ledyn_ros.analysis import parquet
    w = parquet.PartWriter(sys.argv[1], "killed", start=3)
    N, n = 4096, 6
    a = np.ones((N, n))
    for k in range(2 * parquet.ROW_GROUP_ROWS // (N * n) + 2):      # two row groups reach the file
        w("recorded", np.arange(N) + k * N, a, a, a, a, a, a, a, a, np.ones(N), joints=list("abcdef"), arm="x")
    print(w.tmp, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
""")


def test_a_writer_killed_mid_part_leaves_nothing_a_reader_sees(tmp_path):
    proc = subprocess.run([sys.executable, "-c", KILLED, str(tmp_path)], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    tmp = Path(proc.stdout.strip())
    assert tmp.is_file() and tmp.stat().st_size > 0 and tmp.name.startswith(".")   # it was writing
    assert not (tmp.parent / "part-00000003.parquet").exists()
    assert ds.dataset(tmp_path, format="parquet", partitioning="hive").to_table().num_rows == 0
    assert duckdb.sql(f"SELECT count(*) FROM glob('{tmp_path}/*/*.parquet')").fetchall() == [(0,)]
    # a rerun with --force (as a retry would) replaces the partition whole
    parquet.prepare(tmp_path, ["killed"], force=True)
    assert not tmp.exists()


def test_nothing_imports_pyarrow_unless_parquet_is_asked():
    code = ("import sys; from ledyn_ros.analysis import cli; "
            "sys.exit(1 if 'pyarrow' in sys.modules or 'ledyn_ros.analysis.parquet' in sys.modules else 0)")
    assert subprocess.run([sys.executable, "-c", code], env=dict(os.environ)).returncode == 0


# ---- object storage: --parquet s3://bucket/prefix on moto's server (127.0.0.1) ------------------
@pytest.fixture(scope="module")
def lake(aws_env):
    """An S3 server on loopback with an empty bucket ``lake``; yields (endpoint, s3fs)."""
    import s3fs
    from object_storage import moto_server
    with moto_server() as endpoint:
        fs = s3fs.S3FileSystem(endpoint_url=endpoint, skip_instance_cache=True)
        fs.mkdir("lake")
        yield endpoint, fs


def test_parts_written_to_s3_are_the_local_ones(lake, node, robot, tmp_path, capsys, loopback_only):
    endpoint, fs = lake
    bags = [node[0], robot[0], "--model", "puma560"]
    opts = ["--storage-options", f"endpoint_url={endpoint}"]
    assert run_cli([*bags, "--parquet", tmp_path / "local"], capsys) == 0
    assert run_cli([*bags, "--parquet", "s3://lake/runs/samples", *opts], capsys) == 0
    local = sorted(p.relative_to(tmp_path / "local").as_posix() for p in (tmp_path / "local").rglob("*.parquet"))
    fs.invalidate_cache()
    remote = sorted(p[len("lake/runs/samples/"):] for p in fs.find("lake/runs/samples"))
    assert remote == local and len(local) == 2
    # read in place from the bucket, through pyarrow's dataset over the fsspec filesystem
    got = ds.dataset("lake/runs/samples", filesystem=fs, format="parquet", partitioning="hive").to_table()
    assert got.num_rows == table(tmp_path / "local").num_rows
    for k, f in enumerate(got.schema):
        if pa.types.is_dictionary(f.type):
            got = got.set_column(k, f.name, got[f.name].cast(pa.string()))
    order = [("bag", "ascending"), ("source", "ascending"), ("stamp", "ascending"), ("joint_index", "ascending")]
    assert got.sort_by(order).equals(table(tmp_path / "local"))
    # the folder rules hold for a prefix: not empty -> refused; --force replaces, not adds
    assert run_cli([node[0], "--parquet", "s3://lake/runs/samples", *opts], None) == 2
    assert "is not empty" in capsys.readouterr().err
    assert run_cli([node[0], "--model", "puma560", "--parquet", "s3://lake/runs/samples", "--force", *opts],
                   capsys) == 0
    fs.invalidate_cache()
    assert sorted(p[len("lake/runs/samples/"):] for p in fs.find("lake/runs/samples")) == local
    # a bucket that is not there is named before anything runs
    assert run_cli([node[0], "--parquet", "s3://no-such-lake/x", *opts], None) == 2
    assert "no such bucket 'no-such-lake'" in capsys.readouterr().err


KILLED_S3 = textwrap.dedent("""
    import os, signal, sys
    import numpy as np
    from ledyn_ros.analysis import parquet
    w = parquet.PartWriter("s3://lake/killed", "k", storage_options={"endpoint_url": sys.argv[1]})
    a = np.ones((4096, 6))
    for k in range(2 * parquet.ROW_GROUP_ROWS // (4096 * 6) + 2):
        w("recorded", np.arange(4096) + k * 4096, a, a, a, a, a, a, a, a, np.ones(4096), joints=list("abcdef"), arm="x")
    print(w.tmp, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
""")


def test_a_writer_killed_before_its_upload_leaves_nothing_in_the_bucket(lake):
    endpoint, fs = lake
    proc = subprocess.run([sys.executable, "-c", KILLED_S3, endpoint], capture_output=True, text=True, timeout=300)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    tmp = Path(proc.stdout.strip())
    try:
        assert tmp.is_file() and tmp.stat().st_size > 0                   # it was writing
        fs.invalidate_cache()
        assert fs.find("lake/killed") == []
    finally:
        tmp.unlink(missing_ok=True)


def test_two_workers_write_their_parts_to_s3(lake, tmp_path, capsys, loopback_only):
    endpoint, fs = lake
    bag = js_node_bag(tmp_path / "bags", np.random.default_rng(6))
    common = [bag, "--model", "puma560", "--task-bytes", "60000"]
    assert run_cli([*common, "--parquet", tmp_path / "local"], capsys) == 0
    assert run_cli([*common, "--workers", "2", "--parquet", "s3://lake/fleet",
                    "--storage-options", f"endpoint_url={endpoint}"], capsys) == 0
    fs.invalidate_cache()
    local = sorted(p.relative_to(tmp_path / "local").as_posix() for p in (tmp_path / "local").rglob("*.parquet"))
    assert sorted(p[len("lake/fleet/"):] for p in fs.find("lake/fleet")) == local and len(local) >= 4
    got = ds.dataset("lake/fleet", filesystem=fs, format="parquet", partitioning="hive").to_table()
    assert got.num_rows == table(tmp_path / "local").num_rows
