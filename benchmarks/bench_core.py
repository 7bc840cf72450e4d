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
   chain with skewed axes.
3. Compile cost: the node's start (``OneState.compile()``) in a new process on a fresh cache
   folder, and again on the filled one.
4. Table 1's analogue: the report's Lagrange-Euler terms, case I and II.
Writes benchmarks/results/core.json.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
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
from ledyn_ros.dynamics.urdf_export import to_urdf  # noqa: E402


def pin_setup(model):
    pm = pin.buildModelFromXML(to_urdf(model))
    pm.gravity.linear[:] = model.gravity
    return pm, pm.createData()


def pin_split(pm, pd, q, qd, qdd):
    G = pin.computeGeneralizedGravity(pm, pd, q)
    nle = pin.nonLinearEffects(pm, pd, q, qd)
    tau = pin.rnea(pm, pd, q, qd, qdd)
    return tau - nle, nle - G, G, tau


def per_call(fn, n):
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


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
    link0 to link8); "chain<n>" (:func:`skew_chain_urdf`)."""
    if arm == "panda":
        import importlib.metadata
        import warnings
        robots = importlib.metadata.distribution("example-robot-data").locate_file(
            "cmeel.prefix/share/example-robot-data/robots")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")             # the fingers held rigid: listed in a warning
            return load_model((Path(robots) / "panda_description/urdf/panda.urdf").read_text(),
                              root="panda_link0", tip="panda_link8")
    if arm.startswith("chain"):
        return load_model(skew_chain_urdf(int(arm[5:])))
    return load_model(arm)


def batch(arm, N, loop_n, rounds):
    """``split_torques`` over N states -- the compiled batch (every core) and the numpy one
    (LEDYN_JIT=off) -- against a Python loop over Pinocchio's three calls (per state, over
    ``loop_n`` states), in alternating rounds; medians of the per-round ratios."""
    model = arm_model(arm)
    k = kernels(model)
    t0 = time.perf_counter()
    k.split.batch_compiled(3, model.n)
    compile_s = time.perf_counter() - t0
    pm, pd = pin_setup(model)
    rng = np.random.default_rng(2)
    Q, QD, QDD = rng.uniform(-1, 1, size=(3, N, model.n))

    def ours(jit_mode):
        os.environ["LEDYN_JIT"] = jit_mode
        try:
            t0 = time.perf_counter()
            split_torques(model, Q, QD, QDD)
            return (time.perf_counter() - t0) / N
        finally:
            os.environ.pop("LEDYN_JIT")

    t_loop, t_jit, t_np = [], [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for i in range(loop_n):
            pin_split(pm, pd, Q[i], QD[i], QDD[i])
        t_loop.append((time.perf_counter() - t0) / loop_n)
        t_jit.append(ours("always"))
        t_np.append(ours("off"))
    # memory: what each call allocates beyond its four (N, n) outputs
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
    return {"arm": arm, "n": model.n, "N": N, "threads": jit.threads(), "split_ops": k.split.n_ops,
            "compile_batch_s": compile_s, "kernels": k.split.batch_jit_status,
            "ours_us_per_state": us, "numpy_us_per_state": med(t_np) * 1e6,
            "pinocchio_loop_us_per_state": med(t_loop) * 1e6,
            "speedup": med([a / b for a, b in zip(t_loop, t_jit)]),
            "speedup_numpy": med([a / b for a, b in zip(t_loop, t_np)]),
            "ns_per_op_per_thread": us * 1e3 * jit.threads() / k.split.n_ops,
            "scratch_MB": scratch["always"], "scratch_numpy_MB": scratch["off"],
            "outputs_MB": 4 * N * model.n * 8 / 2 ** 20}


COMPILE_CHILD = """
import json, sys, time
sys.path.insert(0, {here!r})
from bench_core import arm_model
from ledyn_ros.dynamics import OneState
model = arm_model({arm!r})
one = OneState(model)
t0, c0 = time.perf_counter(), time.process_time()
status = one.compile()
print(json.dumps({{"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0,
                  "status": status, "compiled": one.compiled}}))
"""


def compile_cost(arm, cache):
    """The node's start for ``arm``: OneState.compile() (both one-state kernels) in a new process
    on a fresh cache folder, then in another process on the filled one."""
    out = {"arm": arm}
    for label in ("fresh_cache", "warm_cache"):
        env = dict(os.environ, LEDYN_CACHE_DIR=str(cache / arm))
        r = subprocess.run([sys.executable, "-c", COMPILE_CHILD.format(here=str(Path(__file__).parent), arm=arm)],
                           capture_output=True, text=True, env=env, timeout=900, check=True)
        res = json.loads(r.stdout.strip().splitlines()[-1])
        assert res["compiled"], res["status"]
        out[label + "_s"], out[label + "_cpu_s"] = res["seconds"], res["cpu_seconds"]
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")
    ap.add_argument("--arms", help="comma-separated arms instead of all (report arms, panda, chain<n>)")
    args = ap.parse_args()
    chosen = args.arms.split(",") if args.arms else None
    # one-state blocks of ~0.2-2 ms, each shorter than a time slice: on a loaded machine a preemption
    # spoils a few blocks (the median ignores them), not the long block of the slower side
    blocks, calls, N, loop_n, rounds = (21, 200, 20_000, 2_000, 3) if args.quick else (101, 200, 1_000_000, 20_000, 3)
    res = {"python": platform.python_version(), "numpy": np.__version__, "pinocchio": pin.__version__,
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
    for arm in chosen or ("puma560", "stanford", "panda", "chain20"):
        r = batch(arm, N, loop_n, rounds)
        res["batch"].append(r)
        print(f"{arm:9s} {r['n']:3d} {r['split_ops']:5d} {r['ours_us_per_state']:7.3f} {r['numpy_us_per_state']:7.3f} "
              f"{r['pinocchio_loop_us_per_state']:9.3f} {r['speedup']:8.1f} {r['speedup_numpy']:7.1f} "
              f"{r['ns_per_op_per_thread']:9.2f} {r['scratch_MB']:10.1f} {r['scratch_numpy_MB']:9.1f} "
              f"{r['compile_batch_s']:9.1f}")
    print("\nCompile cost: OneState.compile() (split + total) in a new process, fresh cache, then warm "
          "(wall clock; CPU of the process)")
    res["compile"] = []
    with tempfile.TemporaryDirectory() as cache:
        for arm in chosen or ("puma560", "panda"):
            r = compile_cost(arm, Path(cache))
            res["compile"].append(r)
            print(f"{arm:9s} fresh {r['fresh_cache_s']:6.2f} s (CPU {r['fresh_cache_cpu_s']:5.2f} s)   "
                  f"warm {r['warm_cache_s']:6.2f} s (CPU {r['warm_cache_cpu_s']:5.2f} s)")
    t = table1_timing(repeats=500 if args.quick else 3000)
    res["table1"] = t
    print("\nTable 1 analogue (Stanford, one state): "
          f"I {t['I'] * 1e6:.1f} µs, II {t['II'] * 1e6:.1f} µs, II/I {t['II'] / t['I']:.2f} "
          f"(report: 0.208 s, 0.147 s, 0.71); compiled NE split {t['NE'] * 1e6:.1f} µs")
    out = Path(__file__).resolve().parent / "results" / ("core_quick.json" if args.quick else "core.json")
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
