"""``ledyn_tables BAG [BAG...]``: the report's error tables from recorded runs, without ROS.

BAG: a bag, a folder of bags, a glob or a URL (file://, s3://, gs://; ``--storage-options KEY=VALUE``
for the filesystem), expanded by ``bags.locations.expand_bags`` (doc/fleet.md).
For each bag (a rosbag2 folder, an .mcap or .db3 file, or a ROS 1 .bag): the error of neglecting
Coriolis/centripetal forces per joint, computed from the recorded inertial/coriolis/gravity outputs,
- at the report's operating points (q_i = 0.4, q̇_i = q̈_i = v, loads 0/1/2 kg): Tables 2-4 in the
  report's layout beside the published values (bags of different arms are combined);
- for any other run: binned by speed (and load), median / p95 / max per bin;
- the largest speed with the error under ``--tolerance`` (default 5 %), per joint and load.
``--model M [--root L --tip L] [--payload-model paper|rigid_body]`` also computes the split with
that model from the recorded states: beside the recorded split (recomputation), and from the
``sensor_msgs/JointState`` topics alone (any recorder's bag; q̈ estimated non-causally,
``--qdd-method``), with, where efforts are recorded, measured minus computed total per joint.

Output: terminal text (or ``--format markdown|csv``); with ``--out DIR`` also tables.md, CSVs and
PNG figures; ``--rrd FILE`` a Rerun recording of the recorded split (needs rerun-sdk);
``--parquet DIR`` every sample, per joint, as Parquet partitioned by bag (``analysis/parquet.py``).

Many bags, or large ones: ``--workers N`` runs the analysis on a local Dask cluster of N worker
processes, ``--scheduler ADDRESS`` on an existing one (reached within 10 s, else an error naming
it; never a silent fallback). The bags are cut into tasks (a large MCAP bag into ranges of whole
chunks of about ``--task-bytes``, 64 MiB by default) whose results merge exactly: the tables are
byte-identical to the one-process run, whoever runs them (doc/fleet.md). One progress bar covers
all tasks (``--no-progress``: none).
Exit status: 0 when every bag gave something, 1 when a bag could not be read at all (not a bag,
or nothing whole in it) or a BAG argument named none (nothing matched, no such bucket or key,
access denied), 2 on bad arguments. A truncated or damaged bag is read as far as it can
be, and the report says how much that was.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

from ..bags.locations import bag_name, expand_bags, parse_storage_options
from ..bags.reader import BagError
from ..bags.sources import open_bag
from ..dynamics import PAYLOAD_MODELS, LedynError
from . import acceleration, figures, fleet, paper
from .bag_tables import Recompute, RunAnalysis, format_binned, format_limits, paper_limits, paper_table, speed_limits
from .formatting import rows_csv
from .states import StatesAnalysis, format_effort

PROGRESS_MIN_BYTES = 8 * 2**20


def analyse_bag(path, bin_width=0.25, recompute: Recompute | None = None, sink=None,
                progress: bool | None = None, states: StatesAnalysis | None = None,
                joint_states_topics=None, rows=None):
    """One streaming pass over one bag: (stream, RunAnalysis); ``states`` (a StatesAnalysis) is fed
    the ``sensor_msgs/JointState`` topics (``joint_states_topics``, default every one that is not
    an output of the node) and the payload; ``rows`` is the RunAnalysis' per-sample hook (Parquet).
    Raises BagError for a file that is not a bag. (The live objects, for callers that want them;
    ``ledyn_tables`` itself runs ``fleet`` tasks.)"""
    bar = None

    def tick(pos):
        if bar is not None:
            bar.update(pos - bar.n)

    stream = open_bag(path, progress=tick)
    bar = progress_bar(stream.report.size_bytes, bag_name(path), progress)
    run = RunAnalysis(bin_width=bin_width, recompute=recompute, sink=sink, rows=rows)
    topics = tuple(joint_states_topics) if joint_states_topics else None
    try:
        fleet.feed(stream, ((True, m) for m in stream.messages()), run, states,
                   fleet.Options(bin_width=bin_width, joint_states_topics=topics))
    finally:
        if bar is not None:
            bar.close()
    return stream, run


def progress_bar(total: int, desc: str, progress: bool | None):
    """A tqdm bar over ``total`` bytes on stderr (None: ``progress`` False or under 8 MiB; shown
    only on a terminal unless ``progress`` is True)."""
    if progress is False or total < PROGRESS_MIN_BYTES:
        return None
    from tqdm import tqdm
    return tqdm(total=total, unit="B", unit_scale=True, desc=desc, disable=None if progress is None else False,
                leave=False, file=sys.stderr)


# ----------------------------------------------------------------------------------------------
# Arguments
# ----------------------------------------------------------------------------------------------

def parse_payload(text: str) -> tuple:
    """``KG``, ``KG,X,Y,Z`` or ``KG,X,Y,Z,IXX,IXY,IXZ,IYY,IYZ,IZZ`` -> (mass, com, inertia 9)."""
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not numbers: {text!r}") from None
    if len(v) not in (1, 4, 10):
        raise argparse.ArgumentTypeError(f"KG, KG,X,Y,Z or KG,X,Y,Z,IXX,IXY,IXZ,IYY,IYZ,IZZ; got {len(v)} numbers")
    com = tuple(v[1:4]) if len(v) >= 4 else (0.0, 0.0, 0.0)
    if len(v) == 10:
        ixx, ixy, ixz, iyy, iyz, izz = v[4:]
        inertia = (ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz)
    else:
        inertia = (0.0,) * 9
    return v[0], com, inertia


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="ledyn_tables", description=__doc__.split("\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("\n", 2)[2])
    ap.add_argument("bags", nargs="+", metavar="BAG",
                    help="rosbag2 folder (MCAP or SQLite3), .mcap or .db3 file, or ROS 1 .bag; a folder of "
                         "bags, a glob, or a URL: file://, s3://bucket/prefix/, gs://... (doc/fleet.md)")
    ap.add_argument("--storage-options", action="append", default=[], metavar="KEY=VALUE",
                    help="option of the s3:// / gs:// filesystem (s3fs, gcsfs), repeatable: e.g. "
                         "endpoint_url=http://127.0.0.1:9000, anon=true, profile=NAME, token=anon")
    ap.add_argument("--format", choices=("text", "markdown", "csv"), default="text",
                    help="what is printed on the terminal")
    ap.add_argument("--out", metavar="DIR", help="also write tables.md, CSVs and PNG figures here")
    ap.add_argument("--no-figures", action="store_true", help="with --out: no PNGs")
    ap.add_argument("--force", action="store_true", help="with --out/--parquet: write into a folder that is "
                    "not empty (files of the same name, the bags' Parquet partitions, are replaced)")
    ap.add_argument("--tolerance", type=float, default=5.0, help="error limit in %% (default 5)")
    ap.add_argument("--limit-stat", choices=("median", "p95", "max"), default="p95",
                    help="bin statistic held under the tolerance for the speed limit (default p95)")
    ap.add_argument("--bin-width", type=float, default=0.25, help="speed bin width, rad/s (default 0.25)")
    ap.add_argument("--model", help="compute the split with this model (name, YAML or URDF path)")
    ap.add_argument("--root", help="with a URDF --model: the chain's root link")
    ap.add_argument("--tip", help="with a URDF --model: the chain's tip link")
    ap.add_argument("--payload-model", choices=PAYLOAD_MODELS, default="paper",
                    help="payload model of the computed split (default paper: eq. 18)")
    ap.add_argument("--payload", type=parse_payload, metavar="KG[,X,Y,Z[,IXX,IXY,IXZ,IYY,IYZ,IZZ]]",
                    help="the payload of the states analysis (default: the recorded payload topic, else none)")
    ap.add_argument("--joint-states-topic", action="append", metavar="TOPIC",
                    help="JointState topic(s) of the states analysis (default: every one but the node's outputs)")
    ap.add_argument("--qdd-method", choices=acceleration.METHODS, default="central",
                    help="q̈ of the states analysis (default central: non-causal, second order)")
    ap.add_argument("--qdd-window", type=int, help="samples of the savgol fit (odd, >= 5; default 11)")
    ap.add_argument("--max-gap", type=float, default=0.5,
                    help="a longer gap (s) between states restarts the q̈ estimate (default 0.5)")
    ap.add_argument("--rrd", metavar="FILE", help="also save the recorded split as a Rerun .rrd")
    ap.add_argument("--parquet", metavar="DIR", help="also write every sample (per joint) as Parquet, "
                    "DIR/bag=<name>/part-*.parquet; DIR may be s3://... or gs://... (with --force: the "
                    "partitions of these bags replaced)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--workers", type=int, metavar="N",
                    help="run on a local Dask cluster of N worker processes (default: this process, no Dask)")
    ap.add_argument("--scheduler", metavar="ADDRESS",
                    help="run on the Dask cluster of this scheduler (e.g. tcp://10.0.0.5:8786)")
    ap.add_argument("--task-bytes", type=int, default=fleet.TARGET_BYTES, metavar="BYTES",
                    help="split an MCAP bag larger than this into ranges of whole chunks of about this "
                         "size (default 64 MiB; small values are for tests)")
    return ap


def check_args(ap, args) -> None:
    """Argument errors argparse cannot see (exit 2 with the message)."""
    if not args.tolerance > 0 or not args.bin_width > 0:
        ap.error("--tolerance and --bin-width must be > 0")
    if not args.max_gap > 0:
        ap.error("--max-gap must be > 0")
    try:
        acceleration.window_of(args.qdd_method, args.qdd_window)
    except ValueError as exc:
        ap.error(f"--qdd-window: {exc}")
    needs_model = [f"--{k.replace('_', '-')}" for k in ("root", "tip", "payload", "joint_states_topic")
                   if getattr(args, k)]
    if needs_model and not args.model:
        ap.error(f"{', '.join(needs_model)} need --model")
    if (args.root or args.tip) and not str(args.model).lower().endswith((".urdf", ".xml")):
        ap.error("--root/--tip choose a chain in a URDF; --model is not a .urdf file")
    if args.workers is not None and args.workers < 1:
        ap.error(f"--workers must be >= 1, got {args.workers}")
    if args.workers is not None and args.scheduler:
        ap.error("--workers starts a local cluster, --scheduler uses an existing one: give one of them")
    if args.rrd and (args.workers is not None or args.scheduler):
        ap.error("--rrd writes the recording from this process: it cannot be used with --workers or "
                 "--scheduler (run without them)")
    if not args.task_bytes > 0:
        ap.error(f"--task-bytes must be > 0, got {args.task_bytes}")


def load_given_model(args):
    """The --model (with --root/--tip); raises LedynError/OSError."""
    return fleet.cached_model(args.model, args.root, args.tip)


# ----------------------------------------------------------------------------------------------
# Output
# ----------------------------------------------------------------------------------------------

@dataclass
class Output:
    """Everything the run prints and writes, gathered over the bags."""
    fmt: str
    out: Path | None
    figures: bool
    written: list = field(default_factory=list)
    md: list = field(default_factory=list)
    csv_parts: list = field(default_factory=list)
    paper: list = field(default_factory=list)
    paper_re: list = field(default_factory=list)

    @property
    def tfmt(self) -> str:
        return "markdown" if self.fmt == "markdown" else "text"

    def write(self, name: str, text: str) -> None:
        if self.out is None:
            return
        path = self.out / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")
        self.written.append(path)

    def csv(self, label: str, text: str) -> None:
        if self.fmt == "csv":
            self.csv_parts.append(f"# {label}\n" + text)


def rerun_sink(args, k: int):
    """A factory of the RerunSink for bag number k (``--rrd``), or None."""
    if not args.rrd:
        return None
    rrd = Path(args.rrd)
    if len(args.refs) > 1:
        rrd = rrd.with_name(f"{rrd.stem}_{k}{rrd.suffix or '.rrd'}")

    def sink(names, rrd=rrd):
        from ..viz.rerun_sink import RerunSink      # optional, imported only when asked
        rrd.parent.mkdir(parents=True, exist_ok=True)
        return RerunSink(f"save:{rrd}", names)
    return sink


def bag_head(bag, rep, run) -> list[str]:
    """The heading lines of one bag from its ReadReport and RunResult."""
    head = [f"== {bag} ==", rep.summary(),
            f"model {run.model or '?'}, state source {run.state_source or '?'}, payload model "
            f"{run.payload_model or '?'}; {run.samples} samples"
            + (f", {run.incomplete} incomplete" if run.incomplete else "")
            + (f", {run.unmatched} without a recorded state" if run.unmatched else "")
            + (f"; loads seen {', '.join(f'{x:g}' for x in run.payloads_seen)} kg" if run.payloads_seen else "")]
    if run.payload_rejected:
        head.append("payload messages left out as the node leaves them out (the previous payload stays): "
                    + ", ".join(f"{k} {v}" for k, v in run.payload_rejected.items()))
    if run.max_recorded_error_diff:
        head.append(f"recorded coriolis_error vs. recomputed from the parts: max |diff| "
                    f"{run.max_recorded_error_diff:.3g} %")
    if run.sink_error:
        head.append(f"rerun: {run.sink_error}")
    return head


def binned_sections(args, o: Output, binned, n: int, what: str, stem: str, name: str, bag) -> list[str]:
    """The binned error table and its speed limits; CSVs and figures."""
    brow = binned.rows()
    lim = speed_limits(brow, n, args.tolerance, args.limit_stat)
    sections = [format_binned(brow, n, o.tfmt, f"Error (%) by speed, {what} ({name})"),
                format_limits(lim, o.tfmt, f"Largest speed with the {args.limit_stat} error under "
                                           f"{args.tolerance:g} %, {what} ({name})")]
    o.write(f"binned{stem}_{name}.csv", rows_csv(brow))
    o.write(f"limits{stem}_{name}.csv", rows_csv(lim))
    if o.out and o.figures:
        from .figures import plot_binned
        o.written.extend(plot_binned(brow, n, o.out / "figures", label=f"{name}{stem}", tolerance=args.tolerance))
    o.csv(f"binned{stem.replace('_', ' ')}: {bag}", rows_csv(brow))
    return sections


def recompute_sections(args, o: Output, run, n: int, name: str) -> list[str]:
    """The recomputed split's summary and table, from a RunResult."""
    recompute = run.recompute
    diffs = ", ".join(f"{k} {v.max():.3g}" for k, v in recompute.max_diff.items())
    sections = [f"Recomputed with model {args.model}, payload model {args.payload_model}: "
                f"{recompute.samples} samples ({recompute.skipped} without a full state); "
                f"max |recorded - recomputed| (N or N·m): {diffs}\n"]
    re_rows = run.paper_rows(recomputed=True)
    for r in re_rows:
        r["arm"] = args.model
    o.paper_re.extend(re_rows)
    if run.binned_re and run.binned_re.samples and not run.is_paper_run():
        brow = run.binned_re.rows()
        sections.append(format_binned(brow, n, o.tfmt, f"Error (%) by speed, recomputed with {args.model} ({name})"))
        o.write(f"binned_recomputed_{name}.csv", rows_csv(brow))
    return sections


def states_sections(args, o: Output, states, name: str, bag) -> list[str]:
    """The sections of the split computed from the joint states, from a StatesResult."""
    what = f"computed with {args.model} from the recorded joint states"
    sections = [f"Computed with model {args.model} from the recorded joint states: {states.summary()}"
                + (f"; loads seen {', '.join(f'{x:g}' for x in states.payloads_seen)} kg"
                   if states.payloads_seen else "") + "\n"]
    if not states.samples:
        return sections
    n = states.n
    sections += binned_sections(args, o, states.binned, n, what, "_states", name, bag)
    if states.effort.samples:
        rows = states.effort.rows()
        sections.append(format_effort(rows, n, o.tfmt, f"Measured effort minus the computed total, "
                                                       f"{args.model} ({name})"))
        o.write(f"effort_{name}.csv", rows_csv(rows))
        o.csv(f"effort: {bag}", rows_csv(rows))
    return sections


def analyse_all(args, o: Output) -> int:
    """Plan the tasks of every bag, run them (here or on Dask), print each bag's sections in bag
    order from its merged results; the number of bags that could not be read."""
    options = fleet.Options.from_args(args)
    errors: dict[int, str] = {}
    target = None if args.rrd else args.task_bytes      # --rrd: one task per bag, in this process
    tasks = fleet.plan(args.refs, target, options=options, errors=errors)
    bar = progress_bar(sum(t.owned_bytes for t in tasks), "bags", False if args.no_progress else None)

    def tick(done):
        if bar is not None:
            bar.update(done - bar.n)
    try:
        if args.rrd:
            results = (fleet.run_task(t, options, progress=tick, sink=rerun_sink(args, t.index)) for t in tasks)
        else:
            results = fleet.run_tasks(tasks, options, workers=args.workers, scheduler=args.scheduler,
                                      progress=tick)
        merged = fleet.merged(results)
    finally:
        if bar is not None:
            bar.close()
    failures = 0
    for k, ref in enumerate(args.refs):
        r = merged.get(k)
        if k in errors or r.error:
            print(f"ledyn_tables: {errors[k] if k in errors else r.error}", file=sys.stderr)
            failures += 1
            continue
        o.written.extend(Path(p) for p in r.written)
        failures += not bag_sections(args, o, ref, r.report, r.run, r.states)
    return failures


def bag_sections(args, o: Output, bag, rep, run, states) -> bool:
    """Print/collect the sections of one bag from its results (ReadReport, RunResult, StatesResult
    or None: one run's, or the merge of a fleet run's parts); False when nothing could be read."""
    if rep.messages == 0:
        print(f"ledyn_tables: {rep.summary()}: nothing could be read", file=sys.stderr)
        return False
    if not rep.complete or rep.bad_chunks:
        print(f"ledyn_tables: warning: {rep.summary()}", file=sys.stderr)
    name = bag_name(bag)
    head = bag_head(bag, rep, run)
    sections = []
    n = run.n or 0
    if run.samples == 0:
        sections.append("no samples: the bag has no inertial/coriolis/gravity outputs to analyse"
                        + ("" if args.model else " (--model M computes them from its joint states)") + "\n")
    o.paper.extend(run.paper_rows())
    if run.binned and not run.is_paper_run():
        sections += binned_sections(args, o, run.binned, n, "recorded split", "", name, bag)
    if run.recompute is not None and run.samples:
        sections += recompute_sections(args, o, run, n, name)
    if states is not None and (states.accepted or states.rejected or not run.samples):
        sections += states_sections(args, o, states, name, bag)
    o.md.append("\n\n".join(["### " + head[0].strip("= "), "\n\n".join(head[1:]), *sections]))
    if o.fmt != "csv":
        print("\n".join(head) + "\n\n" + "\n".join(sections))
    return True


def paper_sections(args, o: Output) -> None:
    """Tables 2-4 over all bags (recorded, and recomputed with --model)."""
    for rows, label, stem in ((o.paper, "recorded", "paper_tables"),
                              (o.paper_re, f"recomputed with {args.model}", "paper_tables_recomputed")):
        if not rows:
            continue
        n = max((int(k[1:]) for r in rows for k in r if k.startswith("E") and k[1:].isdigit()), default=6)
        lim = paper_limits(rows, n, args.tolerance)
        if o.fmt == "csv":
            o.csv(stem, paper.rows_to_csv(rows))
        else:
            print(f"== Tables 2-4 from the bags ({label}) ==\n" + paper_table(rows, o.tfmt) + "\n"
                  + format_limits(lim, o.tfmt, f"Largest operating speed with the error under "
                                               f"{args.tolerance:g} % ({label})"))
        o.md.append(f"### Tables 2-4 from the bags ({label})\n\n" + paper_table(rows, "markdown") + "\n"
                    + format_limits(lim, "markdown", "Largest operating speed under the tolerance"))
        o.write(f"{stem}.csv", paper.rows_to_csv(rows))
        o.write(f"{stem}_limits.csv", rows_csv(lim))
        if o.out and o.figures and stem == "paper_tables":
            known = [r for r in rows if r["arm"] in paper.ARMS and r.get("table") is not None]
            if known:
                o.written.extend(paper.plot_figures(known, o.out / "figures"))


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    check_args(ap, args)
    try:
        args.storage_options = parse_storage_options(args.storage_options)
    except ValueError as exc:
        ap.error(f"--storage-options {exc}")
    if args.model:
        try:
            load_given_model(args)       # refused here, once, before any bag; and cached for the tasks run here
        except (LedynError, OSError) as exc:
            print(f"ledyn_tables: --model {args.model}: {exc}", file=sys.stderr)
            return 2
    out = Path(args.out) if args.out else None
    if out is not None and not args.force and out.exists() and (not out.is_dir() or any(out.iterdir())):
        print(f"ledyn_tables: --out {out}: exists and is not an empty folder; nothing written "
              "(--force writes into it, replacing files of the same name)", file=sys.stderr)
        return 2
    if out is not None and not args.no_figures and not figures.available():
        print("ledyn_tables: --out writes PNG figures, which need matplotlib (the 'figures' extra): "
              "pip install 'ledyn_ros[figures]', or add --no-figures for the tables and CSVs alone",
              file=sys.stderr)
        return 2
    bag_errors: list[BagError] = []
    args.refs = expand_bags(args.bags, args.storage_options, errors=bag_errors)
    for exc in bag_errors:
        print(f"ledyn_tables: {exc}", file=sys.stderr)
    if args.parquet:
        from .parquet import ParquetError, prepare
        try:
            prepare(args.parquet, [ref.name for ref in args.refs], force=args.force,
                    storage_options=args.storage_options)
        except ParquetError as exc:
            print(f"ledyn_tables: {exc}", file=sys.stderr)
            return 2
    o = Output(args.format, out, not args.no_figures)
    try:
        failures = len(bag_errors) + analyse_all(args, o)
    except fleet.FleetError as exc:
        print(f"ledyn_tables: {exc}", file=sys.stderr)
        return 2
    paper_sections(args, o)
    if o.fmt == "csv":
        sys.stdout.write("\n".join(o.csv_parts))
    if o.md:
        o.write("tables.md", "\n\n".join(o.md) + "\n")
    for p in o.written:
        print(f"wrote {p}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
