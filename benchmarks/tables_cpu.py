"""RunAnalysis over a node bag's messages decoded beforehand, CPU time per message: the analysis'
own work without the file read and the decoding (which ``bench_tables.py`` includes). The tree
under test is the one on PYTHONPATH, so two trees compare in alternating runs:

    PYTHONPATH=$PWD .venv/bin/python benchmarks/tables_cpu.py BAG [RUNS]

BAG: a node bag (e.g. one ``bench_tables.py --bag-dir DIR`` keeps). Prints JSON: the median over
RUNS (default 3) of the thread's CPU µs per message."""
import json
import statistics
import sys
import time

from ledyn_ros.analysis.bag_tables import RunAnalysis
from ledyn_ros.bags.sources import open_bag
from ledyn_ros.bags.topics import topic_kind
bag = sys.argv[1]
stream = open_bag(bag)
msgs = []
for m in stream.messages():
    k = topic_kind(m.topic)
    if k is not None:
        msgs.append((k, stream.decode(m)))
meta = stream.metadata.get("ledyn_ros", {})
per = []
for _ in range(int(sys.argv[2]) if len(sys.argv) > 2 else 3):
    run = RunAnalysis(metadata=meta)
    t = time.thread_time_ns()
    for k, msg in msgs:
        run.feed(k, msg)
    run.finish()
    per.append((time.thread_time_ns() - t) / len(msgs) * 1e-3)
print(json.dumps({"cpu_us_per_msg": statistics.median(per), "runs": per, "samples": run.samples, "messages": len(msgs)}))
