"""Two figures beside the report's Figs 1-3 (matplotlib, Agg backend), written by
``ledyn_paper_tables --figures DIR``:

- the COM sweep: how many of the 108 Stanford cells come within 10 % of the published value as
  link 6's centre of mass slides along joint 6's axis, with the file's reading (0.155 m) and the
  tool-length reading (0.418 m) marked: the match hangs on this one parameter;
- the column fit: every published column (points) against the best E(v) = 100·v²|c| / |d·v +
  c·v² + g| (line, ``column_fit``), one panel per table and joint, per arm; the rms of each fit in
  its panel.

Layout choices: one row per table (load), one column per joint; errors on a log axis, since they
span four decades (a linear axis would show only the largest).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import column_fit, paper, variants
from .figures import save_figure

SWEEP_DISTANCES = tuple(np.round(np.arange(0.05, 1.0001, 0.025), 3))
FILE_COM6_M, TOOL_COM6_M = 0.1554, 0.263 + 0.1554


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_com_sweep(outdir, distances=SWEEP_DISTANCES) -> Path:
    plt = _plt()
    counts = variants.com_sweep(distances)
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    ax.plot(distances, counts, "-o", ms=3, color="C0")
    for x, label in ((FILE_COM6_M, "config/stanford.yaml"), (TOOL_COM6_M, "tool length in d6")):
        ax.axvline(x, color="0.5", ls=":", lw=1.0)
        ax.annotate(label, (x, max(counts) * 0.95), rotation=90, fontsize=8, ha="right", va="top")
    ax.set_xlabel("distance of link 6's centre of mass from the wrist along joint 6's axis (m)")
    ax.set_ylabel("cells within 10 % (of 108)")
    ax.set_title("Stanford arm, Tables 2-4 (eq. 18 payload): the match hangs on link 6's COM", fontsize=10)
    ax.grid(True, alpha=0.3)
    return save_figure(fig, Path(outdir) / "fig_com_sweep.png")


def plot_column_fits(outdir, published=None) -> list[Path]:
    plt = _plt()
    rows = published if published is not None else paper.published_rows()
    fits = column_fit.fit_table_columns(rows)
    outdir = Path(outdir)
    vv = np.linspace(min(paper.OPERATING_V), max(paper.OPERATING_V), 200)
    paths = []
    for arm in paper.ARMS:
        fig, axes = plt.subplots(len(paper.LOADS_BY_TABLE), 6, figsize=(15, 7.5), squeeze=False)
        for row, (table, load) in enumerate(paper.LOADS_BY_TABLE.items()):
            col = sorted((r for r in rows if r["table"] == table and r["arm"] == arm), key=lambda r: r["v"])
            for j in range(1, 7):
                ax = axes[row][j - 1]
                fit = fits[(table, arm, j)]
                ax.plot([r["v"] for r in col], [r[f"E{j}"] for r in col], "o", mfc="none", color="C0")
                ax.plot(vv, fit.error(vv), "-", color="C1", lw=1.0)
                ax.set_yscale("log")
                ax.set_title(f"E{j}, {load:g} kg: rms {100 * fit.rms:.2g} %", fontsize=8)
                ax.tick_params(labelsize=7)
                ax.grid(True, which="both", alpha=0.3)
                if row == len(paper.LOADS_BY_TABLE) - 1:
                    unit = "m/s, m/s²" if arm == "stanford" and j == 3 else "rad/s, rad/s²"
                    ax.set_xlabel(f"v ({unit})", fontsize=7)
                if j == 1:
                    ax.set_ylabel("published error (%)", fontsize=7)
        fig.suptitle(f"{paper.ARM_TITLES[arm]}: published columns (o) and the best "
                     "E(v) = 100 v²|c| / |d v + c v² + g| (line)", fontsize=10)
        paths.append(save_figure(fig, outdir / f"fig_column_fit_{arm}.png", dpi=100))
    return paths
