"""A PNG of each tab of the Rerun recordings, taken by the Rerun viewer itself, for the docs.

    .venv/bin/python -m ledyn_ros.viz.screenshots [--out doc/images] [--size 1400x860] [--keep DIR]
    .venv/bin/python -m ledyn_ros.viz.screenshots --payload FILE.payload.rrd [--out doc/images]

Makes two recordings through ``RerunSink`` (no ROS): ``live``, the Stanford arm following the
trajectory publisher's sinusoids for 12 s at 200 Hz as the node logs it (force parts, error, the
state) with the sim arm's joint states beside it, and ``sweep``, the report's operating points
(q = 0.4, q̇ = q̈ = v for v = 0.5 … 3.0 and 0, 1, 2 kg, report eq. 18) as the node logs a
reference-driven sweep (each point a marker). Then, for each tab, it writes a blueprint with that
tab active and runs the viewer shipped with rerun-sdk, ``rerun REC.rrd TAB.rbl --screenshot-to
PNG``, in a virtual X display (``xvfb-run``) with software Vulkan (Mesa's lavapipe). Those two come
from Debian (``apt-get install xvfb mesa-vulkan-drivers``); without them it says so and exits 2.
The viewer runs inside ``scripts/netns-run`` (it opens a gRPC server of its own): the script
re-executes itself there. ``--payload``: instead, each tab of a recording ledyn_live's payload plots
wrote (``viz.payload_plots``, doc/payload.md), ``rerun_payload_<tab>.png``.
"""
from __future__ import annotations

import argparse
import glob
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from ..dynamics import load_model, split_torques
from ..dynamics.metric import coriolis_error_pct
from ..sim.trajectory import SinusoidTrajectory
from .rerun_sink import RerunSink, viewer_env, viewer_executable

ROOT = Path(__file__).resolve().parents[2]
NETNS_RUN = ROOT / "scripts" / "netns-run"
T0 = 1_765_000_000_000_000_000           # ns: any ROS-like stamp
VULKAN_ICDS = "/usr/share/vulkan/icd.d/lvp_icd*.json"
SCREENSHOT_TIMEOUT_S = 300


def missing_tools() -> list[str]:
    """What the screenshots need from the system and is not there (empty: all there)."""
    missing = []
    if not shutil.which("xvfb-run") or not shutil.which("Xvfb"):
        missing.append("xvfb (xvfb-run, Xvfb)")
    if not glob.glob(VULKAN_ICDS):
        missing.append("mesa-vulkan-drivers (lavapipe, software Vulkan)")
    if viewer_executable() is None:
        missing.append("the rerun viewer of rerun-sdk (rerun_cli/rerun)")
    return missing


def live_recording(path: Path, seconds: float = 12.0, rate: float = 200.0):
    """The Stanford arm on the trajectory publisher's sinusoids, logged as the node and the sim do."""
    model = load_model("stanford")
    ref = SinusoidTrajectory(model)
    t = np.arange(int(seconds * rate)) / rate
    q, qd, qdd = (np.array(x) for x in zip(*(ref.sample(float(x)) for x in t)))
    s = split_torques(model, q, qd, qdd)
    err = coriolis_error_pct(s)
    stamps = T0 + np.round(t * 1e9).astype(np.int64)
    sink = RerunSink(f"save:{path}", model.joint_names, model=model,
                     recording_name="stanford /inverse_dynamics (screenshots)")
    for i, stamp in enumerate(stamps):
        sink.log_sample(int(stamp), s.inertial[i], s.coriolis[i], s.gravity[i], s.total[i], err[i], q[i], qd[i])
        sink.log_joint_state(int(stamp), q[i], qd[i], effort=s.total[i], prefix="sim")
    sink.flush()
    return sink


def sweep_recording(path: Path):
    """The report's sweep as the node logs it from reference points: one marker per point."""
    from ..dynamics.report_points import LOADS, OPERATING_V, operating_state
    model = load_model("stanford")
    sink = RerunSink(f"save:{path}", model.joint_names, model=model, markers=True,
                     recording_name="stanford /inverse_dynamics sweep (screenshots)")
    k = 0
    for mass in LOADS:
        loaded = model.with_payload(mass, payload_model="paper") if mass else model
        for v in OPERATING_V:
            q, qv, _ = operating_state(model, v)
            s = split_torques(loaded, q, qv, qv)
            stamp = T0 + k * 8_000_000                  # the demo's points come a few ms apart
            sink.log_sample(stamp, s.inertial, s.coriolis, s.gravity, s.total, coriolis_error_pct(s), q, qv)
            k += 1
    sink.flush()
    return sink


def slug(name: str) -> str:
    return re.sub(r"[^a-z0-9]+", "_", name.lower()).strip("_")


def screenshot(rrd: Path, blueprint: Path, png: Path, size: str) -> None:
    cmd = ["xvfb-run", "-a", "-s", "-screen 0 2000x1400x24", viewer_executable(), str(rrd), str(blueprint),
           "--window-size", size, "--screenshot-to", str(png)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=SCREENSHOT_TIMEOUT_S, env=viewer_env())
    if out.returncode != 0 or not png.is_file():
        raise RuntimeError(f"{' '.join(cmd)} failed ({out.returncode}):\n{out.stderr[-3000:]}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "doc" / "images"), help="folder of the PNGs")
    ap.add_argument("--size", default="1400x860", help="viewer window size in logical points")
    ap.add_argument("--keep", help="also keep the recordings and blueprints in this folder")
    ap.add_argument("--payload", help="shoot the tabs of this payload recording (ledyn_live's) instead")
    a = ap.parse_args(argv)
    missing = missing_tools()
    if missing:
        print("screenshots: missing " + "; ".join(missing) + ". On Debian: apt-get install xvfb "
              "mesa-vulkan-drivers", file=sys.stderr)
        return 2
    if os.environ.get("LEDYN_IN_NETNS") != "1":
        os.execv(str(NETNS_RUN), [str(NETNS_RUN), sys.executable, "-m", "ledyn_ros.viz.screenshots",
                                  *(sys.argv[1:] if argv is None else argv)])
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    work = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="ledyn_screenshots_"))
    work.mkdir(parents=True, exist_ok=True)
    written = []
    if a.payload:
        from . import payload_plots
        for i, tab in enumerate(payload_plots.TABS):
            bp = work / f"payload_{tab}.rbl"
            payload_plots.blueprint(active_tab=i).save(payload_plots.APP_ID, bp)
            png = out / f"rerun_payload_{tab}.png"
            screenshot(Path(a.payload), bp, png, a.size)
            written.append(png)
            print(f"screenshots: {png}", flush=True)
    for name, make in () if a.payload else (("live", live_recording), ("sweep", sweep_recording)):
        rrd = work / f"{name}.rrd"
        sink = make(rrd)
        tabs = sink.tabs()
        if name == "sweep":
            tabs = tabs[:2]                         # the force parts and the error: what the sweep adds
        blueprints = []
        for i, tab in enumerate(tabs):
            bp = work / f"{name}_{slug(tab)}.rbl"
            sink.blueprint(active_tab=i).save(sink.app_id, bp)
            blueprints.append((tab, bp))
        sink.close()
        for tab, bp in blueprints:
            png = out / f"rerun_{name}_{slug(tab)}.png"
            screenshot(rrd, bp, png, a.size)
            written.append(png)
            print(f"screenshots: {png}", flush=True)
    if not a.keep:
        shutil.rmtree(work, ignore_errors=True)
    print(f"screenshots: {len(written)} PNG(s) in {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
