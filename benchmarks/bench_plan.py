#!/usr/bin/env python3
"""What planning a fleet run costs on the client: ``fleet.plan`` over many bags in object storage,
against the planner before, in alternating rounds of this run; and the same bags on local disk.

    scripts/netns-run .venv/bin/python benchmarks/bench_plan.py [--bags 48] [--rounds 5] [--rtt-ms 40]

Five ways in turn, every round: the local bags (one thread, PLAN_THREADS threads), and from the
bucket the planner before (one bag at a time, each summary read through the streaming read-ahead:
the baseline), one bag at a time with summary blocks (``BagRef.open(summary_only=True)``), and
PLAN_THREADS bags at once. The bags are copies of bench_tables.py's synthetic 1 kHz node bag (30 s
long: 13 MB, past a few read blocks), uploaded to an S3-compatible server on loopback (moto's
server, a process of its own) as ``s3://plan/robotNN/run/``; the task size is set below the bag's
size, so every bag's summary is read (what a large bag costs). Per way: the plan's wall time a
bag, medians of the rounds, and the medians of the rounds' ratios. Every plan is checked to be
the same tasks.

moto answers on the same two cores in a few ms a request, its own CPU; a real bucket answers in
tens of ms over a network. ``--rtt-ms R`` puts a relay on loopback between the client and moto,
a delay line of R/2 ms each way (the round trip of a bucket R ms away, at loopback's bandwidth;
this machine's kernel has no netem), so the planner waits as it would on one.
Writes benchmarks/results/plan.json (plan_rtt<R>ms.json with --rtt-ms).
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))


def start_relay(target: str, rtt_ms: float) -> str:
    """A TCP relay on 127.0.0.1 to ``target`` (http://host:port) in a thread of its own: a delay
    line of rtt_ms/2 in each direction — every piece of data goes out rtt_ms/2 after it came in,
    the order kept and the pieces pipelined (latency alone; loopback's bandwidth). Its URL."""
    host, port = target.removeprefix("http://").split(":")
    delay = rtt_ms / 2000.0
    ready, box = threading.Event(), {}

    async def pipe(reader, writer):
        loop = asyncio.get_running_loop()
        line: asyncio.Queue = asyncio.Queue()

        async def take():
            try:
                while data := await reader.read(1 << 16):
                    line.put_nowait((loop.time() + delay, data))
            except (ConnectionError, OSError):
                pass
            line.put_nowait((loop.time() + delay, b""))

        taker = asyncio.ensure_future(take())
        try:
            while True:
                due, data = await line.get()
                await asyncio.sleep(max(0.0, due - loop.time()))
                if not data:
                    break
                writer.write(data)
                await writer.drain()
        except (ConnectionError, OSError):
            pass
        finally:
            taker.cancel()
            writer.close()

    async def handle(creader, cwriter):
        sreader, swriter = await asyncio.open_connection(host, int(port))
        await asyncio.gather(pipe(creader, swriter), pipe(sreader, cwriter))

    async def serve():
        server = await asyncio.start_server(handle, "127.0.0.1", 0)
        box["port"] = server.sockets[0].getsockname()[1]
        ready.set()
        async with server:
            await server.serve_forever()
    threading.Thread(target=lambda: asyncio.run(serve()), daemon=True, name="relay").start()
    ready.wait(10)
    return f"http://127.0.0.1:{box['port']}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bags", type=int, default=48, help="copies of the bag (default 48)")
    ap.add_argument("--seconds", type=float, default=30.0, help="length of the bag (default 30 s: 13 MB, 13 chunks)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--rtt-ms", type=float, default=0.0, help="round trip to the bucket, through a relay (default 0: none)")
    a = ap.parse_args()
    from bench_storage import AWS_ENV, start_moto
    from bench_tables import generate

    from ledyn_ros.analysis import fleet
    from ledyn_ros.bags.locations import expand_bags
    env = {**os.environ, **AWS_ENV}
    os.environ.update(AWS_ENV)
    with tempfile.TemporaryDirectory(prefix="ledyn_bench_plan_") as tmp:
        bag = generate(Path(tmp) / "src", a.seconds / 60.0)
        size = sum(f.stat().st_size for f in bag.iterdir())
        local_root = Path(tmp) / "fleet"
        for k in range(a.bags):
            dst = local_root / f"robot{k:02d}" / "run"
            dst.mkdir(parents=True)
            for f in bag.iterdir():
                (dst / (f.name.replace(bag.name, "run"))).write_bytes(f.read_bytes())
        server, endpoint = start_moto(env)
        try:
            import s3fs
            fs = s3fs.S3FileSystem(endpoint_url=endpoint)
            fs.mkdir("plan")
            fs.put(f"{local_root}/", "plan/", recursive=True)
            opts = {"endpoint_url": start_relay(endpoint, a.rtt_ms) if a.rtt_ms > 0 else endpoint}
            where = {"local": expand_bags([local_root]), "s3": expand_bags(["s3://plan/"], opts)}
            assert len(where["s3"]) == len(where["local"]) == a.bags, (len(where["s3"]), len(where["local"]))
            target = max(1, size // 4)
            print(f"{a.bags} bags of {size / 1e6:.2f} MB ({a.seconds:g} s at 1 kHz), task size {target} B; "
                  f"s3 endpoint {opts['endpoint_url']} (round trip {a.rtt_ms:g} ms added); "
                  f"threads 1 against {fleet.PLAN_THREADS}", flush=True)
            runs, plans = [], {}
            n = fleet.PLAN_THREADS
            # the planner before (one bag at a time, each summary read through the streaming
            # read-ahead) is the baseline: fleet.open_file told to ignore summary_only
            opener = fleet.open_file
            modes = {"local": ("local", 1, opener), f"local_{n}": ("local", n, opener),
                     "s3_before": ("s3", 1, lambda bag, summary_only=False: opener(bag)),
                     "s3_1": ("s3", 1, opener), f"s3_{n}": ("s3", n, opener)}
            for k in range(a.rounds):
                got = {}
                for m in (list(modes) if k % 2 == 0 else list(modes)[::-1]):
                    place, threads, fleet.open_file = modes[m]
                    try:
                        t0 = time.perf_counter()
                        tasks = fleet.plan(where[place], target, threads=threads)
                        got[m] = time.perf_counter() - t0
                    finally:
                        fleet.open_file = opener
                    shape = [(t.index, t.owned, t.byte_span, t.spans) for t in tasks]
                    assert plans.setdefault(place, shape) == shape, f"{m}: the plan changed"
                runs.append(got)
                print(f"round {k + 1}: " + "  ".join(f"{m} {v:6.3f} s" for m, v in got.items())
                      + f"  s3 before/{n} threads: {got['s3_before'] / got[f's3_{n}']:.1f}x", flush=True)
            assert [x[0] for x in plans["s3"]] == [x[0] for x in plans["local"]]
        finally:
            server.terminate()
            server.wait(30)
    med = {m: statistics.median(r[m] for r in runs) for m in runs[0]}
    ratio = {"s3_before_to_now": statistics.median(r["s3_before"] / r[f"s3_{n}"] for r in runs),
             "s3_before_to_blocks": statistics.median(r["s3_before"] / r["s3_1"] for r in runs),
             "s3_1_to_threads": statistics.median(r["s3_1"] / r[f"s3_{n}"] for r in runs),
             "local_1_to_threads": statistics.median(r["local"] / r[f"local_{n}"] for r in runs)}
    load = os.getloadavg()[0]
    per = {m: v / a.bags * 1e3 for m, v in med.items()}
    print(f"medians of {a.rounds} rounds, ms a bag: " + "  ".join(f"{m} {v:.1f}" for m, v in per.items())
          + f"; from s3: before / now {ratio['s3_before_to_now']:.1f}x (summary blocks "
          f"{ratio['s3_before_to_blocks']:.1f}x, then {n} threads {ratio['s3_1_to_threads']:.1f}x); local one thread / "
          f"{n}: {ratio['local_1_to_threads']:.1f}x (load average {load:.1f} on {os.cpu_count()} cores)")
    out = HERE / "results" / ("plan.json" if not a.rtt_ms else f"plan_rtt{a.rtt_ms:g}ms.json")
    out.write_text(json.dumps({"bags": a.bags, "rtt_ms": a.rtt_ms, "bag_bytes": size, "task_bytes": target, "threads": n,
                               "rounds": runs, "medians_s": med, "median_ratios": ratio,
                               "tasks": len(plans["s3"]), "load_average": load}, indent=2) + "\n")
    print(f"results: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
