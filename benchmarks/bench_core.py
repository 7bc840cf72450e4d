"""Speed of the dynamics core, as ratios against Pinocchio measured in the same process.

    .venv/bin/python benchmarks/bench_core.py [--quick] [--arms puma560,panda,...]

1. One state, all three parts (inertial, Coriolis/centripetal, gravity) and the total, against
   Pinocchio's three-way split from Python (rnea, nonLinearEffects, computeGeneralizedGravity):
   ``split_torques`` (arrays, checked), ``OneState.split`` (the node's call, floats) and the
   kernel alone; the same for the total alone (``inverse_dynamics``, ``OneState.total``, kernel)
   against ``pin.rnea``. Blocks of each alternate with blocks of Pinocchio's, so both see the same
   machine load; the figure is the median over blocks of the per-block ratio, and OneState's
   overhead over the kernel the median of the per-block differences.
2. A batch of 10⁶ states: ``split_torques`` on (N, n) arrays -- the batch kernel in machine code on
   every core, and the numpy one -- against a Python loop over Pinocchio's split (timed on a
   subset, per state), alternating rounds, medians; the peak memory each adds beyond its inputs
   and outputs; for the PUMA 560, the Stanford arm, a 7-joint URDF arm (Panda) and a 20-joint
   tree (PR2, with its 10 mimic joints; ``chain<n>`` gives a serial arm with skewed axes). Each
   arm's compiled batch is checked against the one-state kernels and Pinocchio first.
3. Compile cost as a stranger meets it: a user's script in a new process with a new, empty HOME
   (fresh cache), then again on the cache it filled, several rounds, medians.
4. Table 1's analogue: the report's Lagrange-Euler terms, case I and II.
Writes benchmarks/results/core.json.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pinocchio as pin

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ledyn_ros.analysis.paper import table1_timing  # noqa: E402
from ledyn_ros.dynamics import OneState, inverse_dynamics, jit, load_model, split_torques  # noqa: E402
from ledyn_ros.dynamics.newton_euler import kernels  # noqa: E402
from peers import per_call, pin_setup, pin_split, pin_state, robot_text  # noqa: E402


def single_state(arm, blocks, calls, total_only=False, python_kernels=False):
    """Ours against Pinocchio for one state: the public array call (``split_torques`` /
    ``inverse_dynamics``, which check their inputs), the node's call (``OneState``, from floats)
    and the kernel alone (the compiled function on a prepared argument tuple), each block of each
    alternating with a block of Pinocchio's. ``python_kernels``: the kernels evaluated by CPython
    (as with LEDYN_JIT=off or without numba) instead of numba's machine code."""
    model = arm_model(arm)
    one = OneState(model)
    status = one.compile()
    k = kernels(model)
    saved = k.split.one, k.total.one
    if python_kernels:
        k.split.one, k.total.one = k.split.scalar, k.total.scalar
        status = "python"
    pm, pd = pin_setup(model)
    rng = np.random.default_rng(1)
    q, qd, qdd = rng.uniform(-1, 1, size=(3, model.n))
    ql, qdl, qddl = q.tolist(), qd.tolist(), qdd.tolist()
    args = (*ql, *qdl, *qddl, *k.payload)
    if total_only:                                        # the total alone: one RNEA pass each
        kern = k.total
        ours = {"array call": lambda: inverse_dynamics(model, q, qd, qdd),
                "OneState": lambda: one.total(ql, qdl, qddl),
                "kernel": lambda: kern.one(*args)}
        theirs = lambda: pin.rnea(pm, pd, q, qd, qdd)        # noqa: E731
    else:
        kern = k.split
        ours = {"array call": lambda: split_torques(model, q, qd, qdd),
                "OneState": lambda: one.split(ql, qdl, qddl),
                "kernel": lambda: kern.one(*args)}
        theirs = lambda: pin_split(pm, pd, q, qd, qdd)      # noqa: E731
    theirs()
    for fn in ours.values():
        fn()
    t_pin, t_ours, ratios, overhead = [], {c: [] for c in ours}, {c: [] for c in ours}, []
    for _ in range(blocks):
        for c, fn in ours.items():
            a = per_call(theirs, calls)
            b = per_call(fn, calls)
            t_pin.append(a)
            t_ours[c].append(b)
            ratios[c].append(b / a)
        overhead.append(t_ours["OneState"][-1] - t_ours["kernel"][-1])
    k.split.one, k.total.one = saved
    med = statistics.median
    return {"arm": arm, "what": "total" if total_only else "split", "kernels": status,
            "pinocchio_us": med(t_pin) * 1e6,
            "ours_us": {c: med(t) * 1e6 for c, t in t_ours.items()},
            "ratio": {c: med(r) for c, r in ratios.items()},
            "onestate_overhead_us": med(overhead) * 1e6}


def skew_chain_urdf(n: int) -> str:
    """A serial arm of ``n`` revolute joints whose axes and offsets lie along no frame axis and
    whose links have full inertia tensors: nothing for the symbolic pass to fold away."""
    rng = np.random.default_rng(n)
    links, joints = ['<link name="l0"/>'], []
    for i in range(1, n + 1):
        m = rng.uniform(0.5, 3.0)
        a, b, c = rng.uniform(0.01, 0.03, 3)
        links.append(f'<link name="l{i}"><inertial><origin xyz="{rng.uniform(-0.05, 0.05):.4f} 0.01 0.08" '
                     f'rpy="0.1 0.2 0.3"/><mass value="{m:.3f}"/><inertia ixx="{a + b:.5f}" ixy="0.001" '
                     f'ixz="0.0005" iyy="{b + c:.5f}" iyz="0.0007" izz="{a + c:.5f}"/></inertial></link>')
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        x, y, z = rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.1, 0.3)
        r, p_, yw = rng.uniform(-0.5, 0.5, 3)
        joints.append(f'<joint name="j{i}" type="revolute"><parent link="l{i - 1}"/><child link="l{i}"/>'
                      f'<origin xyz="{x:.4f} {y:.4f} {z:.4f}" rpy="{r:.4f} {p_:.4f} {yw:.4f}"/>'
                      f'<axis xyz="{axis[0]:.5f} {axis[1]:.5f} {axis[2]:.5f}"/>'
                      '<limit lower="-3" upper="3" effort="100" velocity="5"/></joint>')
    return f'<robot name="skew{n}">' + "".join(links + joints) + "</robot>"


def arm_model(arm: str):
    """The report's arms by name; "panda" (the 7-joint arm of the pinned example-robot-data,
    link0 to link8); "pr2" (the whole PR2 tree of example-robot-data: 20 joints -- torso, head,
    two arms, grippers, casters -- and 10 mimic joints of the grippers, 30 bodies); "chain<n>"
    (:func:`skew_chain_urdf`)."""
    import warnings
    if arm in ("panda", "pr2"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")             # held fingers, PR2's sensor links: listed in warnings
            if arm == "pr2":
                return load_model(robot_text("pr2_description/urdf/pr2.urdf"))
            return load_model(robot_text("panda_description/urdf/panda.urdf"), root="panda_link0", tip="panda_link8")
    if arm.startswith("chain"):
        return load_model(skew_chain_urdf(int(arm[5:])))
    return load_model(arm)


def pin_for(arm, model):
    """(pm, pd, state, order): Pinocchio's model of ``arm``, ``state(q, qd, qdd)`` giving its
    arguments for one of our states, and where our joints are in its torques. The PR2 tree: the
    URDF itself with Pinocchio's own mimic joints (so both compute the same 20 torques), continuous
    joints as (cos, sin); every other arm: its URDF export."""
    if arm != "pr2":
        pm, pd = pin_setup(model)
        return pm, pd, lambda q, qd, qdd: (q, qd, qdd), list(range(model.n))
    pm = pin.buildModelFromXML(robot_text("pr2_description/urdf/pr2.urdf"), mimic=True)
    order = [pm.joints[pm.getJointId(nm)].idx_v for nm in model.joint_names]
    return pm, pm.createData(), lambda q, qd, qdd: pin_state(model, pm, q, qd, qdd)[:3], order


def load():
    """The 1-minute load average now (the machine is shared: recorded beside every figure)."""
    return float(Path("/proc/loadavg").read_text().split()[0])


def batch(arm, N, loop_n, rounds):
    """``split_torques`` over N states -- the compiled batch (every core) and the numpy one
    (LEDYN_JIT=off) -- against a Python loop over Pinocchio's three calls (per state, over
    ``loop_n`` states), in alternating rounds; medians of the per-round ratios. The compiled batch
    is checked against the one-state kernels (bit for bit) and Pinocchio (1e-9) before timing."""
    model = arm_model(arm)
    k = kernels(model)
    t0 = time.perf_counter()
    k.split.batch_compiled(3, model.n)
    compile_s = time.perf_counter() - t0
    pm, pd, pin_args, order = pin_for(arm, model)
    rng = np.random.default_rng(2)
    Q, QD, QDD = rng.uniform(-1, 1, size=(3, N, model.n))
    states = [pin_args(Q[i], QD[i], QDD[i]) for i in range(loop_n)]

    def ours(jit_mode):
        os.environ["LEDYN_JIT"] = jit_mode
        try:
            t0 = time.perf_counter()
            split_torques(model, Q, QD, QDD)
            return (time.perf_counter() - t0) / N
        finally:
            os.environ.pop("LEDYN_JIT")

    os.environ["LEDYN_JIT"] = "always"
    m = min(4096, loop_n)
    got = split_torques(model, Q[:m], QD[:m], QDD[:m])
    os.environ.pop("LEDYN_JIT")
    one = OneState(model)
    one.compile()
    for i in (0, 1, m // 2, m - 1):
        assert one.split(Q[i].tolist(), QD[i].tolist(), QDD[i].tolist()).total == tuple(got.total[i].tolist())
        ref = np.asarray(pin_split(pm, pd, *states[i])[3])[order]
        assert np.abs(got.total[i] - ref).max() <= 1e-9 * np.abs(ref).max()
    t_loop, t_jit, t_np, loads = [], [], [], []
    for _ in range(rounds):
        loads.append(load())
        t0 = time.perf_counter()
        for a in states:
            pin_split(pm, pd, *a)
        t_loop.append((time.perf_counter() - t0) / loop_n)
        t_jit.append(ours("always"))
        t_np.append(ours("off"))
    # memory: what each call allocates beyond its four (N, n) outputs (Python's allocator; the
    # compiled batch's tables of one chunk per thread are numba's, counted from the kernel)
    scratch = {}
    for jit_mode in ("always", "off"):
        os.environ["LEDYN_JIT"] = jit_mode
        tracemalloc.start()
        out = split_torques(model, Q, QD, QDD)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        os.environ.pop("LEDYN_JIT")
        scratch[jit_mode] = (peak - 4 * out.total.nbytes) / 2 ** 20
        del out
    med = statistics.median
    us = med(t_jit) * 1e6
    return {"arm": arm, "n": model.n, "bodies": len(model.joints), "N": N, "threads": jit.threads(),
            "split_ops": k.split.n_ops, "compile_batch_s": compile_s, "kernels": k.split.batch_jit_status,
            "ours_us_per_state": us, "numpy_us_per_state": med(t_np) * 1e6,
            "pinocchio_loop_us_per_state": med(t_loop) * 1e6,
            "speedup": med([a / b for a, b in zip(t_loop, t_jit)]),
            "speedup_numpy": med([a / b for a, b in zip(t_loop, t_np)]),
            "ns_per_op_per_thread": us * 1e3 * jit.threads() / k.split.n_ops,
            "scratch_MB": scratch["always"] + jit.threads() * k.split.batch_scratch_bytes(3, model.n) / 2 ** 20,
            "scratch_numpy_MB": scratch["off"], "outputs_MB": 4 * N * model.n * 8 / 2 ** 20,
            "loadavg": loads, "rounds": {"pinocchio_loop_us": [t * 1e6 for t in t_loop],
                                         "compiled_us": [t * 1e6 for t in t_jit], "numpy_us": [t * 1e6 for t in t_np]}}


COMPILE_CHILD = """
import json, time
t0, c0 = time.perf_counter(), time.process_time()
import warnings
from ledyn_ros.dynamics import OneState, load_model
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    model = load_model({source!r}, **{options!r})
one = OneState(model)
t1, c1 = time.perf_counter(), time.process_time()
status = one.compile()
print(json.dumps({{"compile_s": time.perf_counter() - t1, "compile_cpu_s": time.process_time() - c1,
                  "before_s": t1 - t0, "before_cpu_s": c1 - c0, "status": status, "compiled": one.compiled}}))
"""


def compile_source_of(arm):
    """What a user's script passes to load_model for ``arm``: a name, or a URDF's text and options."""
    if arm == "panda":
        return robot_text("panda_description/urdf/panda.urdf"), {"root": "panda_link0", "tip": "panda_link8"}
    if arm == "pr2":
        return robot_text("pr2_description/urdf/pr2.urdf"), {}
    return arm, {}


def compile_cost(arm, rounds):
    """The node's start for ``arm`` as a stranger would see it: a new process of a user's script
    (import, load_model, OneState.compile() -- both one-state kernels) with a new, empty HOME (so
    an empty ~/.cache), then the same script again on the cache it filled; ``rounds`` times, each
    with a new HOME. Wall clock and CPU of the whole process (from the parent: start to exit) and
    of compile() alone (from the child); medians, every round kept."""
    here = Path(__file__).resolve().parents[1]
    source, options = compile_source_of(arm)
    code = COMPILE_CHILD.format(source=source, options=options)
    env0 = {k: v for k, v in os.environ.items()
            if k not in ("LEDYN_CACHE_DIR", "XDG_CACHE_HOME", "NUMBA_CACHE_DIR", "LEDYN_JIT")}
    env0["PYTHONPATH"] = str(here)
    runs = {"fresh_cache": [], "warm_cache": []}
    for _ in range(rounds):
        with tempfile.TemporaryDirectory() as home:
            env = dict(env0, HOME=home)
            for label in ("fresh_cache", "warm_cache"):
                ld = load()
                ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
                t0 = time.perf_counter()
                r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                                   timeout=1800, check=True, cwd=home)
                wall = time.perf_counter() - t0
                ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
                res = json.loads(r.stdout.strip().splitlines()[-1])
                assert res["compiled"] and f"cached in {home}" in res["status"], res["status"]
                res.update(process_s=wall, process_cpu_s=(ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime),
                           loadavg=ld)
                runs[label].append(res)
    out = {"arm": arm, "rounds": runs}
    for label, rs in runs.items():
        for key in ("compile_s", "compile_cpu_s", "process_s", "process_cpu_s"):
            out[f"{label}_{key}"] = statistics.median(r[key] for r in rs)
        out[f"{label}_loadavg"] = [r["loadavg"] for r in rs]
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")
    ap.add_argument("--arms", help="comma-separated arms instead of all (report arms, panda, chain<n>)")
    ap.add_argument("--out", help="write the results here (default: benchmarks/results/core.json, "
                                  "core_quick.json with --quick)")
    args = ap.parse_args()
    chosen = args.arms.split(",") if args.arms else None
    # one-state blocks of ~0.2-2 ms, each shorter than a time slice: on a loaded machine a preemption
    # spoils a few blocks (the median ignores them), not the long block of the slower side
    blocks, calls, N, loop_n, rounds, compile_rounds = ((21, 200, 20_000, 2_000, 3, 1) if args.quick
                                                        else (101, 200, 1_000_000, 20_000, 5, 5))
    res = {"loadavg_at_start": Path("/proc/loadavg").read_text().split()[:3], "python": platform.python_version(), "numpy": np.__version__, "pinocchio": pin.__version__,
           "single": [], "batch": []}
    res["single_total"] = []
    for title, key, total_only in (("all three parts + total, against Pinocchio's three calls", "single", False),
                                   ("the total alone, against pin.rnea", "single_total", True)):
        print(f"One state, {title} (µs, and ratio to Pinocchio: medians of alternating blocks)")
        print(f"{'arm':10s} {'kernels':8s} {'pin':>6s} {'array call':>16s} {'OneState':>16s} {'kernel':>16s} "
              f"{'OneState-kernel':>16s}")
        for arm in chosen or ("puma560", "stanford"):
            for python_kernels in (False, True):
                r = single_state(arm, blocks, calls, total_only=total_only, python_kernels=python_kernels)
                res[key].append(r)
                cols = " ".join(f"{r['ours_us'][c]:7.2f} ({r['ratio'][c]:5.2f}x)" for c in r["ours_us"])
                print(f"{arm:10s} {'python' if python_kernels else 'numba':8s} {r['pinocchio_us']:6.2f} {cols} "
                      f"{r['onestate_overhead_us']:16.2f}")
    print(f"\nBatch of {N} states, split_torques (compiled, {jit.threads()} threads; numpy) against a Python "
          "loop over Pinocchio's three calls (µs per state, medians of alternating rounds)")
    print(f"{'arm':9s} {'n':>3s} {'ops':>5s} {'ours':>7s} {'numpy':>7s} {'pin loop':>9s} {'speedup':>8s} "
          f"{'numpy':>7s} {'ns/op/thr':>9s} {'scratch MB':>10s} {'numpy MB':>9s} {'compile s':>9s}")
    for arm in chosen or ("puma560", "stanford", "panda", "pr2"):
        r = batch(arm, N, loop_n, rounds)
        res["batch"].append(r)
        print(f"{arm:9s} {r['n']:3d} {r['split_ops']:5d} {r['ours_us_per_state']:7.3f} {r['numpy_us_per_state']:7.3f} "
              f"{r['pinocchio_loop_us_per_state']:9.3f} {r['speedup']:8.1f} {r['speedup_numpy']:7.1f} "
              f"{r['ns_per_op_per_thread']:9.2f} {r['scratch_MB']:10.1f} {r['scratch_numpy_MB']:9.1f} "
              f"{r['compile_batch_s']:9.1f}")
    print(f"\nCompile cost: a user's script (import, load_model, OneState.compile()) in a new process with a "
          f"new HOME, then again on the cache it filled; medians of {compile_rounds} rounds "
          "(wall clock, CPU; the whole process and compile() alone)")
    res["compile"] = []
    for arm in chosen or ("puma560", "panda"):
        r = compile_cost(arm, compile_rounds)
        res["compile"].append(r)
        for label in ("fresh_cache", "warm_cache"):
            print(f"{arm:9s} {label:11s} process {r[label + '_process_s']:6.2f} s (CPU {r[label + '_process_cpu_s']:5.2f} s)"
                  f"   compile() {r[label + '_compile_s']:6.2f} s (CPU {r[label + '_compile_cpu_s']:5.2f} s)"
                  f"   load {r[label + '_loadavg']}")
    t = table1_timing(repeats=500 if args.quick else 3000)
    res["table1"] = t
    print("\nTable 1 analogue (Stanford, one state): "
          f"I {t['I'] * 1e6:.1f} µs, II {t['II'] * 1e6:.1f} µs, II/I {t['II'] / t['I']:.2f} "
          f"(report: 0.208 s, 0.147 s, 0.71); compiled NE split {t['NE'] * 1e6:.1f} µs")
    out = Path(args.out) if args.out else (
        Path(__file__).resolve().parent / "results" / ("core_quick.json" if args.quick else "core.json"))
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
