#!/usr/bin/env python3
"""What planning a fleet run costs on the client: ``fleet.plan`` over many bags in object storage,
reading their summaries one at a time (``threads=1``) against ``fleet.PLAN_THREADS`` at once, in
alternating rounds of this run; and the same bags on local disk.

    scripts/netns-run .venv/bin/python benchmarks/bench_plan.py [--bags 48] [--rounds 5] [--rtt-ms 40]

The bags are copies of bench_tables.py's synthetic 1 kHz node bag (a few seconds long), uploaded to
an S3-compatible server on loopback (moto's server, a process of its own) as
``s3://plan/robotNN/run/``; the task size is set below the bag's size, so every bag's summary is
read (what a large bag costs). Per mode: the plan's wall seconds, medians of the rounds, and the
median of the rounds' threads=1 / threads=N ratios. Every plan is checked to be the same tasks.
moto answers on the same two cores in a few ms a request, its own CPU; a real bucket answers in
tens of ms over a network. ``--rtt-ms R`` puts a relay on loopback between the client and moto
that holds every piece of data it forwards for R/2 ms each way (the round trip of a bucket R ms
away; this machine's kernel has no netem), so the serial planner waits as it would on one.
Writes benchmarks/results/plan.json.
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
    """A TCP relay on 127.0.0.1 to ``target`` (http://host:port) in a thread of its own: every piece
    of data is forwarded rtt_ms/2 later in each direction (the order kept). Its endpoint URL."""
    host, port = target.removeprefix("http://").split(":")
    delay = rtt_ms / 2000.0
    ready, box = threading.Event(), {}

    async def pipe(reader, writer):
        try:
            while data := await reader.read(1 << 16):
                await asyncio.sleep(delay)
                writer.write(data)
                await writer.drain()
        except (ConnectionError, OSError):
            pass
        finally:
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
    ap.add_argument("--seconds", type=float, default=3.0, help="length of the bag (default 3 s)")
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
            modes = [("local", 1), ("local", fleet.PLAN_THREADS), ("s3", 1), ("s3", fleet.PLAN_THREADS)]
            for k in range(a.rounds):
                got = {}
                for place, threads in (modes if k % 2 == 0 else modes[::-1]):
                    t0 = time.perf_counter()
                    tasks = fleet.plan(where[place], target, threads=threads)
                    got[f"{place}_{threads}"] = time.perf_counter() - t0
                    shape = [(t.index, t.owned, t.byte_span) for t in tasks]
                    assert plans.setdefault(place, shape) == shape, f"{place}: the plan changed"
                runs.append(got)
                print(f"round {k + 1}: " + "  ".join(f"{m} {v:6.3f} s" for m, v in got.items())
                      + f"  s3 1/{fleet.PLAN_THREADS}: {got['s3_1'] / got[f's3_{fleet.PLAN_THREADS}']:.1f}x",
                      flush=True)
            assert [i for i, _, _ in plans["s3"]] == [i for i, _, _ in plans["local"]]
        finally:
            server.terminate()
            server.wait(30)
    n = fleet.PLAN_THREADS
    med = {m: statistics.median(r[m] for r in runs) for m in runs[0]}
    ratio = {p: statistics.median(r[f"{p}_1"] / r[f"{p}_{n}"] for r in runs) for p in ("local", "s3")}
    load = os.getloadavg()[0]
    print(f"medians of {a.rounds} rounds: " + "  ".join(f"{m} {v:.3f} s" for m, v in med.items())
          + f"; per bag from s3: {med['s3_1'] / a.bags * 1e3:.1f} ms serial, {med[f's3_{n}'] / a.bags * 1e3:.1f} ms "
          f"with {n} threads; threads 1/{n}: s3 {ratio['s3']:.1f}x, local {ratio['local']:.1f}x "
          f"(load average {load:.1f} on {os.cpu_count()} cores)")
    out = HERE / "results" / ("plan.json" if not a.rtt_ms else f"plan_rtt{a.rtt_ms:g}ms.json")
    out.write_text(json.dumps({"bags": a.bags, "rtt_ms": a.rtt_ms, "bag_bytes": size, "task_bytes": target, "threads": n,
                               "rounds": runs, "medians_s": med, "median_ratio_serial_to_threads": ratio,
                               "tasks": len(plans["s3"]), "load_average": load}, indent=2) + "\n")
    print(f"results: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
