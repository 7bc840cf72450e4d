"""The report's experiment (Zomaya & Morris 1988, §4.2 and §5): the error of neglecting the
Coriolis/centripetal forces, its Tables 2-4 and Figs 1-3, and Table 1's execution times.

    Error_i = |(f2_i − f1_i) / f2_i| × 100 %                                     (§4.2)

with f2 the joint forces of eq. (2) and f1 the same without the Coriolis/centripetal term, at the
report's operating points: every q_i = 0.4 (rad, or m for the Stanford arm's prismatic joint 3),
q̇_i = q̈_i = v for v = 0.5 … 3.0, and loads of 0, 1 and 2 kg (Tables 2, 3, 4), as
``ledyn_ros.dynamics.report_points`` defines them (imported here under the same names).
"""
from __future__ import annotations

import csv
import io
import time
from importlib import resources
from pathlib import Path

import numpy as np

from ..dynamics import load_model, split_torques
from ..dynamics.lagrange_euler import P_i, P_ij, P_ijk, delta_matrices
from ..dynamics.metric import coriolis_error_pct
from ..dynamics.report_points import (ARM_TITLES, ARMS, LOADS_BY_TABLE, OPERATING_V, Q_OP,  # noqa: F401
                                      operating_state)
from .figures import save_figure

COLUMNS = ["table", "load_kg", "arm", "v"] + [f"E{i}" for i in range(1, 7)]
TABLE1_PUBLISHED_S = {"I": 0.208, "II": 0.147}     # report Table 1, SUN workstation, FORTRAN


def published_rows() -> list[dict]:
    """The report's Tables 2-4 as published (package data, with attribution in the file)."""
    text = resources.files("ledyn_ros").joinpath("data/paper_tables.csv").read_text()
    lines = [ln for ln in text.splitlines() if ln and not ln.startswith("#")]
    rows = []
    for r in csv.DictReader(lines):
        rows.append({"table": int(r["table"]), "load_kg": float(r["load_kg"]), "arm": r["arm"],
                     "v": float(r["v"]), **{f"E{i}": float(r[f"E{i}"]) for i in range(1, 7)}})
    return rows


def compute_rows(arms=ARMS, payload_model: str = "paper", method: str = "ne", models=None) -> list[dict]:
    """Tables 2-4 computed: one row per (table, arm, v), the same columns as ``published_rows``.

    payload_model "paper" is the report's eq. 18; "rigid_body" puts the load as a point mass at the
    hand origin (the report's "cube ... with its centre of mass at the origin of the hand").
    """
    rows = []
    for table, load in LOADS_BY_TABLE.items():
        for arm in arms:
            base = (models or {}).get(arm) or load_model(arm)
            model = base.carrying(payload_model, load)
            states = [operating_state(model, v) for v in OPERATING_V]
            q, qd, qdd = (np.stack(x) for x in zip(*states))
            err = coriolis_error_pct(split_torques(model, q, qd, qdd, method=method))
            for v, e in zip(OPERATING_V, err):
                rows.append({"table": table, "load_kg": load, "arm": arm, "v": v,
                             **{f"E{i + 1}": float(e[i]) for i in range(model.n)}})
    return rows


def rows_to_csv(rows) -> str:
    """CSV with the columns of paper_tables.csv: table,load_kg,arm,v,E1..E6."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    for r in rows:
        # full precision (shortest round-trip text): the CSV is compared with other computations
        w.writerow({k: (repr(float(r[k])) if isinstance(r[k], float) else r[k]) for k in COLUMNS})
    return buf.getvalue()


def _index(rows):
    return {(r["table"], r["arm"], r["v"]): r for r in rows}


def agreement(computed_rows, published=None, rel_tol: float = 0.10) -> dict:
    """How many published cells the computed ones match within ``rel_tol``, per arm."""
    pub = _index(published if published is not None else published_rows())
    out = {}
    for r in computed_rows:
        p = pub.get((r["table"], r["arm"], r["v"]))
        if p is None:
            continue
        hit, tot = out.get(r["arm"], (0, 0))
        for i in range(1, 7):
            c, ref = r[f"E{i}"], p[f"E{i}"]
            hit += int(abs(c - ref) <= rel_tol * abs(ref))
            tot += 1
        out[r["arm"]] = (hit, tot)
    return out


def _fmt(x: float) -> str:
    if not np.isfinite(x):
        return "inf"
    return f"{x:.3g}" if abs(x) < 1000 else f"{x:.0f}"


def format_comparison(computed_rows, fmt: str = "text", published=None) -> str:
    """Tables 2-4 in the report's layout (v down, Stanford E1-E6 then PUMA E1-E6 across), each cell
    "computed (published)"; fmt "text" (aligned, for a terminal) or "markdown"."""
    pub = _index(published if published is not None else published_rows())
    comp = _index(computed_rows)
    arms = [a for a in ARMS if any(r["arm"] == a for r in computed_rows)]
    out = []
    for table, load in LOADS_BY_TABLE.items():
        if not any(r["table"] == table for r in computed_rows):
            continue
        header = ["v"] + [f"{ARM_TITLES.get(a, a)} E{i}" for a in arms for i in range(1, 7)]
        body = []
        for v in OPERATING_V:
            row = [f"{v:g}"]
            for a in arms:
                c, p = comp.get((table, a, v)), pub.get((table, a, v))
                for i in range(1, 7):
                    cs = _fmt(c[f"E{i}"]) if c else "-"
                    ps = _fmt(p[f"E{i}"]) if p else "-"
                    row.append(f"{cs} ({ps})")
            body.append(row)
        title = (f"Table {table}. Load = {load:g} kg. Error (%) of neglecting Coriolis/centripetal forces, "
                 f"computed (published); q_i = {Q_OP}, q̇_i = q̈_i = v")
        if fmt == "markdown":
            out.append(f"**{title}**\n")
            out.append("| " + " | ".join(header) + " |")
            out.append("|" + "---|" * len(header))
            out += ["| " + " | ".join(r) + " |" for r in body]
            out.append("")
        else:
            widths = [max(len(h), *(len(r[k]) for r in body)) for k, h in enumerate(header)]
            out.append(title)
            out.append("  ".join(h.rjust(w) for h, w in zip(header, widths)))
            out += ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in body]
            out.append("")
    agree = agreement(computed_rows, published)
    summary = ", ".join(f"{ARM_TITLES.get(a, a)} {h}/{t}" for a, (h, t) in agree.items())
    out.append(f"Cells within 10 % of the published value: {summary}.")
    return "\n".join(out) + "\n"


def plot_figures(computed_rows, outdir, published=None, stem: str = "fig") -> list[Path]:
    """Figs 1-3 of the report: per load case, error (%) against speed, (a) Stanford (b) PUMA 560;
    computed as solid lines, published as open markers. Returns the PNG paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pub = published if published is not None else published_rows()
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    paths = []
    arms = [a for a in ARMS if any(r["arm"] == a for r in computed_rows)]
    for case, (table, load) in enumerate(LOADS_BY_TABLE.items(), start=1):
        rows_t = [r for r in computed_rows if r["table"] == table]
        if not rows_t:
            continue
        fig, axes = plt.subplots(1, len(arms), figsize=(6.0 * len(arms), 4.5), squeeze=False)
        for ax, arm, letter in zip(axes[0], arms, "ab"):
            c = sorted((r for r in rows_t if r["arm"] == arm), key=lambda r: r["v"])
            p = sorted((r for r in pub if r["table"] == table and r["arm"] == arm), key=lambda r: r["v"])
            for i in range(1, 7):
                color = f"C{i - 1}"
                ax.plot([r["v"] for r in c], [max(r[f"E{i}"], 1e-3) for r in c], "-", color=color,
                        label=f"E{i}")
                if p:
                    ax.plot([r["v"] for r in p], [r[f"E{i}"] for r in p], "o", mfc="none", color=color)
            ax.set_yscale("log")
            unit = "rad/s, rad/s²; joint 3 m/s, m/s²" if arm == "stanford" else "rad/s, rad/s²"
            ax.set_xlabel(f"joint velocity and acceleration v ({unit})")
            ax.set_ylabel("error in joint force (%)")
            ax.set_title(f"({letter}) {ARM_TITLES.get(arm, arm)}, load {load:g} kg")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(ncol=3, fontsize=8, title="lines: computed, o: published", title_fontsize=8)
        fig.suptitle(f"Fig. {case}. Case {case}: error of neglecting Coriolis/centripetal forces")
        paths.append(save_figure(fig, outdir / f"{stem}{case}_case{case}.png"))
    return paths


def table1_timing(model=None, repeats: int = 2000, rng=None) -> dict:
    """Table 1's analogue: seconds per evaluation of the Lagrange-Euler terms for one state.

    case I:  everything, including the configuration-dependent terms H_l and ^lΔ_i (eq. 8);
    case II: H_l and ^lΔ_i taken as given (Hollerbach's argument, report §5.1): P_ij, P_ijk, P_i
             and eq. (2) only.
    Also the compiled Newton-Euler split for the same state, as a modern reference.
    """
    model = model or load_model("stanford")
    rng = rng or np.random.default_rng(0)
    q, qd, qdd = rng.uniform(-1, 1, size=(3, model.n))
    terms = delta_matrices(model, q)

    def forces(t):
        D, C, G = P_ij(model, t), P_ijk(model, t), P_i(model, t)
        return D @ qdd + np.einsum("ijk,j,k->i", C, qd, qd) + G

    def case_i():
        return forces(delta_matrices(model, q))

    def case_ii():
        return forces(terms)

    def ne():
        return split_torques(model, q, qd, qdd)

    out = {}
    for name, fn in (("I", case_i), ("II", case_ii), ("NE", ne)):
        fn()
        best = np.inf
        for _ in range(5):                       # best of 5 blocks: robust on a shared machine
            t0 = time.perf_counter()
            for _ in range(max(1, repeats // 5)):
                fn()
            best = min(best, (time.perf_counter() - t0) / max(1, repeats // 5))
        out[name] = best
    return out
