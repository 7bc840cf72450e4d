"""Tracking with the estimated payload against tracking told the payload (issue 25's goal: after
convergence within 1.2×), in-process on MuJoCo, no ROS.

    .venv/bin/python benchmarks/bench_payload_tracking.py [--model puma560] [--seconds 20]

The sim arm's MuJoCo model (``ledyn_ros/sim``) follows a reference with PD plus the feed-forward
F = D(q)q̈ + C + G of the core, computed on the reference (as ``state_source:=reference``) for the
model carrying: (told) the payload that is really on the hand; (estimated) what the estimator has
published so far, fed the sim's joint states and applied forces with 0.2 N·m of noise; (none) no
payload. 2 kg go on the hand at a quarter of the run. Measured: the RMS of q_ref − q over the
joints from 5 s after the pick-up to the end, per case and per joint, and the ratio estimated / told.
The sim's PD gains are derived from the arm's inertia, so the wrist's are tiny (the PUMA's last
joint: 0.03 N·m/rad) and a torque error of a milli-newton-metre there is tens of milliradians: the
wrist dominates the RMS.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ledyn_ros.dynamics import OneState, inverse_dynamics, load_model  # noqa: E402
from ledyn_ros.estimation import synthetic  # noqa: E402
from ledyn_ros.estimation.payload import PayloadEstimator  # noqa: E402
from ledyn_ros.sim.arm import SimArm  # noqa: E402
from ledyn_ros.sim.mjmodel import build_sim_model  # noqa: E402


def run(model, case: str, seconds: float, mass: float, seed: int = 0):
    sim = build_sim_model(model, timestep=1e-3, integrator="rk4")
    t, q, qd, qdd = synthetic.motion(model, seconds, seed=seed)
    arm = SimArm(sim, q0=q[0], qd0=qd[0])
    pick = len(t) // 4
    carried = model.carrying("rigid_body", mass, synthetic.COM, synthetic.INERTIA)
    ff_none = inverse_dynamics(model, q, qd, qdd)
    ff_told = np.vstack((ff_none[:pick], inverse_dynamics(carried, q[pick:], qd[pick:], qdd[pick:])))
    est = PayloadEstimator(model) if case == "estimated" else None
    dyn = OneState(model)
    names = tuple(model.joint_names)
    rng = np.random.default_rng(seed + 1)
    err = np.empty_like(q)
    published_at = None
    for k in range(len(t)):
        if k == pick:
            arm.set_payload(mass, synthetic.COM, synthetic.INERTIA)
        arm.set_reference((), q[k], qd[k], qdd[k])
        if case == "estimated":
            ff = dyn.total(q[k].tolist(), qd[k].tolist(), qdd[k].tolist())
        else:
            ff = (ff_told if case == "told" else ff_none)[k]
        arm.set_feedforward(ff)
        q_now, qd_now = sim.get_state(arm.data)
        err[k] = q[k] - q_now
        arm.step(1)
        if est is not None:
            e = est.feed(int(t[k]), names, q_now, qd_now, arm.applied + 0.2 * rng.standard_normal(model.n))
            if e is not None:            # what inverse_dynamics would carry from the payload topic
                dyn = OneState(model.carrying("rigid_body", e.mass, e.com, e.inertia))
                if not e.empty and published_at is None:
                    published_at = (t[k] - t[pick]) * 1e-9
    after = pick + 5000
    return float(np.sqrt(np.mean(err[after:] ** 2))), published_at, np.sqrt(np.mean(err[after:] ** 2, axis=0)), arm.kp


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="puma560")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--mass", type=float, default=2.0)
    ap.add_argument("--out", help="write the results as JSON here")
    args = ap.parse_args(argv)
    model = load_model(args.model)
    res = {"load_average": os.getloadavg(), "model": args.model, "seconds": args.seconds, "mass": args.mass}
    for case in ("told", "estimated", "none"):
        rms, at, per_joint, kp = run(model, case, args.seconds, args.mass)
        res[case] = {"tracking_rms_rad": rms, "per_joint_rms_rad": per_joint.tolist()}
        res["kp"] = kp.tolist()
        if at is not None:
            res[case]["published_after_pick_s"] = at
        print(f"{case:9s}: tracking RMS {rms * 1e3:.4f} mrad, per joint "
              f"{' '.join(f'{x * 1e3:.3g}' for x in per_joint)} mrad"
              + (f" (payload published {at:.2f} s after the pick-up)" if at is not None else ""))
    res["ratio_estimated_to_told"] = res["estimated"]["tracking_rms_rad"] / res["told"]["tracking_rms_rad"]
    res["ratio_none_to_told"] = res["none"]["tracking_rms_rad"] / res["told"]["tracking_rms_rad"]
    print(f"estimated / told = {res['ratio_estimated_to_told']:.3f} (goal <= 1.2); none / told = "
          f"{res['ratio_none_to_told']:.2f}; the PD gains derived from the arm's inertia (4 Hz) are "
          f"{' '.join(f'{k:.3g}' for k in res['kp'])} N·m/rad")
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
