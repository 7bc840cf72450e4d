"""``ledyn_tables BAG [BAG...]``: the report's error tables from recorded runs, without ROS.

For each bag (a rosbag2 folder or an .mcap file): the error of neglecting Coriolis/centripetal
forces per joint, computed from the recorded inertial/coriolis/gravity outputs,
- at the report's operating points (q_i = 0.4, q̇_i = q̈_i = v, loads 0/1/2 kg): Tables 2-4 in the
  report's layout beside the published values (bags of different arms are combined);
- for any other run: binned by speed (and load), median / p95 / max per bin;
- the largest speed with the error under ``--tolerance`` (default 5 %), per joint and load.
``--model M [--payload-model paper|rigid_body]`` also recomputes the split from the recorded
states with that model and shows it beside what was recorded.

Output: terminal text (or ``--format markdown|csv``); with ``--out DIR`` also tables.md, CSVs and
PNG figures; ``--rrd FILE`` a Rerun recording of the recorded split (needs rerun-sdk).
Exit status: 0 when every bag gave something, 1 when a bag could not be read at all (not an MCAP
bag, or no whole chunk in it), 2 on bad arguments. A truncated or damaged bag is read as far as
it can be, and the report says how much that was.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..dynamics import LedynError
from . import paper
from ..bags.reader import BagError, BagStream
from ..bags.topics import DECODED, topic_kind
from .bag_tables import (Recompute, RunAnalysis, format_binned, format_limits, paper_limits,
                         paper_table, rows_csv, speed_limits)

PROGRESS_MIN_BYTES = 8 * 2**20


def analyse_bag(path, bin_width=0.25, recompute: Recompute | None = None, sink=None,
                progress: bool | None = None) -> tuple[BagStream, RunAnalysis]:
    """One streaming pass over one bag. Raises BagError for a file that is not a bag."""
    bar = None

    def tick(pos):
        if bar is not None:
            bar.update(pos - bar.n)

    stream = BagStream(path, progress=tick)
    if progress is not False and stream.report.size_bytes >= PROGRESS_MIN_BYTES:
        from tqdm import tqdm
        bar = tqdm(total=stream.report.size_bytes, unit="B", unit_scale=True, desc=Path(path).name,
                   disable=None if progress is None else not progress, leave=False, file=sys.stderr)
    run = RunAnalysis(bin_width=bin_width, recompute=recompute, sink=sink)
    kinds: dict[str, str | None] = {}
    meta_seen = False
    try:
        for m in stream.messages():
            if not meta_seen and "ledyn_ros" in stream.metadata:
                run.set_metadata(stream.metadata["ledyn_ros"])
                meta_seen = True
            kind = kinds.get(m.topic, False)
            if kind is False:
                kind = kinds[m.topic] = (topic_kind(m.topic) if topic_kind(m.topic) in DECODED else None)
            if kind is None:
                continue
            try:
                msg = stream.decode(m)
            except Exception:  # noqa: BLE001 - an undecodable message is counted, not fatal
                run.rejected_names += 1
                continue
            run.feed(kind, msg)
        if "ledyn_ros" in stream.metadata:
            run.set_metadata(stream.metadata["ledyn_ros"])
        run.finish()
    finally:
        if bar is not None:
            bar.close()
    return stream, run


def _write(path: Path, text: str, written: list) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    written.append(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="ledyn_tables", description=__doc__.split("\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("\n", 2)[2])
    ap.add_argument("bags", nargs="+", metavar="BAG", help="rosbag2 MCAP folder or .mcap file")
    ap.add_argument("--format", choices=("text", "markdown", "csv"), default="text",
                    help="what is printed on the terminal")
    ap.add_argument("--out", metavar="DIR", help="also write tables.md, CSVs and PNG figures here")
    ap.add_argument("--no-figures", action="store_true", help="with --out: no PNGs")
    ap.add_argument("--force", action="store_true", help="with --out: write into a folder that is not empty "
                    "(files of the same name are replaced)")
    ap.add_argument("--tolerance", type=float, default=5.0, help="error limit in %% (default 5)")
    ap.add_argument("--limit-stat", choices=("median", "p95", "max"), default="p95",
                    help="bin statistic held under the tolerance for the speed limit (default p95)")
    ap.add_argument("--bin-width", type=float, default=0.25, help="speed bin width, rad/s (default 0.25)")
    ap.add_argument("--model", help="recompute the split with this model (name or path)")
    ap.add_argument("--payload-model", choices=("paper", "rigid_body"), default="paper",
                    help="payload model of the recomputation (default paper: eq. 18)")
    ap.add_argument("--rrd", metavar="FILE", help="also save the recorded split as a Rerun .rrd")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if not args.tolerance > 0 or not args.bin_width > 0:
        ap.error("--tolerance and --bin-width must be > 0")
    fmt = args.format
    tfmt = "markdown" if fmt == "markdown" else "text"
    out = Path(args.out) if args.out else None
    if out is not None and not args.force and out.exists() and (not out.is_dir() or any(out.iterdir())):
        print(f"ledyn_tables: --out {out}: exists and is not an empty folder; nothing written "
              "(--force writes into it, replacing files of the same name)", file=sys.stderr)
        return 2
    written: list[Path] = []
    md: list[str] = []
    all_paper, all_paper_re = [], []
    failures = 0
    csv_parts: list[str] = []

    for k, bag in enumerate(args.bags):
        recompute = None
        if args.model:
            try:
                recompute = Recompute(args.model, args.payload_model)
            except (LedynError, OSError) as exc:
                print(f"ledyn_tables: --model {args.model}: {exc}", file=sys.stderr)
                return 2
        sink = None
        if args.rrd:
            rrd = Path(args.rrd)
            if len(args.bags) > 1:
                rrd = rrd.with_name(f"{rrd.stem}_{k}{rrd.suffix or '.rrd'}")

            def sink(names, rrd=rrd):
                from ..viz.rerun_sink import RerunSink      # optional, imported only when asked
                rrd.parent.mkdir(parents=True, exist_ok=True)
                return RerunSink(f"save:{rrd}", names)
        try:
            stream, run = analyse_bag(bag, args.bin_width, recompute, sink,
                                      progress=False if args.no_progress else None)
        except BagError as exc:
            print(f"ledyn_tables: {exc}", file=sys.stderr)
            failures += 1
            continue
        except LedynError as exc:
            print(f"ledyn_tables: {bag}: {exc}", file=sys.stderr)
            failures += 1
            continue
        rep = stream.report
        if rep.messages == 0:
            print(f"ledyn_tables: {rep.summary()}: nothing could be read", file=sys.stderr)
            failures += 1
            continue
        if not rep.complete or rep.bad_chunks:
            print(f"ledyn_tables: warning: {rep.summary()}", file=sys.stderr)
        name = Path(bag).name
        head = [f"== {bag} ==", rep.summary(),
                f"model {run.model or '?'}, state source {run.state_source or '?'}, payload model "
                f"{run.payload_model or '?'}; {run.samples} samples"
                + (f", {run.incomplete} incomplete" if run.incomplete else "")
                + (f", {run.unmatched} without a recorded state" if run.unmatched else "")
                + (f"; loads seen {', '.join(f'{x:g}' for x in run.payloads_seen)} kg" if run.payloads_seen else "")]
        if run.max_recorded_error_diff:
            head.append(f"recorded coriolis_error vs. recomputed from the parts: max |diff| "
                        f"{run.max_recorded_error_diff:.3g} %")
        if run.sink_error:
            head.append(f"rerun: {run.sink_error}")
        sections = []
        n = run.n or 0
        if run.samples == 0:
            sections.append("no samples: the bag has no inertial/coriolis/gravity outputs to analyse\n")
        paper_rows = run.paper_rows()
        if paper_rows:
            all_paper.extend(paper_rows)
        if run.binned and not run.is_paper_run():
            brow = run.binned.rows()
            sections.append(format_binned(brow, n, tfmt, f"Error (%) by speed, recorded split ({name})"))
            lim = speed_limits(brow, n, args.tolerance, args.limit_stat)
            sections.append(format_limits(lim, tfmt, f"Largest speed with the {args.limit_stat} error "
                                                     f"under {args.tolerance:g} % ({name})"))
            if out:
                _write(out / f"binned_{name}.csv", rows_csv(brow), written)
                _write(out / f"limits_{name}.csv", rows_csv(lim), written)
                if not args.no_figures:
                    from .figures import plot_binned
                    written.extend(plot_binned(brow, n, out / "figures", label=name, tolerance=args.tolerance))
            if fmt == "csv":
                csv_parts.append(f"# binned: {bag}\n" + rows_csv(brow))
        if recompute is not None:
            diffs = ", ".join(f"{k} {v.max():.3g}" for k, v in recompute.max_diff.items())
            sections.append(f"Recomputed with model {args.model}, payload model {args.payload_model}: "
                            f"{recompute.samples} samples ({recompute.skipped} without a full state); "
                            f"max |recorded - recomputed| (N or N·m): {diffs}\n")
            re_rows = run.paper_rows(recomputed=True)
            if re_rows:
                for r in re_rows:
                    r["arm"] = args.model
                all_paper_re.extend(re_rows)
            if run.binned_re and run.binned_re.samples and not run.is_paper_run():
                brow = run.binned_re.rows()
                sections.append(format_binned(brow, n, tfmt, f"Error (%) by speed, recomputed with {args.model} ({name})"))
                if out:
                    _write(out / f"binned_recomputed_{name}.csv", rows_csv(brow), written)
        text = "\n".join(head) + "\n\n" + "\n".join(sections)
        md.append("\n\n".join(["### " + head[0].strip("= "), "\n\n".join(head[1:]), *sections]))
        if fmt != "csv":
            print(text)

    def paper_block(rows, label):
        n = max((int(k[1:]) for r in rows for k in r if k.startswith("E") and k[1:].isdigit()), default=6)
        txt = paper_table(rows, tfmt)
        lim = paper_limits(rows, n, args.tolerance)
        txt += "\n" + format_limits(lim, tfmt, f"Largest operating speed with the error under "
                                               f"{args.tolerance:g} % ({label})")
        return txt, lim

    for rows, label, stem in ((all_paper, "recorded", "paper_tables"),
                              (all_paper_re, f"recomputed with {args.model}", "paper_tables_recomputed")):
        if not rows:
            continue
        txt, lim = paper_block(rows, label)
        if fmt == "csv":
            csv_parts.append(f"# {stem}\n" + paper.rows_to_csv(rows))
        else:
            print(f"== Tables 2-4 from the bags ({label}) ==\n" + txt)
        md.append(f"### Tables 2-4 from the bags ({label})\n\n" + paper_table(rows, "markdown") + "\n"
                  + format_limits(lim, "markdown", "Largest operating speed under the tolerance"))
        if out:
            _write(out / f"{stem}.csv", paper.rows_to_csv(rows), written)
            _write(out / f"{stem}_limits.csv", rows_csv(lim), written)
            if not args.no_figures and stem == "paper_tables":
                known = [r for r in rows if r["arm"] in paper.ARMS and r.get("table") is not None]
                if known:
                    written.extend(paper.plot_figures(known, out / "figures"))
    if fmt == "csv":
        sys.stdout.write("\n".join(csv_parts))
    if out and md:
        _write(out / "tables.md", "\n\n".join(md) + "\n", written)
    for p in written:
        print(f"wrote {p}", file=sys.stderr)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
