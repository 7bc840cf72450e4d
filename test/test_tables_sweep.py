"""ledyn_tables on recorded bags: Tables 2-4 from a recorded sweep equal the core's to 1e-9;
speed-binned statistics and speed limits on other runs; recomputation with a chosen model;
truncated, damaged and non-bag files."""
import csv
import io

import numpy as np
import pytest

from ledyn_ros.analysis import bag_tables, cli, paper
from ledyn_ros.bags.reader import BagError, BagStream, resolve_mcap
from ledyn_ros.dynamics import coriolis_error_pct, load_model, split_torques
from ledyn_ros.ros.recording import BagRecorder
from synthetic_run import record_split_run

REPEATS = 3


def sweep_bag(tmp_path, arm, state_source="reference"):
    """The report's sweep as the node would record it: every operating point, 0/1/2 kg."""
    base = load_model(arm)
    rec = BagRecorder(str(tmp_path / "bags"), prefix=arm, chunk_size=4096)
    rec.add_metadata("ledyn_ros", {"model": arm, "payload_model": "paper", "state_source": state_source,
                                   "joint_names": ",".join(base.joint_names)})
    t = 1_000_000_000
    for load in paper.LOADS_BY_TABLE.values():
        model = base.with_payload(load, payload_model="paper") if load else base
        for v in paper.OPERATING_V:
            q, qd, qdd = (np.tile(x, (REPEATS, 1)) for x in paper.operating_state(model, v))
            s = split_torques(model, q, qd, qdd)
            record_split_run(rec, base.joint_names, t + np.arange(REPEATS) * 1_000_000, q, qd, qdd, s,
                             loads=np.full(REPEATS, load), state_source=state_source)
            t += 10_000_000
    assert rec.close(), rec.error
    return rec.path


@pytest.fixture(scope="module")
def sweeps(tmp_path_factory):
    d = tmp_path_factory.mktemp("sweeps")
    return {arm: sweep_bag(d, arm) for arm in paper.ARMS}


def test_tables_from_a_recorded_sweep_equal_the_core(sweeps):
    direct = {(r["table"], r["arm"], r["v"]): r for r in paper.compute_rows()}
    got = []
    for arm, bag in sweeps.items():
        stream, run = cli.analyse_bag(bag, progress=False)
        assert stream.report.complete and stream.report.bad_chunks == 0
        assert run.samples == 3 * len(paper.OPERATING_V) * REPEATS
        assert run.is_paper_run()
        assert run.unmatched == 0 and run.incomplete == 0
        assert run.max_recorded_error_diff < 1e-9          # the recorded coriolis_error agrees
        rows = run.paper_rows()
        assert len(rows) == 3 * len(paper.OPERATING_V)
        got += rows
    assert {(r["table"], r["arm"], r["v"]) for r in got} == set(direct)
    for r in got:
        d = direct[(r["table"], r["arm"], r["v"])]
        assert r["count"] == REPEATS and r["spread"] == 0.0
        for i in range(1, 7):
            assert abs(r[f"E{i}"] - d[f"E{i}"]) <= 1e-9 * max(1.0, abs(d[f"E{i}"])), (r, d, i)
    # the report's layout, beside the published values, is the paper module's
    assert bag_tables.paper_table(got, "text") == paper.format_comparison(
        [r for r in got], fmt="text")


def test_cli_writes_tables_csv_markdown_and_figures(sweeps, tmp_path, capsys):
    out = tmp_path / "out"
    rc = cli.main([str(sweeps["puma560"]), str(sweeps["stanford"]), "--out", str(out), "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "Table 2. Load = 0 kg" in text and "Table 4. Load = 2 kg" in text
    assert "Largest operating speed with the error under 5 %" in text
    md = (out / "tables.md").read_text()
    assert "| v | Stanford E1" in md
    rows = list(csv.DictReader(io.StringIO((out / "paper_tables.csv").read_text())))
    direct = {(int(r["table"]), r["arm"], float(r["v"])): r for r in paper.compute_rows()}
    assert len(rows) == len(direct) == 36
    for r in rows:
        d = direct[(int(r["table"]), r["arm"], float(r["v"]))]
        assert float(r["E3"]) == pytest.approx(d["E3"], rel=1e-5)      # CSV keeps 6 digits
    pngs = sorted((out / "figures").glob("*.png"))
    assert [p.name for p in pngs] == ["fig1_case1.png", "fig2_case2.png", "fig3_case3.png"]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    lim = list(csv.DictReader(io.StringIO((out / "paper_tables_limits.csv").read_text())))
    assert len(lim) == 2 * 3 * 6


def test_paper_speed_limit_follows_its_definition():
    rows = [{"arm": "x", "load_kg": 0.0, "v": v, "E1": e1, "E2": e2}
            for v, e1, e2 in [(0.5, 1.0, 9.0), (1.0, 4.9, 1.0), (1.5, 5.0, 1.0), (2.0, 1.0, 1.0)]]
    lim = {r["joint"]: r for r in bag_tables.paper_limits(rows, 2, 5.0)}
    assert lim[1]["limit"] == 1.0 and lim[1]["first_above"] == 1.5      # not 2.0: must hold all the way
    assert lim[2]["limit"] is None and lim[2]["first_above"] == 0.5
    lim = {r["joint"]: r for r in bag_tables.paper_limits(rows, 2, 50.0)}
    assert lim[1]["limit"] == 2.0 and lim[1]["all_below"]


def random_run_bag(tmp_path, rng, n=3000):
    """A non-paper run from joint_states with the load changing half way (0 -> 1.5 kg)."""
    base = load_model("puma560")
    rec = BagRecorder(str(tmp_path / "bags"), prefix="random", chunk_size=16384)
    rec.add_metadata("ledyn_ros", {"model": "puma560", "payload_model": "rigid_body",
                                   "state_source": "joint_states", "joint_names": ",".join(base.joint_names)})
    q = rng.uniform(-1.5, 1.5, (n, 6))
    qd = rng.uniform(-2.0, 2.0, (n, 6)) * rng.uniform(0, 1, (n, 1))
    qdd = rng.uniform(-2.0, 2.0, (n, 6))
    loads = np.where(np.arange(n) < n // 2, 0.0, 1.5)
    out = []
    for load, sl in ((0.0, slice(0, n // 2)), (1.5, slice(n // 2, n))):
        model = base.with_payload(load, payload_model="rigid_body") if load else base
        out.append(split_torques(model, q[sl], qd[sl], qdd[sl]))
    s = type(out[0])(*(np.concatenate([getattr(o, k) for o in out]) for k in ("inertial", "coriolis", "gravity", "total")))
    # the joint order of the state messages must not matter (the outputs carry model order)
    stamps = 5_000_000_000 + np.arange(n) * 1_000_000
    record_split_run(rec, base.joint_names, stamps, q, qd, qdd, s, loads=loads, state_source="joint_states",
                     state_order=[3, 0, 5, 1, 4, 2])
    assert rec.close()
    err = coriolis_error_pct(s)
    return rec.path, q, qd, loads, err


def test_binned_statistics_and_limits_on_another_run(tmp_path, rng):
    bag, q, qd, loads, err = random_run_bag(tmp_path, rng)
    stream, run = cli.analyse_bag(bag, bin_width=0.5, progress=False)
    assert not run.is_paper_run()
    assert run.payloads_seen == [0.0, 1.5]
    rows = run.binned.rows()
    speed = np.max(np.abs(qd), axis=1)
    b = np.floor(speed / 0.5)
    assert sum(r["count"] for r in rows) == len(speed)
    for r in rows:
        m = (loads == r["load_kg"]) & (b == round(r["speed_lo"] / 0.5))
        assert r["count"] == int(m.sum())
        assert r["speed_max"] == pytest.approx(speed[m].max())
        for j in range(6):
            e = err[m, j]
            assert r[f"max{j + 1}"] == pytest.approx(e.max(), rel=1e-12)
            for key, p in ((f"median{j + 1}", 0.5), (f"p95_{j + 1}", 0.95)):
                exact = np.sort(e)[max(1, int(np.ceil(p * len(e)))) - 1]
                assert r[key] == pytest.approx(exact, rel=0.012), (key, r["load_kg"], r["speed_lo"])
    lim = bag_tables.speed_limits(rows, 6, 5.0, "p95")
    for L in lim:
        rr = sorted((r for r in rows if r["load_kg"] == L["load_kg"]), key=lambda r: r["speed_lo"])
        ok = [r[f"p95_{L['joint']}"] < 5.0 for r in rr]
        k = ok.index(False) if False in ok else len(ok)
        assert L["limit"] == (rr[k - 1]["speed_max"] if k else None)
    text = bag_tables.format_binned(rows, 6, "text")
    assert "med/p95/max" in text and "1.5" in text


def test_recompute_from_shuffled_joint_states(tmp_path, rng):
    bag, q, qd, loads, err = random_run_bag(tmp_path, rng, n=400)
    re = bag_tables.Recompute("puma560", "rigid_body")
    _, run = cli.analyse_bag(bag, recompute=re, progress=False)
    # q̈ from joint_states is a difference of velocities (the first state has none), so only the
    # parts that do not depend on q̈ must agree -- and they do only if the joints were matched
    # by name and the load change was followed
    assert re.skipped == 1 and re.samples == 399
    assert re.max_diff["gravity"].max() < 1e-9
    assert re.max_diff["coriolis"].max() < 1e-9
    assert re.max_diff["inertial"].max() > 1e-3


def test_recompute_matches_the_recording_with_the_same_model_only(sweeps, tmp_path, capsys):
    same = bag_tables.Recompute("puma560", "paper")
    _, run = cli.analyse_bag(sweeps["puma560"], recompute=same, progress=False)
    assert same.samples == run.samples and same.skipped == 0
    assert max(v.max() for v in same.max_diff.values()) < 1e-9
    other = bag_tables.Recompute("puma560", "rigid_body")
    _, run2 = cli.analyse_bag(sweeps["puma560"], recompute=other, progress=False)
    assert other.max_diff["inertial"].max() > 1e-6             # the loaded points differ
    re_rows = {(r["load_kg"], r["v"]): r for r in run2.paper_rows(recomputed=True)}
    rec_rows = {(r["load_kg"], r["v"]): r for r in run2.paper_rows()}
    assert re_rows[(0.0, 1.0)]["E1"] == pytest.approx(rec_rows[(0.0, 1.0)]["E1"], rel=1e-9)   # no load: same
    assert any(abs(re_rows[(2.0, 1.0)][f"E{j}"] - rec_rows[(2.0, 1.0)][f"E{j}"])
               > 1e-6 * abs(rec_rows[(2.0, 1.0)][f"E{j}"]) for j in range(1, 7))
    rc = cli.main([str(sweeps["puma560"]), "--model", "puma560", "--payload-model", "rigid_body", "--no-progress"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "Recomputed with model puma560, payload model rigid_body" in text
    assert "Tables 2-4 from the bags (recomputed with puma560)" in text


def test_truncated_bag_reads_what_it_can(sweeps, tmp_path, capsys):
    data = resolve_mcap(sweeps["stanford"]).read_bytes()
    total = BagStream(sweeps["stanford"])
    n_all = sum(1 for _ in total.messages())
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.5)])
    s = BagStream(cut)
    n = sum(1 for _ in s.messages())
    assert 0 < n < n_all
    assert not s.report.complete and "truncated" in s.report.error
    assert "of %d bytes" % len(data[: int(len(data) * 0.5)]) in s.report.summary()
    assert cli.main([str(cut), "--no-progress"]) == 0               # something was read
    err = capsys.readouterr().err
    assert "warning" in err and f"{n} messages" in err
    tiny = tmp_path / "tiny.mcap"
    tiny.write_bytes(data[:40])                                      # header only, no chunk
    assert cli.main([str(tiny), "--no-progress"]) == 1
    assert "nothing could be read" in capsys.readouterr().err


def test_damaged_chunk_is_skipped_and_reading_goes_on(sweeps, tmp_path):
    from mcap.reader import make_reader
    src = resolve_mcap(sweeps["puma560"])
    with open(src, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) >= 3
    data = bytearray(src.read_bytes())
    victim = chunks[len(chunks) // 2]
    mid = victim.chunk_start_offset + victim.chunk_length - 40       # inside the compressed data
    for k in range(8):
        data[mid + k] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    s = BagStream(bad)
    n_all = sum(1 for _ in BagStream(src).messages())
    n = sum(1 for _ in s.messages())
    assert s.report.bad_chunks == 1 and s.report.complete
    assert 0 < n < n_all
    assert "damaged chunk" in s.report.summary()


def test_a_file_that_is_not_a_bag_is_a_clear_error(tmp_path, capsys):
    junk = tmp_path / "notes.txt"
    junk.write_text("these are not the bags you are looking for\n")
    with pytest.raises(BagError, match="not an MCAP file"):
        BagStream(junk)
    assert cli.main([str(junk), "--no-progress"]) == 1
    assert "not an MCAP file" in capsys.readouterr().err
    empty_dir = tmp_path / "empty"
    empty_dir.mkdir()
    assert cli.main([str(empty_dir), "--no-progress"]) == 1
    assert "without an .mcap or .db3 file" in capsys.readouterr().err
    assert cli.main([str(tmp_path / "missing"), "--no-progress"]) == 1
    assert "no such file" in capsys.readouterr().err


def test_bags_without_ros_graph_need_no_rclpy_in_the_analysis():
    import subprocess
    import sys
    code = ("import sys; import ledyn_ros.analysis.cli, ledyn_ros.analysis.bag_tables, "
            "ledyn_ros.bags.reader; print('rclpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_cli_csv_on_the_terminal_and_an_rrd(sweeps, tmp_path, capsys):
    rrd = tmp_path / "run.rrd"
    assert cli.main([str(sweeps["stanford"]), "--format", "csv", "--rrd", str(rrd), "--no-progress"]) == 0
    out = capsys.readouterr().out
    body = [ln for ln in out.splitlines() if ln and not ln.startswith("#")]
    rows = list(csv.DictReader(io.StringIO("\n".join(body))))
    assert len(rows) == 18 and {r["arm"] for r in rows} == {"stanford"}
    assert rrd.is_file() and rrd.stat().st_size > 1000
    from rerun_support import read_scalars
    scalars = read_scalars(rrd)
    assert any("coriolis" in k for k in scalars)
