"""``ledyn_tables BAG --out DIR`` without the figures extra (matplotlib): a clear message naming
the extra and --no-figures, exit 2, nothing written -- never an ImportError traceback."""
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# matplotlib made unimportable in the child (an entry of None in sys.modules refuses the import)
BLOCKED = ("import sys; sys.modules['matplotlib'] = None; sys.argv[0] = 'ledyn_tables'; "
           "from ledyn_ros.analysis.cli import main; sys.exit(main(sys.argv[1:]))")


def run(*args):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-c", BLOCKED, *args], capture_output=True, text=True, env=env,
                          cwd=ROOT, timeout=120)


def test_out_without_matplotlib_names_the_extra_and_exits_2(tmp_path):
    out = tmp_path / "tables"
    p = run(str(tmp_path / "no_such_bag"), "--out", str(out))
    assert p.returncode == 2, p.stderr
    assert "pip install 'ledyn_ros[figures]'" in p.stderr and "--no-figures" in p.stderr
    assert "Traceback" not in p.stderr and not out.exists()


def test_no_figures_goes_on_without_matplotlib(tmp_path):
    p = run(str(tmp_path / "no_such_bag"), "--out", str(tmp_path / "tables"), "--no-figures")
    assert "matplotlib" not in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert "no_such_bag" in p.stderr                # it went on to the bags (this one is not there)
