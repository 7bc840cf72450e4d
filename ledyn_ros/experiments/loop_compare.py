"""Compare live runs of the loop: the feed-forward error and the tracking error of each, from the
node's bags, against the arm's true parameters.

    python -m ledyn_ros.experiments.loop_compare --truth ur5_truth.urdf \\
        nominal=bags/live_nominal identified=bags/live_identified [--skip 2] [--json OUT.json]

Each ``NAME=BAG`` is a bag the node recorded (``ledyn_live ... --record --bag-dir DIR``; a folder of
such bags gives its newest) while the sim (``--truth-model``) simulated the arm whose description
is ``--truth`` (its inertials and ``<dynamics>`` friction). No ROS here: the bags are read with the
project's reader. Per run and joint, over the references after the first ``--skip`` seconds
(the fade-in and the PD loop settling):

- **feed-forward error**: the node's ``~/effort_command`` for a reference minus the torque the
  truth needs to follow that reference exactly, τ* = F_truth(q_r, q̇_r, q̈_r) (eq. 2, the core's
  inverse dynamics on the truth) + f_v q̇_r + f_c sign(q̇_r) + τ_0 + I_a q̈_r (its friction, offset and
  armature where it has them); RMS, and relative to the
  RMS of τ*. The sim is MuJoCo on the same truth (its rigid-body torques equal the core's to
  1e-14, doc/sim.md; its damping is f_v q̇, its frictionloss f_c sign(q̇) away from q̇ = 0);
- **feedback effort**: the joint force the sim applied (its ``joint_states`` effort, at the
  reference's stamp) minus the feed-forward: what the PD loop had to add, measured, no truth needed;
- **tracking error**: q_r − q, q from the sim's ``joint_states`` interpolated at the reference's
  stamp; RMS and max.

The first run is the baseline: each other run's line gives baseline / run for the feed-forward
error (RMS over all joints and samples) and the tracking error. Exit 0, 2 for bad input (a bag that
does not read, a run without references, effort commands or joint states, joints not the truth's).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..bags import topics

SKIP_S = 2.0


class CompareError(ValueError):
    """A run that cannot be compared; the message names the bag and what was missing."""


@dataclass
class RunData:
    """One run's arrays, in the truth's joint order: the references the node answered (stamp ns,
    q, q̇, q̈) with the feed-forward it sent for each, and the sim's joint states (stamp ns, q,
    applied effort)."""
    bag: str
    t_ref: np.ndarray
    q_ref: np.ndarray
    qd_ref: np.ndarray
    qdd_ref: np.ndarray
    command: np.ndarray
    t_js: np.ndarray
    q_js: np.ndarray
    effort_js: np.ndarray
    skipped: dict = None            # what was left out, by reason: counts


def newest_bag(path) -> Path:
    """``path`` if it is a bag (an .mcap file or a folder with metadata.yaml or an .mcap in it),
    else the newest bag folder in it (by name: the node names its bags by time)."""
    p = Path(path)
    if p.is_file() or (p.is_dir() and ((p / "metadata.yaml").exists() or any(p.glob("*.mcap")))):
        return p
    if not p.is_dir():
        raise CompareError(f"{path}: no such bag or folder")
    bags = sorted(d for d in p.iterdir() if d.is_dir() and ((d / "metadata.yaml").exists() or any(d.glob("*.mcap"))))
    if not bags:
        raise CompareError(f"{path}: no bag in this folder")
    return bags[-1]


def _order(names, joint_names, what: str, bag) -> list:
    index = {n: i for i, n in enumerate(names)}
    missing = [j for j in joint_names if j not in index]
    if missing:
        raise CompareError(f"{bag}: {what} lacks the joints {missing}")
    return [index[j] for j in joint_names]


def read_run(path, joint_names) -> RunData:
    """The arrays of one node bag (see :class:`RunData`); raises CompareError."""
    from ..bags.reader import BagError
    from ..bags.sources import open_bag
    from ..pipeline.reasons import Rejected
    from ..pipeline.values import header_ns, trajectory_values
    bag = newest_bag(path)
    refs, totals, commands, js = {}, [], [], []
    skipped = {"joint_states_without_effort": 0, "commands_of_another_length": 0,
               "commands_without_reference": 0}
    try:
        stream = open_bag(bag)
        for m in stream.messages():
            kind = topics.topic_kind(m.topic)
            if kind not in (topics.REFERENCE, topics.JOINT_STATES, topics.TOTAL) and \
                    not m.topic.endswith("/" + topics.EFFORT_COMMAND):
                continue
            msg = stream.decode(m)
            try:
                if kind == topics.REFERENCE:
                    t, tfs, names, q, qd, qdd = trajectory_values(msg)
                    k = _order(names, joint_names, "a reference", bag)
                    refs[t + tfs] = (np.asarray(q, float)[k], np.asarray(qd, float)[k], np.asarray(qdd, float)[k])
                elif kind == topics.TOTAL:
                    totals.append(header_ns(msg))
                elif kind == topics.JOINT_STATES:
                    if len(msg.effort) != len(msg.name) or len(msg.position) != len(msg.name):
                        skipped["joint_states_without_effort"] += 1
                        continue
                    k = _order(msg.name, joint_names, "a joint state", bag)
                    js.append((header_ns(msg), np.asarray(msg.position, float)[k], np.asarray(msg.effort, float)[k]))
                else:
                    commands.append(np.asarray(msg.data, float))
            except (Rejected, IndexError) as exc:
                raise CompareError(f"{bag}: {m.topic}: {exc}") from None
    except BagError as exc:
        raise CompareError(str(exc)) from None
    for what, items in (("references", refs), ("~/effort_command messages", commands), ("joint states", js)):
        if not items:
            raise CompareError(f"{bag}: no {what} (record the node with ledyn_live --record)")
    if len(totals) != len(commands):
        raise CompareError(f"{bag}: {len(totals)} ~/total but {len(commands)} ~/effort_command messages: "
                           "the commands cannot be paired with their states")
    # each answered sample sends ~/total (stamped with its reference) and ~/effort_command, in order
    pairs = []
    for t, c in zip(totals, commands):
        if c.shape != (len(joint_names),):
            skipped["commands_of_another_length"] += 1
        elif t not in refs:
            skipped["commands_without_reference"] += 1
        else:
            pairs.append((t, c))
    if not pairs:
        raise CompareError(f"{bag}: no effort command belongs to a recorded reference")
    t_ref = np.array([t for t, _ in pairs], dtype=np.int64)
    q, qd, qdd = (np.array([refs[t][i] for t in t_ref]) for i in range(3))
    js.sort(key=lambda s: s[0])
    return RunData(str(bag), t_ref, q, qd, qdd, np.array([c for _, c in pairs]),
                   np.array([s[0] for s in js], dtype=np.int64), np.array([s[1] for s in js]),
                   np.array([s[2] for s in js]), {k: v for k, v in skipped.items() if v})


def needed_torque(truth, q, qd, qdd) -> np.ndarray:
    """τ* of the module doc: the truth's inverse dynamics plus its friction, (N, n)."""
    from ..dynamics import inverse_dynamics
    return inverse_dynamics(truth, q, qd, qdd) + truth.friction_torque(qd, qdd=qdd)


def _interp(t, ts, values) -> np.ndarray:
    x = (ts - ts[0]).astype(float)
    at = (t - ts[0]).astype(float)
    return np.stack([np.interp(at, x, values[:, j]) for j in range(values.shape[1])], axis=1)


def _rms(x, axis=0):
    return np.sqrt(np.mean(np.square(x), axis=axis))


def metrics(run: RunData, truth, skip: float = SKIP_S) -> dict:
    """The figures of one run (see the module doc), per joint and over all joints."""
    t0 = run.t_ref[0]
    keep = (run.t_ref - t0 >= skip * 1e9) & (run.t_ref >= run.t_js[0]) & (run.t_ref <= run.t_js[-1])
    if keep.sum() < 2:
        raise CompareError(f"{run.bag}: fewer than 2 references after the first {skip:g} s within the "
                           "sim's joint states: record longer")
    t = run.t_ref[keep]
    need = needed_torque(truth, run.q_ref[keep], run.qd_ref[keep], run.qdd_ref[keep])
    ff_err = run.command[keep] - need
    track = run.q_ref[keep] - _interp(t, run.t_js, run.q_js)
    feedback = _interp(t, run.t_js, run.effort_js) - run.command[keep]
    names = list(truth.joint_names)
    per = lambda a: dict(zip(names, map(float, a)))  # noqa: E731
    return {
        "bag": run.bag, "references": int(keep.sum()), "seconds": float((t[-1] - t[0]) * 1e-9),
        "skipped": dict(run.skipped or {}),
        "feedforward_error_rms": per(_rms(ff_err)),
        "feedforward_error_relative": per(_rms(ff_err) / np.maximum(_rms(need), 1e-300)),
        "needed_torque_rms": per(_rms(need)),
        "feedback_effort_rms": per(_rms(feedback)),
        "tracking_error_rms": per(_rms(track)),
        "tracking_error_max": per(np.max(np.abs(track), axis=0)),
        "all_joints": {"feedforward_error_rms": float(_rms(ff_err.ravel())),
                       "feedback_effort_rms": float(_rms(feedback.ravel())),
                       "tracking_error_rms": float(_rms(track.ravel())),
                       "tracking_error_max": float(np.max(np.abs(track)))},
    }


def compare(runs: dict, truth, skip: float = SKIP_S) -> dict:
    """{name: metrics} of every run and, for each run after the first, the ratios baseline / run."""
    out = {"runs": {name: metrics(r, truth, skip) for name, r in runs.items()}, "ratios": {}}
    names = list(runs)
    base = out["runs"][names[0]]["all_joints"]
    for name in names[1:]:
        this = out["runs"][name]["all_joints"]
        out["ratios"][f"{names[0]}/{name}"] = {
            k: (base[k] / this[k] if this[k] > 0 else math.inf)
            for k in ("feedforward_error_rms", "feedback_effort_rms", "tracking_error_rms")}
    return out


def text(result: dict, joint_names) -> str:
    runs = result["runs"]
    w = max(len(n) for n in list(joint_names) + ["joint"])
    lines = []
    for label, key, unit in (("feed-forward error RMS", "feedforward_error_rms", "N·m"),
                             ("feedback effort RMS", "feedback_effort_rms", "N·m"),
                             ("tracking error RMS", "tracking_error_rms", "rad")):
        lines.append(f"{label} ({unit}):")
        lines.append("  " + "joint".ljust(w) + "".join(n.rjust(14) for n in runs))
        for j in joint_names:
            lines.append("  " + j.ljust(w) + "".join(f"{runs[n][key][j]:14.4g}" for n in runs))
        lines.append("  " + "all".ljust(w) + "".join(f"{runs[n]['all_joints'][key]:14.4g}" for n in runs))
    for name, r in runs.items():
        a = r["all_joints"]
        lines.append(f"{name}: {r['references']} references over {r['seconds']:.1f} s of sim time; feed-forward "
                     f"error {a['feedforward_error_rms']:.4g} N·m RMS, tracking error {a['tracking_error_rms']:.3g} "
                     f"rad RMS ({a['tracking_error_max']:.3g} max)"
                     + (f"; left out: {', '.join(f'{k} {v}' for k, v in r['skipped'].items())}" if r["skipped"] else ""))
    for pair, ratio in result["ratios"].items():
        lines.append(f"{pair}: feed-forward error {ratio['feedforward_error_rms']:.3g}x, feedback effort "
                     f"{ratio['feedback_effort_rms']:.3g}x, tracking error {ratio['tracking_error_rms']:.3g}x")
    return "\n".join(lines)


def _run_arg(text_: str) -> tuple:
    name, sep, path = text_.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"expected NAME=BAG, got {text_!r}")
    return name, path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ledyn_ros.experiments.loop_compare",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=_run_arg, metavar="NAME=BAG",
                    help="a run's node bag (or a folder: its newest bag); the first is the baseline")
    ap.add_argument("--truth", required=True, help="the description the sim simulated (--truth-model)")
    ap.add_argument("--root-link")
    ap.add_argument("--tip-link")
    ap.add_argument("--skip", type=float, default=SKIP_S, help=f"seconds left out at the start (default {SKIP_S:g})")
    ap.add_argument("--json", help="write the figures as JSON here")
    args = ap.parse_args(argv)
    names = [n for n, _ in args.runs]
    if len(set(names)) != len(names):
        ap.error(f"a run name is given twice in {names}")
    if not (math.isfinite(args.skip) and args.skip >= 0):
        ap.error("--skip must be a number >= 0")
    from ..dynamics import LedynError, load_model
    try:
        truth = load_model(args.truth, root=args.root_link, tip=args.tip_link)
        runs = {n: read_run(p, truth.joint_names) for n, p in args.runs}
        result = compare(runs, truth, args.skip)
    except (CompareError, LedynError, OSError) as exc:
        print(f"loop_compare: {exc}", file=sys.stderr)
        return 2
    result["truth"] = str(args.truth)
    result["skip_s"] = args.skip
    print(text(result, truth.joint_names))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2, allow_nan=False) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
