"""``ledyn_paper_tables``: the report's Tables 1-4 and Figs 1-3 from the dynamics core directly, and
the readings of the literature parameters side by side (``--variants``, ``--variant NAME``)."""
from __future__ import annotations

import argparse
import sys

from ..dynamics import LedynError
from . import paper, paper_figures, variants


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="ledyn_paper_tables", description=(
        "Zomaya & Morris (1988) Tables 2-4: error of neglecting Coriolis/centripetal forces at the "
        "report's operating points, computed (published). Table 1: LE evaluation times."))
    ap.add_argument("--csv", action="store_true",
                    help="print the computed values only, as CSV with the columns of paper_tables.csv")
    ap.add_argument("--markdown", action="store_true", help="Markdown tables instead of terminal text")
    ap.add_argument("--figures", metavar="DIR", help="write Figs 1-3 as PNG into DIR")
    ap.add_argument("--payload-model", choices=("paper", "rigid_body"), default="paper",
                    help="paper: the report's eq. 18 (default); rigid_body: point mass at the hand origin")
    ap.add_argument("--method", choices=("ne", "le"), default="ne",
                    help="ne: compiled Newton-Euler; le: the report's Lagrange-Euler terms")
    ap.add_argument("--arms", default=",".join(paper.ARMS), help="comma-separated models (default: both)")
    ap.add_argument("--timing", action="store_true", help="also measure Table 1's analogue")
    ap.add_argument("--variants", action="store_true",
                    help="the readings of the parameters side by side: cells within 10 %% per variant "
                         "(with --csv: variant,arm,cells_within_10pct,cells_total,median_ratio,max_ratio)")
    ap.add_argument("--variant", metavar="NAME",
                    help="Tables 2-4 (and --csv, --figures) under one reading (see --variants)")
    args = ap.parse_args(argv)
    try:
        if args.variants:
            table = variants.summary(payload_model=args.payload_model)
            sys.stdout.write(variants.summary_csv(table) if args.csv else
                             variants.format_summary(table, fmt="markdown" if args.markdown else "text"))
            return 0
        arms = [a for a in args.arms.split(",") if a]
        models = None
        if args.variant:
            models = variants.variant_models(args.variant)
            arms = list(models)
        rows = paper.compute_rows(arms=arms, payload_model=args.payload_model, method=args.method,
                                  models=models)
    except LedynError as exc:
        print(f"ledyn_paper_tables: {exc}", file=sys.stderr)
        return 2
    if args.csv:
        sys.stdout.write(paper.rows_to_csv(rows))
        return 0
    sys.stdout.write(paper.format_comparison(rows, fmt="markdown" if args.markdown else "text"))
    if args.figures:
        figures = paper.plot_figures(rows, args.figures)
        figures += [paper_figures.plot_com_sweep(args.figures), *paper_figures.plot_column_fits(args.figures)]
        for p in figures:
            print(f"figure: {p}")
    if args.timing:
        t = paper.table1_timing()
        pub = paper.TABLE1_PUBLISHED_S
        print("\nTable 1. CPU time per evaluation, Stanford arm, one state (report: SUN workstation, FORTRAN)")
        print(f"  I  (all terms, incl. H and Δ):   {t['I'] * 1e6:9.1f} µs   (report {pub['I']} s)")
        print(f"  II (H and Δ given):              {t['II'] * 1e6:9.1f} µs   (report {pub['II']} s)")
        print(f"  II / I:                          {t['II'] / t['I']:9.2f}      (report {pub['II'] / pub['I']:.2f})")
        print(f"  compiled Newton-Euler split:     {t['NE'] * 1e6:9.1f} µs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
