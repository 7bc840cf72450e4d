#!/usr/bin/env python3
"""What reading a bag from object storage costs: ``analyse_bag`` on the same node bag read locally
and from an S3-compatible server on loopback (moto's server in a process of its own), in alternating
rounds of this run, each measurement in a fresh process.

    scripts/netns-run .venv/bin/python benchmarks/bench_storage.py [--minutes 1] [--rounds 3]

The bag is bench_tables.py's synthetic 1 kHz node bag (7 messages per sample), generated in a
temporary folder and uploaded to ``s3://bench/``. Per mode: wall seconds, messages, peak RSS; the
figure is the median of the rounds' s3 / local ratios (moto serves from Python on the same cores,
so this is an upper bound of the client's own cost: a real S3 or MinIO serves faster, but over a
real network). Then the client's CPU (process time, not wall: the server's work is not in it) of
mcap's record reader over the file, locally, through the remote fsspec file alone and through
``BagRef.open()``, medians of the rounds.
Writes benchmarks/results/storage.json.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

HERE = Path(__file__).resolve().parent
AWS_ENV = {"AWS_ACCESS_KEY_ID": "bench", "AWS_SECRET_ACCESS_KEY": "bench", "AWS_DEFAULT_REGION": "us-east-1",
           "AWS_EC2_METADATA_DISABLED": "true", "AWS_CONFIG_FILE": os.devnull, "AWS_SHARED_CREDENTIALS_FILE": os.devnull}


def records(how: str, bag: str, endpoint: str) -> None:
    """The client's CPU for one pass of mcap's record reader over the bag's file: a local file,
    the remote fsspec file alone, or BagRef.open() (that file behind an io.BufferedReader)."""
    from mcap.stream_reader import StreamReader

    from ledyn_ros.bags.locations import BLOCK_SIZE, expand_bags
    ref = expand_bags([bag], {"endpoint_url": endpoint} if bag.startswith("s3://") else {})[0]
    openers = {"local": lambda: open(ref.data_url, "rb", buffering=1 << 20), "bagref": ref.open,
               "fsspec": lambda: ref.filesystem().open(ref.data_url, "rb", block_size=BLOCK_SIZE,
                                                       cache_type="readahead")}
    t0 = time.process_time()
    with openers[how]() as f:
        n = sum(1 for _ in StreamReader(f, emit_chunks=False, validate_crcs=False).records)
    print(json.dumps({"mode": f"records-{how}", "cpu_seconds": time.process_time() - t0, "records": n}))


def child(mode: str, bag: str, endpoint: str) -> None:
    if mode.startswith("records-"):
        records(mode.split("-", 1)[1], bag, endpoint)
        return
    from ledyn_ros.analysis import cli
    from ledyn_ros.bags.locations import expand_bags
    t0 = time.perf_counter()
    ref = expand_bags([bag], {"endpoint_url": endpoint} if mode == "s3" else {})[0]
    stream, run = cli.analyse_bag(ref, progress=False)
    dt = time.perf_counter() - t0
    print(json.dumps({"mode": mode, "seconds": dt, "messages": stream.report.messages, "samples": run.samples,
                      "complete": stream.report.complete, "bytes": ref.data_size,
                      "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_moto(env) -> tuple[subprocess.Popen, str]:
    port = free_port()
    server = subprocess.Popen([str(Path(sys.executable).parent / "moto_server"), "-H", "127.0.0.1", "-p", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    endpoint = f"http://127.0.0.1:{port}"
    for _ in range(600):                               # up to a minute on a loaded machine
        try:
            urllib.request.urlopen(f"{endpoint}/moto-api/", timeout=5).close()
            return server, endpoint
        except OSError:
            if server.poll() is not None:
                raise SystemExit("moto_server exited")
            time.sleep(0.1)
    server.kill()
    raise SystemExit("moto_server did not answer")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=1.0, help="length of the synthetic bag (default 1)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--child", nargs=3, metavar=("MODE", "BAG", "ENDPOINT"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        child(*a.child)
        return 0
    env = {**os.environ, **AWS_ENV}
    os.environ.update(AWS_ENV)
    sys.path.insert(0, str(HERE))
    from bench_tables import generate
    with tempfile.TemporaryDirectory(prefix="ledyn_bench_storage_") as tmp:
        bag = generate(Path(tmp), a.minutes)
        server, endpoint = start_moto(env)
        try:
            import s3fs
            fs = s3fs.S3FileSystem(endpoint_url=endpoint)
            fs.mkdir("bench")
            fs.put(f"{bag}/", f"bench/{bag.name}/", recursive=True)
            where = {"local": str(bag), "s3": f"s3://bench/{bag.name}"}
            size = sum(f.stat().st_size for f in bag.glob("*.mcap"))
            print(f"bag: {bag.name}, {size / 1e6:.0f} MB, {a.minutes:g} min at 1 kHz; s3 endpoint {endpoint}")
            runs = []
            for k in range(a.rounds):
                order = ("local", "s3") if k % 2 == 0 else ("s3", "local")
                got = {}
                for mode in order:
                    p = subprocess.run([sys.executable, __file__, "--child", mode, where[mode], endpoint],
                                       capture_output=True, text=True, env=env)
                    if p.returncode != 0:
                        print(p.stderr[-3000:], file=sys.stderr)
                        return 1
                    got[mode] = json.loads(p.stdout.strip().splitlines()[-1])
                assert got["local"]["messages"] == got["s3"]["messages"] and got["s3"]["complete"]
                runs.append(got)
                print(f"round {k + 1}: " + "  ".join(
                    f"{m} {got[m]['seconds']:6.1f} s ({got[m]['messages'] / got[m]['seconds']:7.0f} msg/s, "
                    f"peak RSS {got[m]['peak_rss_mb']:4.0f} MB)" for m in ("local", "s3"))
                    + f"  s3/local {got['s3']['seconds'] / got['local']['seconds']:.2f}x", flush=True)
            cpu = {m: [] for m in ("local", "fsspec", "bagref")}
            for k in range(a.rounds):
                for how in (("local", "fsspec", "bagref") if k % 2 == 0 else ("bagref", "fsspec", "local")):
                    p = subprocess.run([sys.executable, __file__, "--child", f"records-{how}",
                                        where["local" if how == "local" else "s3"], endpoint],
                                       capture_output=True, text=True, env=env)
                    if p.returncode != 0:
                        print(p.stderr[-3000:], file=sys.stderr)
                        return 1
                    cpu[how].append(json.loads(p.stdout.strip().splitlines()[-1])["cpu_seconds"])
            print("record reader, client CPU (median of %d): " % a.rounds + "  ".join(
                f"{m} {statistics.median(v):.2f} s" for m, v in cpu.items())
                + f"  fsspec file alone / local {statistics.median(cpu['fsspec']) / statistics.median(cpu['local']):.2f}x"
                + f"  BagRef.open() / local {statistics.median(cpu['bagref']) / statistics.median(cpu['local']):.2f}x")
        finally:
            server.terminate()
            server.wait(30)
    ratio = statistics.median(r["s3"]["seconds"] / r["local"]["seconds"] for r in runs)
    load = os.getloadavg()[0]
    print(f"median s3 / local over {a.rounds} rounds: {ratio:.2f}x (load average {load:.1f} on {os.cpu_count()} cores)")
    out = HERE / "results" / "storage.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"minutes": a.minutes, "size_mb": size / 1e6, "rounds": a.rounds,
                               "median_ratio_s3_to_local": ratio, "load_average": load, "runs": runs,
                               "record_reader_cpu_seconds": cpu}, indent=2) + "\n")
    print(f"results: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
