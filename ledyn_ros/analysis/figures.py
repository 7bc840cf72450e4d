"""Speed-binned error figures in the style of the report's Figs 1-3 (matplotlib, Agg backend):
one PNG per load case, error (%) of neglecting Coriolis/centripetal forces against speed, one
line per joint (median solid, p95 dashed), log scale, the tolerance as a grey line."""
from __future__ import annotations

from pathlib import Path


def available() -> bool:
    """matplotlib importable (the ``figures`` extra); ``ledyn_tables --out`` checks it before any bag."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        return False
    return True


def save_figure(fig, path, dpi: int = 110) -> Path:
    """Lay out, write as PNG (the folder made if needed) and close a matplotlib figure."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    import matplotlib.pyplot as plt
    plt.close(fig)
    return path


def plot_binned(rows, n: int, outdir, label: str = "run", tolerance: float | None = 5.0,
                stem: str = "binned") -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    paths = []
    loads = sorted({r["load_kg"] for r in rows})
    for case, load in enumerate(loads, start=1):
        rr = sorted((r for r in rows if r["load_kg"] == load), key=lambda r: r["speed_lo"])
        if not rr:
            continue
        x = [0.5 * (r["speed_lo"] + r["speed_hi"]) for r in rr]
        fig, ax = plt.subplots(figsize=(6.5, 4.5))
        for j in range(1, n + 1):
            color = f"C{(j - 1) % 10}"
            ax.plot(x, [max(r[f"median{j}"], 1e-4) for r in rr], "-o", ms=3, color=color, label=f"E{j}")
            ax.plot(x, [max(r[f"p95_{j}"], 1e-4) for r in rr], "--", color=color, lw=0.8)
        if tolerance:
            ax.axhline(tolerance, color="0.5", lw=1.0, ls=":", label=f"{tolerance:g} %")
        ax.set_yscale("log")
        ax.set_xlabel("speed max_i |q̇_i| (rad/s)")
        ax.set_ylabel("error in joint force (%)")
        ax.set_title(f"{label}\nload {load:g} kg: median solid, p95 dashed", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(ncol=4, fontsize=8)
        safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in label)
        paths.append(save_figure(fig, outdir / f"{stem}_{safe}_load{load:g}kg.png"))
    return paths
