"""The payload estimator's goals (issue 25), in-process on synthetic streams the core generates.

    .venv/bin/python benchmarks/bench_payload.py [--arms puma560,stanford,ur5] [--rounds 3] [--out FILE]

Per arm (the report's PUMA 560 and Stanford arm, example-robot-data's UR5 with the payload in tool0),
a 1 kHz stream: nothing held for 10 s, 2 kg picked up (COM 2-8 cm off the frame, torque noise
0.3 N·m, velocity noise 1e-3 rad/s), held 25 s, put down, 10 s more; and a stream that never holds
anything. Measured: the delay of each detection (stamp of the alarm minus that of the change), the
time from the pick-up to the payload's publication, its mass and COM errors, messages beyond the
three a pick-and-place needs (flapping), the heaviest payload published while nothing is held.
CPU: the estimator's process time per sample over the whole stream, against a baseline in the same
process -- the inverse_dynamics node's own per-sample model call (``OneState.total``) on the same
states -- in alternating rounds, medians; and as a share of one core at 1 kHz. Writes JSON with --out.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ledyn_ros.dynamics import OneState, load_model  # noqa: E402
from ledyn_ros.estimation import synthetic  # noqa: E402
from ledyn_ros.estimation.payload import PayloadEstimator  # noqa: E402
from peers import robot_text  # noqa: E402

BEFORE, HOLD, AFTER, MASS = 10.0, 25.0, 10.0, 2.0


def arm(name):
    if name == "ur5":
        return load_model(robot_text("ur_description/urdf/ur5_robot.urdf")), "tool0", synthetic.UR5_HOME
    return load_model(name), None, None


def feed_all(est, t, q, qd, tau, history=None):
    """Feed the stream; the messages published (stamp fed, Estimate) and the CPU per sample.
    ``history``: a list that gets (stamp, fit π, state) after every block (not timed then)."""
    names = tuple(est.joint_names)
    pubs = []
    c0 = time.process_time()
    block = est.config.block
    for k in range(len(t)):
        e = est.feed(int(t[k]), names, q[k], qd[k], tau[k])
        if e is not None:
            pubs.append((int(t[k]), e))
        if history is not None and k % block == block - 1:
            history.append((int(t[k]), est.theta, est.state))
    return pubs, (time.process_time() - c0) / len(t)


def figure(name, t0, history, pubs, detections, truth_t, truth, path):
    """Mass and COM of the fit against time, what was published, the changes detected."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ts = np.array([(s - t0) * 1e-9 for s, _, _ in history])
    th = np.array([p for _, p, _ in history])
    m = th[:, 0]
    com = np.where(m[:, None] > 0.05, th[:, 1:4] / np.maximum(m, 1e-9)[:, None], np.nan)
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    ax1.plot((truth_t - t0) * 1e-9, truth, color="0.6", lw=3, label="held (truth)")
    ax1.plot(ts, m, lw=1, label="fit")
    ax1.step([(s - t0) * 1e-9 for s, _ in pubs] + [ts[-1]], [e.mass for _, e in pubs] + [pubs[-1][1].mass],
             where="post", color="C3", label="published on payload")
    for d in detections:
        ax1.axvline((d - t0) * 1e-9, color="C2", ls="--", lw=1)
    ax1.set_ylabel("mass, kg")
    ax1.legend(loc="upper right", fontsize=8)
    ax1.set_title(f"{name}: payload estimated from joint torques (dashed: change detected)")
    for i, lab in enumerate("xyz"):
        ax2.plot(ts, 1e3 * com[:, i], lw=1, label=f"COM {lab} (fit)")
        ax2.axhline(1e3 * synthetic.COM[i], color=f"C{i}", ls=":", lw=1)
    ax2.set_ylim(-60, 110)
    ax2.set_ylabel("COM, mm (dotted: truth)")
    ax2.set_xlabel("time, s")
    ax2.legend(loc="upper right", fontsize=8, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def baseline(model, q, qd, qdd):
    one = OneState(model)
    one.compile()
    rows = [(a.tolist(), b.tolist(), c.tolist()) for a, b, c in zip(q, qd, qdd)]
    c0 = time.process_time()
    for a, b, c in rows:
        one.total(a, b, c)
    return (time.process_time() - c0) / len(rows)


def goals(name, noise, seed, figure_path=None):
    model, frame, home = arm(name)
    t, q, qd, tau, truth = synthetic.pick_and_place(model, MASS, BEFORE, HOLD, AFTER, noise=noise, frame=frame,
                                                    home=home, seed=seed)
    est = PayloadEstimator(model, frame=frame)
    est.compile()
    history = [] if figure_path else None
    pubs, _ = feed_all(est, t, q, qd, tau, history)
    if figure_path:
        figure(name, int(t[0]), history, pubs, est.detections, t, truth, figure_path)
    t_pick, t_drop = synthetic.T0_NS + int(BEFORE * 1e9), synthetic.T0_NS + int((BEFORE + HOLD) * 1e9)
    held = [(s, e) for s, e in pubs if not e.empty and t_pick <= s <= t_drop]
    det = est.detections
    out = {"detections": len(det),
           "pick_detected_after_s": next(((d - t_pick) * 1e-9 for d in det if d >= t_pick), None),
           "drop_detected_after_s": next(((d - t_drop) * 1e-9 for d in det if d >= t_drop), None),
           "published": len(pubs), "refinements": len(pubs) - 3}
    if held:
        s, e = held[0]
        out.update(published_after_pick_s=(s - t_pick) * 1e-9, mass_error_pct=100 * abs(e.mass - MASS) / MASS,
                   com_error_mm=1e3 * float(np.abs(e.com - synthetic.COM).max()))
    empty = [e.mass for s, e in pubs if truth[min(np.searchsorted(t, s), len(t) - 1)] == 0]
    out["heaviest_published_while_empty_kg"] = max(empty, default=0.0)
    # nothing at all
    t2, q2, qd2, tau2, _ = synthetic.stream(model, [(BEFORE + HOLD, 0.0, (0, 0, 0), np.zeros((3, 3)))],
                                            noise=noise, seed=seed + 7, home=home)
    est2 = PayloadEstimator(model, frame=frame)
    pubs2, _ = feed_all(est2, t2, q2, qd2, tau2)
    out["nothing_held"] = {"published": [e.mass for _, e in pubs2], "detections": len(est2.detections)}
    return out, (model, frame, t, q, qd, tau, synthetic.motion(model, (BEFORE + HOLD + AFTER), home=home, seed=seed))


def cpu(model, frame, t, q, qd, tau, mot, rounds):
    _, mq, mqd, mqdd = mot
    ours, base = [], []
    for _ in range(rounds):
        est = PayloadEstimator(model, frame=frame)
        est.compile()
        ours.append(feed_all(est, t, q, qd, tau)[1])
        base.append(baseline(model, mq, mqd, mqdd))
    ratio = statistics.median(o / b for o, b in zip(ours, base))
    us = statistics.median(ours) * 1e6
    return {"estimator_us_per_sample": us, "baseline_us_per_sample": statistics.median(base) * 1e6,
            "ratio_to_baseline": ratio, "core_share_at_1khz_pct": us / 1000.0 * 100.0,
            "rounds_us": [o * 1e6 for o in ours]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--arms", default="puma560,stanford,ur5")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--noise", type=float, default=0.3, help="torque noise σ, N·m")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", help="write the results as JSON here")
    ap.add_argument("--figure", help="the first arm's estimate against time, as PNG here")
    args = ap.parse_args(argv)
    results = {"load_average": os.getloadavg(), "cpus": os.cpu_count(), "arms": {}}
    print(f"load average {results['load_average'][0]:.2f} on {results['cpus']} cores")
    for i, name in enumerate(args.arms.split(",")):
        g, data = goals(name, args.noise, args.seed, args.figure if i == 0 else None)
        c = cpu(*data, rounds=args.rounds)
        results["arms"][name] = {"goals": g, "cpu": c}
        print(f"{name}: pick-up detected after {g['pick_detected_after_s']:.3f} s, put-down after "
              f"{g['drop_detected_after_s']:.3f} s; published {g.get('published_after_pick_s', float('nan')):.2f} s "
              f"after the pick-up, mass error {g.get('mass_error_pct', float('nan')):.3f} %, COM error "
              f"{g.get('com_error_mm', float('nan')):.2f} mm; {g['published']} messages "
              f"({g['refinements']} refinements); heaviest while empty {g['heaviest_published_while_empty_kg']} kg; "
              f"nothing held: published {g['nothing_held']['published']}, "
              f"{g['nothing_held']['detections']} detections")
        print(f"{name}: CPU {c['estimator_us_per_sample']:.1f} µs/sample = {c['core_share_at_1khz_pct']:.1f} % of a "
              f"core at 1 kHz; {c['ratio_to_baseline']:.1f}x the node's OneState.total "
              f"({c['baseline_us_per_sample']:.2f} µs), median of {args.rounds} rounds")
    results["load_average_end"] = os.getloadavg()
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
