"""The offline tables as text, markdown and CSV: one look for every table the analyses print."""
from __future__ import annotations

import csv
import io

import numpy as np

def cell(x) -> str:
    """A number as a table shows it: 3 significant digits (whole above 1000), '-' for None."""
    if x is None:
        return "-"
    if isinstance(x, float):
        if not np.isfinite(x):
            return "inf"
        return f"{x:.3g}" if abs(x) < 1000 else f"{x:.0f}"
    return str(x)


def heading(title: str, fmt: str) -> str:
    """A table's title line as ``fmt`` shows it (markdown: bold, then a blank line); "" for none."""
    if not title:
        return ""
    return f"**{title}**\n\n" if fmt == "markdown" else f"{title}\n"


def text_table(header, body, fmt: str) -> str:
    """Rows of cells as aligned text (``fmt`` \"text\") or a markdown table."""
    if fmt == "markdown":
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        lines += ["| " + " | ".join(r) + " |" for r in body]
        return "\n".join(lines) + "\n"
    widths = [max(len(h), *(len(r[k]) for r in body)) if body else len(h) for k, h in enumerate(header)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(header, widths))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in body]
    return "\n".join(lines) + "\n"


def rows_csv(rows, columns=None) -> str:
    """Rows (dicts) as CSV, floats by ``repr`` (exact), None as empty."""
    if not rows:
        return ""
    cols = columns or list(rows[0].keys())
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else (repr(r[k]) if isinstance(r[k], float) else r[k]))
                    for k in cols})
    return buf.getvalue()
