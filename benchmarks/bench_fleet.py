"""ledyn_tables on a Dask cluster: the one-hour bag on 1 and 2 local workers, and the numbers of the
scaling model in doc/fleet.md (issue 11).

    .venv/bin/python benchmarks/bench_fleet.py --bag /work/bagcache/hour --rounds 2 [--tasks K]

Each round runs the same planned tasks (``fleet.plan``, fixed ``--task-bytes``) on a fresh
``LocalCluster`` of 1, then of 2 worker processes (one thread each, 127.0.0.1), alternating, and
takes the wall time from submitting the tasks to the last merged result (cluster start-up apart,
and measured too). Reported: the medians, the speed-up 1 worker / 2 workers as a ratio, the CPU
the machine gave meanwhile (load average, busy share of all cores from psutil, this benchmark's
own workers' CPU seconds), each worker's peak RSS (VmHWM), the bytes moved per task (the pickled
task sent, the pickled result returned) and the scheduler's overhead per task (2000 empty tasks
on the same cluster). ``--json FILE`` saves it all.

``--make-bag DIR --minutes M`` only writes a synthetic bag of the node (bench_tables' generator) and
exits: doc/fleet.md uses it for its examples.
"""
from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NOOPS = 2000                   # empty tasks timed for the scheduler overhead per task
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def vm_hwm_mb() -> float:
    """This process's peak resident set (VmHWM), MB; ru_maxrss would carry over from the parent."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def cpu_seconds() -> float:
    t = os.times()
    return t.user + t.system


def noop(x):
    return x


def one_round(tasks, options, workers: int) -> dict:
    import psutil
    from distributed import Client

    from ledyn_ros.analysis import fleet
    t0 = time.perf_counter()
    with fleet.local_cluster(workers) as cluster, Client(cluster) as client:
        startup = time.perf_counter() - t0
        cpu0 = client.run(cpu_seconds)
        psutil.cpu_percent(None)
        load0 = os.getloadavg()
        t1 = time.perf_counter()
        futures = client.map(fleet.run_task, tasks, options=options, pure=False, retries=fleet.TASK_RETRIES)
        results = []
        from distributed import as_completed
        for fut in as_completed(futures):
            results.append(fut.result())
        merged = fleet.merged(results)
        wall = time.perf_counter() - t1
        busy = psutil.cpu_percent(None)
        load1 = os.getloadavg()
        cpu1 = client.run(cpu_seconds)
        rss = client.run(vm_hwm_mb)
        sent = [len(pickle.dumps(t)) for t in tasks]
        back = [len(pickle.dumps(r)) for r in results]
        t2 = time.perf_counter()
        client.gather(client.map(noop, range(NOOPS), pure=False))
        per_noop = (time.perf_counter() - t2) / NOOPS
    r = next(iter(merged.values()))
    return {"workers": workers, "wall_s": wall, "startup_s": startup, "tasks": len(tasks),
            "messages": r.report.messages, "samples": r.run.samples,
            "worker_cpu_s": sum(cpu1[w] - cpu0[w] for w in cpu1),
            "busy_pct_all_cores": busy, "loadavg_before": load0, "loadavg_after": load1,
            "peak_rss_mb_per_worker": sorted(rss.values()),
            "task_bytes_sent_median": statistics.median(sent), "task_bytes_sent_max": max(sent),
            "result_bytes_median": statistics.median(back), "result_bytes_max": max(back),
            "scheduler_s_per_empty_task": per_noop,
            "tables": (r.report.summary(), r.run.binned.rows() if r.run.binned else None)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bag", default="/work/bagcache/hour", help="the bag (default: the one-hour bag)")
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds of 1 and 2 workers (default 2)")
    ap.add_argument("--task-bytes", type=int, default=None, help="task size (default: fleet.TARGET_BYTES)")
    ap.add_argument("--tasks", type=int, help="run only the first K tasks of the plan (a time budget on a "
                    "loaded machine; each task is as in a full run: its warm-up, tail and payload context)")
    ap.add_argument("--json", help="also save the results here")
    ap.add_argument("--plan-only", action="store_true", help="print the plan's figures (tasks, context read, "
                    "bytes of a pickled task) and exit")
    ap.add_argument("--make-bag", metavar="DIR", help="only write a synthetic bag of the node into DIR")
    ap.add_argument("--minutes", type=float, default=1.0, help="with --make-bag: its length (default 1)")
    args = ap.parse_args()
    if args.make_bag:
        from bench_tables import generate
        print(generate(Path(args.make_bag), args.minutes))
        return 0
    from ledyn_ros.analysis import fleet
    from ledyn_ros.bags.locations import expand_bags
    refs = expand_bags([args.bag])
    options = fleet.Options()
    t0 = time.perf_counter()
    tasks = fleet.plan(refs, args.task_bytes or fleet.TARGET_BYTES, options=options)
    plan_s = time.perf_counter() - t0
    planned = len(tasks)
    if args.tasks:
        tasks = tasks[:args.tasks]
    owned = [t.owned_bytes for t in tasks]
    owned_chunks = [sum(c.length for c in t.spans if t.owned[0] <= c.ordinal < t.owned[1]) if t.owned
                    else t.owned_bytes for t in tasks]          # a whole bag: read once, all owned
    read = [sum(c.length for c in t.spans) if t.owned else t.owned_bytes for t in tasks]
    sent = [len(pickle.dumps(t)) for t in tasks]
    print(f"{args.bag}: {refs[0].size / 2**20:.0f} MiB, {planned} tasks (planned in {plan_s:.2f} s), running "
          f"{len(tasks)} ({sum(t.owned_bytes for t in tasks) / 2**20:.0f} MiB), "
          f"owned {statistics.median(owned) / 2**20:.1f} MiB of the file median ({statistics.median(owned_chunks) / 2**20:.1f}"
          f" MiB of chunks), chunks read {sum(read) / sum(owned_chunks):.3f}x the owned ones (warm-up and tail), "
          f"a pickled task {statistics.median(sent) / 1e3:.0f} kB median ({max(sent) / 1e3:.0f} max)", flush=True)
    if args.plan_only:
        return 0
    rounds = []
    for k in range(args.rounds):
        for w in (1, 2):
            r = one_round(tasks, options, w)
            rounds.append(r)
            print(f"round {k + 1}, {w} worker(s): {r['wall_s']:.1f} s (start-up {r['startup_s']:.1f} s), "
                  f"busy {r['busy_pct_all_cores']:.0f} % of all cores, load {r['loadavg_before'][0]:.1f}"
                  f"->{r['loadavg_after'][0]:.1f}, workers' CPU {r['worker_cpu_s']:.0f} s, peak RSS "
                  f"{', '.join(f'{x:.0f}' for x in r['peak_rss_mb_per_worker'])} MB", flush=True)
    same = all(r["tables"] == rounds[0]["tables"] for r in rounds)
    med = {w: statistics.median(r["wall_s"] for r in rounds if r["workers"] == w) for w in (1, 2)}
    cpu = {w: statistics.median(r["worker_cpu_s"] for r in rounds if r["workers"] == w) for w in (1, 2)}
    last = rounds[-1]
    summary = {
        "bag": args.bag, "bag_bytes": refs[0].size, "tasks_planned": planned, "tasks_run": len(tasks),
        "owned_bytes_run": sum(t.owned_bytes for t in tasks), "plan_s": plan_s,
        "owned_bytes_median": statistics.median(owned), "chunks_read_over_owned": sum(read) / sum(owned_chunks),
        "median_wall_s": med, "speedup_2_over_1": med[1] / med[2], "median_worker_cpu_s": cpu,
        "messages": last["messages"], "samples": last["samples"], "tables_identical": same,
        "task_bytes_sent_median": last["task_bytes_sent_median"], "result_bytes_median": last["result_bytes_median"],
        "result_bytes_max": last["result_bytes_max"],
        "scheduler_s_per_empty_task": statistics.median(r["scheduler_s_per_empty_task"] for r in rounds),
        "peak_rss_mb_per_worker_max": max(max(r["peak_rss_mb_per_worker"]) for r in rounds),
        "rounds": [{k: v for k, v in r.items() if k != "tables"} for r in rounds]}
    print(f"median: 1 worker {med[1]:.1f} s, 2 workers {med[2]:.1f} s: speed-up {med[1] / med[2]:.2f}x "
          f"(workers' CPU {cpu[1]:.0f} s vs {cpu[2]:.0f} s); tables identical in every round: {same}")
    print(f"per task: {summary['task_bytes_sent_median']:.0f} B sent, {summary['result_bytes_median']:.0f} B "
          f"returned (max {summary['result_bytes_max']:.0f}); scheduler {summary['scheduler_s_per_empty_task'] * 1e3:.2f}"
          f" ms per empty task; peak RSS per worker <= {summary['peak_rss_mb_per_worker_max']:.0f} MB")
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1, default=str) + "\n")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
