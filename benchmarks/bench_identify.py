"""ledyn_identify against the goals of issue 24, on truth bags whose truth only this script knows.

    .venv/bin/python benchmarks/bench_identify.py goals   [--json FILE]    # accuracy, both families
    .venv/bin/python benchmarks/bench_identify.py payload [--json FILE]
    .venv/bin/python benchmarks/bench_identify.py speed   [--seconds 60 --rounds 3] [--bag-dir DIR] [--json FILE]
    .venv/bin/python benchmarks/bench_identify.py figaroh [--figaroh-path DIR] [--json FILE]

**goals**: a UR5 (example-robot-data) in two families — the description's inertials 30 % off
(``simulate.perturbed``) and the same description with no ``<inertial>`` at all — with viscous and
Coulomb friction, torque noise 0.1 and 0.5 N·m, 30 s at 1 kHz for training (rosbag2 MCAP) and
30 s of other motion held out (SQLite3), joints reversed and an extra joint. Reported per case:
held-out torque error of the identified URDF against the truth (noise-free, on a third motion) as
% of each joint's RMS torque (goal ≤ 1 %), the nominal description's (goal: ≥ 5× worse), the
consistent fit's RMSE over the unconstrained one (goal ≤ 1.05), the SDP's time (goal ≤ 5 s).

**payload**: a 2 kg payload with its COM off the flange, 30 s of excited motion, the arm's model
known: mass error (goal ≤ 1 %), COM error (goal ≤ 5 mm).

**speed**: a ``--seconds`` bag at 1 kHz of the 6-joint arm (written a minute at a time; with
``--bag-dir DIR`` kept there and reused: an hour's is 1.5 GB and takes ~10 min to write); a
2-worker Dask cluster started once and warmed on a 5 s bag; then ``--rounds`` alternating rounds
of a bare rosbags read (``AnyReader``, every JointState deserialised; ``--skip-bare`` leaves it
out), ``data.accumulate`` in this process (our reader, the bulk decoding, the fit, the regressor,
the sums) and ``data.accumulate`` on the cluster (the bag split into 64 MiB tasks of chunk ranges,
as ``ledyn_identify --workers 2`` does): medians, the ratio to the bare read (goal ≤ 3× for 10
minutes), the Dask wall time (goal ≤ 60 s for an hour), this process's and the workers' CPU
seconds. Under load: the load average is printed beside.

**figaroh**: FIGAROH 1.0.2 (PyPI; a benchmark peer only, installed with ``pip install --target
DIR``) on the same filtered samples: its base-parameter count (QR of Pinocchio's regressor with
friction columns), its least-squares held-out error against the truth, its time, beside ours.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "test"))

from ledyn_ros.dynamics import inverse_dynamics, load_model  # noqa: E402
from ledyn_ros.identify import cli, simulate  # noqa: E402
from ledyn_ros.identify.excitation import random_trajectory  # noqa: E402

UR5 = "ur_description/urdf/ur5_robot.urdf"
TIP = "tool0"


def load(text):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_model(text, tip=TIP)


def held_out_error(truth, model_text, seed=777):
    m = load(model_text)
    q, qd, qdd = random_trajectory(truth, seed=seed).at(np.arange(0.0, 30.0, 0.01))
    T = inverse_dynamics(truth, q, qd, qdd) + truth.friction_torque(qd)
    P = inverse_dynamics(m, q, qd, qdd) + m.friction_torque(qd)
    return np.sqrt(np.mean((P - T) ** 2, axis=0)) / np.sqrt(np.mean(T ** 2, axis=0))


def make_case(d: Path, family: str, noise: float, seed: int):
    text = simulate.example_text(UR5)
    truth_text = simulate.perturbed(text, 0.3, seed=seed)
    truth = load(truth_text)
    nominal = text if family == "perturbed" else simulate.stripped(text)
    (d / "nominal.urdf").write_text(nominal)
    bags = {}
    for name, storage, s in (("train", "mcap", 1), ("valid", "sqlite3", 2)):
        traj = random_trajectory(truth, seed=seed * 10 + s)
        t_ns, q, qd, tau, _ = simulate.measured(truth, traj, 30.0, 1000.0, noise, seed=seed * 10 + s)
        bags[name] = simulate.write_joint_states(d / name, t_ns, truth.joint_names, q, qd, tau, storage=storage)
    return truth, nominal, bags


def goals(args) -> dict:
    out = {}
    for family in ("perturbed", "stripped"):
        for noise in (0.1, 0.5):
            with tempfile.TemporaryDirectory(prefix="bench_identify_") as tmp:
                d = Path(tmp)
                truth, nominal, bags = make_case(d, family, noise, seed=5)
                t0 = time.perf_counter()
                rc = cli.main([str(bags["train"]), "--model", str(d / "nominal.urdf"), "--tip-link", TIP,
                               "--out", str(d / "id.urdf"), "--json", str(d / "r.json"),
                               "--validate", str(bags["valid"])])
                wall = time.perf_counter() - t0
                assert rc == 0
                r = json.loads((d / "r.json").read_text())
                err = held_out_error(truth, (d / "id.urdf").read_text())
                nom = held_out_error(truth, nominal) if family == "perturbed" else np.ones(truth.n)
                case = {"held_out_error_pct": (100 * err).round(4).tolist(),
                        "nominal_error_pct": (100 * nom).round(2).tolist(),
                        "worst_pct": float(100 * err.max()), "better_than_nominal_min": float((nom / err).min()),
                        "rmse_ratio": r["rmse_ratio"], "sdp_seconds": r["sdp_seconds"],
                        "base_parameters": r["base_parameters"], "condition_number": r["condition_number"],
                        "wall_seconds": wall}
                out[f"{family}_noise{noise}"] = case
                print(f"{family:9s} noise {noise} N·m: held-out error {case['worst_pct']:.3f} % (worst joint), "
                      f"nominal/identified ≥ {case['better_than_nominal_min']:.1f}x, RMSE ratio "
                      f"{case['rmse_ratio']:.4f}, SDP {case['sdp_seconds']:.2f} s, base {case['base_parameters']}, "
                      f"cond {case['condition_number']:.1f}", flush=True)
    return out


def payload(args) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench_identify_") as tmp:
        d = Path(tmp)
        text = simulate.example_text(UR5)
        truth_text = simulate.perturbed(text, 0.3, seed=5)
        (d / "truth.urdf").write_text(truth_text)
        truth = load(truth_text)
        mass, com = 2.0, np.array([0.02, -0.01, 0.06])
        loaded = truth.with_payload(mass, com=com, inertia=np.diag([4e-3, 4e-3, 2e-3]))
        traj = random_trajectory(truth, seed=21)
        t_ns, q, qd, tau, _ = simulate.measured(loaded, traj, 30.0, 1000.0, 0.3, seed=21)
        bag = simulate.write_joint_states(d / "payload", t_ns, truth.joint_names, q, qd, tau)
        rc = cli.main([str(bag), "--model", str(d / "truth.urdf"), "--tip-link", TIP, "--payload",
                       "--json", str(d / "p.json")])
        assert rc == 0
        p = json.loads((d / "p.json").read_text())["payload"]
        res = {"mass_error_pct": 100 * abs(p["mass"] - mass) / mass,
               "com_error_mm": 1000 * float(np.linalg.norm(np.subtract(p["com"], com))), "payload": p}
        print(f"payload: mass error {res['mass_error_pct']:.3f} %, COM error {res['com_error_mm']:.2f} mm")
        return res


def bare_read(path: Path) -> int:
    from rosbags.highlevel import AnyReader
    n = 0
    with AnyReader([path]) as reader:
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            n += len(msg.position)
    return n


def speed_bag(d: Path, seconds: float) -> Path:
    """``d``/speed_<seconds>s: the UR5 (example-robot-data) on a random excitation at 1 kHz for
    ``seconds``, as write_joint_states writes it (rosbags, MCAP), made a minute at a time (the
    10 s excitation repeats, so the minutes join smoothly); kept for later runs."""
    bag = d / f"speed_{seconds:g}s"
    if bag.exists():
        return bag
    truth = load(simulate.example_text(UR5))
    traj = random_trajectory(truth, seed=3)
    minute = 60_000_000_000

    def parts():
        left, k = seconds, 0
        while left > 0:
            s = min(60.0, left)
            t_ns, q, qd, tau, _ = simulate.measured(truth, traj, s, 1000.0, 0.3, seed=3 + k,
                                                    t0_ns=1_767_225_600 * 10**9 + k * minute)
            yield t_ns, q, qd, tau
            left, k = left - s, k + 1
    t0 = time.perf_counter()
    simulate.write_joint_state_parts(bag, truth.joint_names, parts())
    print(f"wrote {bag} ({seconds:g} s at 1 kHz) in {time.perf_counter() - t0:.0f} s", flush=True)
    return bag


def _worker_cpu(client) -> float:
    return sum(client.run(time.process_time).values())


def speed(args) -> dict:
    """Alternating rounds on one bag: a bare rosbags read, ``data.accumulate`` in this process,
    and ``data.accumulate`` on a 2-worker Dask cluster (started once, warmed on a short bag)."""
    from distributed import Client
    from ledyn_ros.analysis.fleet import local_cluster
    from ledyn_ros.identify.data import Job, Settings, accumulate
    from ledyn_ros.identify.model_io import load_for_identification
    from ledyn_ros.identify.regressor import Regressor
    keep = args.bag_dir is not None
    tmp = None if keep else tempfile.TemporaryDirectory(prefix="bench_identify_")
    d = Path(args.bag_dir or tmp.name)
    d.mkdir(parents=True, exist_ok=True)
    try:
        (d / "ur5.urdf").write_text(simulate.example_text(UR5))
        bag = speed_bag(d, args.seconds)
        warm = speed_bag(d, 5.0)
        model, _ = load_for_identification(str(d / "ur5.urdf"), None, TIP)
        reg = Regressor(model)
        job = Job(str(d / "ur5.urdf"), None, TIP, reg.friction, Settings())
        t0 = time.perf_counter()
        cluster = local_cluster(2)
        client = Client(cluster)
        start_s = time.perf_counter() - t0
        rounds = {"bare": [], "ours": [], "ours_cpu": [], "dask": [], "dask_worker_cpu": []}
        try:
            addr = cluster.scheduler_address
            accumulate([warm], reg, job, scheduler=addr, target_bytes=2**20)  # both workers: imports, regressor
            for r in range(args.rounds):
                if not args.skip_bare:
                    t0 = time.perf_counter()
                    bare_read(bag)
                    rounds["bare"].append(time.perf_counter() - t0)
                t0, c0 = time.perf_counter(), time.process_time()
                ours = accumulate([bag], reg, job)
                rounds["ours"].append(time.perf_counter() - t0)
                rounds["ours_cpu"].append(time.process_time() - c0)
                w0 = _worker_cpu(client)
                t0 = time.perf_counter()
                split = accumulate([bag], reg, job, scheduler=addr)
                rounds["dask"].append(time.perf_counter() - t0)
                rounds["dask_worker_cpu"].append(_worker_cpu(client) - w0)
                print(f"round {r + 1}: bare {rounds['bare'][-1] if rounds['bare'] else '-'} s, ours {rounds['ours'][-1]:.1f} s, "
                      f"2 Dask workers {rounds['dask'][-1]:.1f} s; load {os.getloadavg()}", flush=True)
        finally:
            client.close()
            cluster.close()
        med = {k: statistics.median(v) if v else None for k, v in rounds.items()}
        res = {"seconds_of_bag": args.seconds, "messages": ours.messages, "bag_bytes": sum(
                   f.stat().st_size for f in bag.iterdir()), "rounds": args.rounds,
               "bare_read_s": med["bare"], "identify_read_s": med["ours"], "identify_cpu_s": med["ours_cpu"],
               "ratio": med["ours"] / med["bare"] if med["bare"] else None, "dask_2_workers_s": med["dask"],
               "dask_worker_cpu_s": med["dask_worker_cpu"], "dask_tasks": len(split.sources),
               "dask_cluster_start_s": start_s, "per_round": rounds,
               "hour_at_this_rate_s": med["dask"] * 3600.0 / args.seconds,
               "load_average": os.getloadavg()}
        bare = f"bare rosbags read {med['bare']:.2f} s, " if med["bare"] else ""
        ratio = f" = {res['ratio']:.2f}x" if res["ratio"] else ""
        print(f"speed: {res['messages']} messages ({args.seconds:g} s at 1 kHz, {res['bag_bytes'] / 2**20:.0f} MiB); "
              f"medians of {args.rounds} alternating rounds: {bare}ledyn_identify's "
              f"read+fit+regressor+sums {med['ours']:.2f} s (CPU {med['ours_cpu']:.2f} s){ratio}; "
              f"2 warm Dask workers {med['dask']:.2f} s ({res['dask_tasks']} tasks, {med['dask_worker_cpu']:.1f} s "
              f"worker CPU; cluster start-up {start_s:.1f} s apart); load average {res['load_average']}")
        return res
    finally:
        if tmp is not None:
            tmp.cleanup()


def figaroh(args) -> dict:
    """FIGAROH's base parameters and least squares on our filtered samples, beside ours."""
    sys.path.insert(0, args.figaroh_path)
    # cmeel wheels (ndcurves) keep their modules under cmeel.prefix; pip --target adds no .pth
    sys.path.append(str(Path(args.figaroh_path) / "cmeel.prefix" / "lib" / f"python{sys.version_info.major}."
                        f"{sys.version_info.minor}" / "site-packages"))
    import pinocchio as pin
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from figaroh.tools.qrdecomposition import QRDecomposer
        from figaroh.tools.regressor import get_index_eliminate, build_regressor_reduced
    from ledyn_ros.identify.data import local_fit
    out = {}
    with tempfile.TemporaryDirectory(prefix="bench_identify_") as tmp:
        d = Path(tmp)
        truth, nominal, bags = make_case(d, "perturbed", 0.3, seed=5)
        # our run
        t0 = time.perf_counter()
        assert cli.main([str(bags["train"]), "--model", str(d / "nominal.urdf"), "--tip-link", TIP,
                         "--out", str(d / "id.urdf"), "--json", str(d / "r.json")]) == 0
        ours_s = time.perf_counter() - t0
        r = json.loads((d / "r.json").read_text())
        ours_err = held_out_error(truth, (d / "id.urdf").read_text())
        # the same filtered samples for FIGAROH (our zero-phase fit at 100 Hz)
        traj = random_trajectory(truth, seed=51)
        t_ns, q, qd_rec, tau, _ = simulate.measured(truth, traj, 30.0, 1000.0, 0.3, seed=51)
        cen = np.arange(15, len(t_ns) - 15, 10)
        ok, c0, c1, c2 = local_fit(t_ns, np.concatenate((q, tau), axis=1), cen, 31, 3, int(0.05e9))
        n = truth.n
        Q, QD, QDD, TAU = c0[ok, :n], c1[ok, :n], c2[ok, :n], c0[ok, n:]
        t0 = time.perf_counter()
        pm = pin.buildModelFromXML(simulate.example_text(UR5))
        pm = pin.buildReducedModel(pm, [j for j in range(1, pm.njoints) if pm.names[j] not in truth.joint_names],
                                   pin.neutral(pm))
        pdata = pm.createData()
        idx = [pm.getJointId(nm) for nm in truth.joint_names]
        vidx = [pm.joints[j].idx_v for j in idx]

        def W_of(Q, QD, QDD):
            rows = []
            for k in range(len(Q)):
                qq, vv, aa = np.zeros(pm.nq), np.zeros(pm.nv), np.zeros(pm.nv)
                qq[vidx], vv[vidx], aa[vidx] = Q[k], QD[k], QDD[k]
                Y = pin.computeJointTorqueRegressor(pm, pdata, qq, vv, aa)[vidx]
                fr = np.zeros((n, 2 * n))
                fr[np.arange(n), 2 * np.arange(n)] = QD[k]
                fr[np.arange(n), 2 * np.arange(n) + 1] = np.sign(QD[k])
                rows.append(np.concatenate((Y, fr), axis=1))
            # FIGAROH stacks joint by joint (all samples of joint 1, then joint 2, ...)
            return np.concatenate([np.stack([r[j] for r in rows]) for j in range(n)], axis=0)

        W = W_of(Q, QD, QDD)
        y = np.concatenate([TAU[:, j] for j in range(n)])
        names = [f"p{i}" for i in range(W.shape[1])]
        params_std = {nm: 0.0 for nm in names}
        idx_e, params_r = get_index_eliminate(W, params_std, 1e-6)
        W_e = build_regressor_reduced(W, idx_e)
        dec = QRDecomposer()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = dec.double_decomposition(y, W_e, params_r, params_std)
            base_idx, _ = dec._identify_base_parameters(W_e, params_r)
        W_b, phi_b = res[0], res[3]
        fig_s = time.perf_counter() - t0
        qe, qde, qdde = random_trajectory(truth, seed=777).at(np.arange(0.0, 30.0, 0.01))
        We = build_regressor_reduced(W_of(qe, qde, qdde), idx_e)[:, list(base_idx)]
        T = inverse_dynamics(truth, qe, qde, qdde) + truth.friction_torque(qde)
        P = (We @ phi_b).reshape(n, -1).T
        fig_err = np.sqrt(np.mean((P - T) ** 2, axis=0)) / np.sqrt(np.mean(T ** 2, axis=0))
        out = {"ours": {"base_parameters_with_friction": r["base_parameters_with_friction"],
                        "base_parameters": r["base_parameters"], "held_out_error_pct": (100 * ours_err).round(4).tolist(),
                        "seconds": ours_s, "physically_consistent": True},
               "figaroh": {"base_parameters_with_friction": int(W_b.shape[1]),
                           "held_out_error_pct": (100 * fig_err).round(4).tolist(), "seconds": fig_s,
                           "physically_consistent": False}}
        print(f"ours:    {r['base_parameters_with_friction']} base parameters (36 inertial + 12 friction), held-out "
              f"error worst {100 * ours_err.max():.3f} %, {ours_s:.1f} s (bag read included, consistent SDP)")
        print(f"figaroh: {W_b.shape[1]} base parameters, held-out error worst {100 * fig_err.max():.3f} %, "
              f"{fig_s:.1f} s (from filtered samples in memory, plain least squares)")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("what", choices=("goals", "payload", "speed", "figaroh"))
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--skip-bare", action="store_true", help="speed: leave the bare rosbags read out (an hour's takes minutes)")
    ap.add_argument("--bag-dir", help="speed: keep the generated bags here and reuse them (an hour's is 1.5 GB)")
    ap.add_argument("--figaroh-path", default="/tmp/h3_fig")
    ap.add_argument("--json")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()}", flush=True)
    res = {"goals": goals, "payload": payload, "speed": speed, "figaroh": figaroh}[args.what](args)
    res["load_average_end"] = os.getloadavg()
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
