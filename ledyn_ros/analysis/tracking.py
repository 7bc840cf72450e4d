"""Tracking error of the closed-loop experiment: metrics, tables (text, Markdown, CSV) and a figure.

Pure numpy/matplotlib, no ROS. A *run* is the sim arm following one reference (model, payload,
speed scale) with one feed-forward (``terms``: "all" = inertial + Coriolis + gravity, or
"no_coriolis" = inertial + gravity, the report's f1); its samples are q_ref − q per joint (rad, or m
for prismatic joints), taken after the trajectory's fade-in and before its fade-out.
"""
from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

TERMS = ("all", "no_coriolis")
TERM_LABEL = {"all": "full feed-forward", "no_coriolis": "no Coriolis/centripetal"}


@dataclass
class TrackingRun:
    model: str
    payload_kg: float
    speed_scale: float
    terms: str                       # "all" | "no_coriolis"
    joint_names: list
    errors: np.ndarray               # (N, n) q_ref - q
    peak_velocity: float = float("nan")   # largest |q̇_ref| of the trajectory, rad/s (or m/s)
    extra: dict = field(default_factory=dict)

    @property
    def rms(self) -> np.ndarray:
        return rms_error(self.errors)

    @property
    def max(self) -> np.ndarray:
        return max_error(self.errors)


def _samples(errors) -> np.ndarray:
    e = np.asarray(errors, dtype=float)
    if e.ndim != 2 or e.shape[0] == 0:
        raise ValueError(f"errors must be a non-empty (N, n) array, got shape {e.shape}")
    if not np.all(np.isfinite(e)):
        raise ValueError("errors contain NaN or inf")
    return e


def rms_error(errors) -> np.ndarray:
    """Per joint sqrt(mean(e²))."""
    e = _samples(errors)
    return np.sqrt(np.mean(e * e, axis=0))


def max_error(errors) -> np.ndarray:
    """Per joint max |e|."""
    return np.abs(_samples(errors)).max(axis=0)


def rows(runs) -> list[dict]:
    """One row per run and joint: model, payload_kg, speed_scale, peak_velocity, terms, joint, rms, max, samples."""
    out = []
    for r in runs:
        rms, mx = r.rms, r.max
        for j, name in enumerate(r.joint_names):
            out.append(dict(model=r.model, payload_kg=float(r.payload_kg), speed_scale=float(r.speed_scale),
                            peak_velocity=float(r.peak_velocity), terms=r.terms, joint=name,
                            rms=float(rms[j]), max=float(mx[j]), samples=int(r.errors.shape[0])))
    return out


def _key(r):
    return (r.model, float(r.payload_kg), float(r.speed_scale))


def paired(runs):
    """{(model, payload, speed): {terms: run}} for the operating points that have both feed-forwards."""
    table: dict = {}
    for r in runs:
        table.setdefault(_key(r), {})[r.terms] = r
    return {k: v for k, v in sorted(table.items()) if all(t in v for t in TERMS)}


def ratios(runs) -> list[dict]:
    """Per operating point and joint: RMS error without Coriolis / with the full feed-forward."""
    out = []
    for (model, payload, speed), pair in paired(runs).items():
        a, b = pair["all"], pair["no_coriolis"]
        for j, name in enumerate(a.joint_names):
            ra, rb = a.rms[j], b.rms[j]
            out.append(dict(model=model, payload_kg=payload, speed_scale=speed, joint=name,
                            rms_all=float(ra), rms_no_coriolis=float(rb),
                            ratio=float(rb / ra) if ra > 0 else float("inf")))
    return out


def _fmt(x: float) -> str:
    return f"{x:.3g}" if np.isfinite(x) else str(x)


def table_markdown(runs) -> str:
    """Markdown: one line per operating point and feed-forward, RMS / max per joint, and the RMS ratio."""
    runs = list(runs)
    if not runs:
        return "(no runs)\n"
    names = runs[0].joint_names
    head = ["model", "payload kg", "speed scale", "peak vel", "feed-forward"] + \
           [f"{n} RMS / max" for n in names]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    order = sorted(runs, key=lambda r: (_key(r), TERMS.index(r.terms) if r.terms in TERMS else 9))
    for r in order:
        cells = [r.model, _fmt(r.payload_kg), _fmt(r.speed_scale), _fmt(r.peak_velocity), TERM_LABEL.get(r.terms, r.terms)]
        cells += [f"{_fmt(a)} / {_fmt(b)}" for a, b in zip(r.rms, r.max)]
        lines.append("| " + " | ".join(cells) + " |")
    rat = ratios(runs)
    if rat:
        lines += ["", "RMS error without Coriolis / RMS error with the full feed-forward:", ""]
        head = ["model", "payload kg", "speed scale"] + list(names)
        lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for (model, payload, speed), _ in paired(runs).items():
            vals = [x["ratio"] for x in rat if (x["model"], x["payload_kg"], x["speed_scale"]) == (model, payload, speed)]
            lines.append("| " + " | ".join([model, _fmt(payload), _fmt(speed)] + [f"{v:.1f}" for v in vals]) + " |")
    return "\n".join(lines) + "\n"


def table_text(runs) -> str:
    """Plain text: per operating point, the RMS error per joint of both feed-forwards and the ratio."""
    runs = list(runs)
    if not runs:
        return "(no runs)\n"
    names = runs[0].joint_names
    w = max(10, max(len(n) for n in names) + 1)
    out = [f"{'payload':>8} {'speed':>6} {'peak v':>7} {'feed-forward':<24}" + "".join(f"{n:>{w}}" for n in names),
           f"{'kg':>8} {'scale':>6} {'rad/s':>7} {'(RMS tracking error)':<24}"]
    for (model, payload, speed), pair in paired(runs).items():
        for t in TERMS:
            r = pair[t]
            out.append(f"{payload:8.2f} {speed:6.2f} {r.peak_velocity:7.2f} {TERM_LABEL[t]:<24}"
                       + "".join(f"{v:>{w}.3e}" for v in r.rms))
        ra, rb = pair["all"].rms, pair["no_coriolis"].rms
        out.append(f"{'':8} {'':6} {'':7} {'ratio':<24}"
                   + "".join(f"{(b / a if a > 0 else float('inf')):>{w}.1f}" for a, b in zip(ra, rb)))
    return "\n".join(out) + "\n"


def table_csv(runs) -> str:
    buf = io.StringIO()
    data = rows(runs)
    fields = ["model", "payload_kg", "speed_scale", "peak_velocity", "terms", "joint", "rms", "max", "samples"]
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for row in data:
        w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
    return buf.getvalue()


def read_csv(path) -> list[dict]:
    with open(path, newline="") as fh:
        out = []
        for row in csv.DictReader(fh):
            for k in ("payload_kg", "speed_scale", "peak_velocity", "rms", "max"):
                row[k] = float(row[k])
            row["samples"] = int(row["samples"])
            out.append(row)
        return out


def figure(runs, path) -> Path:
    """PNG: per payload, RMS tracking error per joint vs speed scale, full (solid) vs no Coriolis (dashed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = list(runs)
    pairs = paired(runs)
    if not pairs:
        raise ValueError("no operating point has both feed-forwards")
    names = runs[0].joint_names
    payloads = sorted({k[1] for k in pairs})
    model = runs[0].model
    fig, axes = plt.subplots(1, len(payloads), figsize=(4.2 * len(payloads), 3.8), sharey=True, squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, payload in zip(axes[0], payloads):
        keys = sorted(k for k in pairs if k[1] == payload)
        speeds = [k[2] for k in keys]
        for j, name in enumerate(names):
            c = colors[j % len(colors)]
            ax.plot(speeds, [pairs[k]["all"].rms[j] for k in keys], "-o", color=c, ms=3, label=f"{name}")
            ax.plot(speeds, [pairs[k]["no_coriolis"].rms[j] for k in keys], "--s", color=c, ms=3)
        ax.set_yscale("log")
        ax.set_xlabel("speed scale")
        ax.set_title(f"{model}, payload {payload:g} kg")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("RMS tracking error (rad or m)")
    axes[0][-1].legend(fontsize=7, title="solid: full, dashed: no Coriolis", title_fontsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_outputs(runs, out_dir, stem: str = "closed_loop") -> dict:
    """Write <stem>.txt, .md, .csv and .png into ``out_dir``; returns their paths by kind."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs = list(runs)
    paths = {"text": out / f"{stem}.txt", "markdown": out / f"{stem}.md", "csv": out / f"{stem}.csv"}
    paths["text"].write_text(table_text(runs))
    paths["markdown"].write_text(table_markdown(runs))
    paths["csv"].write_text(table_csv(runs))
    paths["figure"] = figure(runs, out / f"{stem}.png")
    return paths
