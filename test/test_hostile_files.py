"""Hostile or careless files and paths: a recorder prefix that leaves bag_dir, ledyn_tables writing
over a folder, the table benchmark's bag folder."""
import subprocess
import sys

from ledyn_ros.analysis import cli as tables_cli
from ledyn_ros.ros.params import RECORDER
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
