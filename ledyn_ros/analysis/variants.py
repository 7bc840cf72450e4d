"""Readings of the literature parameters, side by side on the report's Tables 2-4.

The parameters reach us with errors (see the model files), and which reading one takes decides how
many published cells are matched. Each reading is data, in ``ledyn_ros/data/paper_variants.yaml``:
the arms it applies to, its source, the readings it builds on (``extends``) and an overlay on the
arm's model file (fields of named joints and of their links replaced) or another model file
(``model``). Nothing here changes the models the node uses; "default" is the model files as they are.

Every count is of the report's cells whose computed error |(f2 − f1)/f2|·100 (§4.2) lies within
10 % of the published one, under the report's payload model (eq. 18) unless told otherwise.
"""
from __future__ import annotations

import copy
import csv
import io
from dataclasses import dataclass, field
from importlib import resources

import numpy as np
import yaml

from ..dynamics import LedynError
from ..dynamics.loader import model_from_dict, read_model_yaml, resolve_model_path
from . import paper

VARIANTS_RESOURCE = "data/paper_variants.yaml"
SUMMARY_COLUMNS = ["variant", "arm", "cells_within_10pct", "cells_total", "median_ratio", "max_ratio"]
VARIANT_KEYS = {"name", "arms", "source", "extends", "overlay", "model"}


class VariantError(LedynError):
    """A variant that is not well formed (names the variant and the field)."""


@dataclass(frozen=True)
class Variant:
    name: str
    arms: tuple[str, ...]
    source: str
    extends: tuple[str, ...] = ()
    overlay: dict = field(default_factory=dict)
    model: str | None = None


def load_variants(text: str | None = None) -> dict[str, Variant]:
    """The variants, by name, in file order; ``text``: YAML to read instead of the shipped file."""
    if text is None:
        text = resources.files("ledyn_ros").joinpath(VARIANTS_RESOURCE).read_text()
    data = yaml.safe_load(text)
    if not isinstance(data, dict) or not isinstance(data.get("variants"), list):
        raise VariantError("the variants file must hold a list under 'variants'")
    out: dict[str, Variant] = {}
    for i, v in enumerate(data["variants"]):
        label = v.get("name", f"#{i + 1}") if isinstance(v, dict) else f"#{i + 1}"

        def fail(fld, msg, _label=label):
            raise VariantError(f"variant {_label!r}, {fld}: {msg}")

        if not isinstance(v, dict):
            fail("entry", "must be a mapping")
        unknown = set(v) - VARIANT_KEYS
        if unknown:
            fail(", ".join(sorted(unknown)), f"unknown field (allowed: {', '.join(sorted(VARIANT_KEYS))})")
        name = v.get("name")
        if not isinstance(name, str) or not name:
            fail("name", "must be a non-empty string")
        if name in out:
            fail("name", "defined twice")
        arms = v.get("arms")
        if not isinstance(arms, list) or not arms or not all(isinstance(a, str) for a in arms):
            fail("arms", "must be a non-empty list of model names")
        source = v.get("source")
        if not isinstance(source, str) or not source.strip():
            fail("source", "every variant says where its values come from")
        extends = v.get("extends", [])
        if not isinstance(extends, list):
            fail("extends", "must be a list of variant names")
        for e in extends:
            if e not in out:
                fail("extends", f"{e!r} is not a variant defined above this one")
            if not set(arms) <= set(out[e].arms):
                fail("extends", f"{e!r} is not for all of {arms}")
        overlay = v.get("overlay", {})
        if not isinstance(overlay, dict) or not all(isinstance(x, dict) for x in overlay.values()):
            fail("overlay", "must map joint names to the fields replaced")
        model = v.get("model")
        if model is not None and (not isinstance(model, str) or len(arms) != 1):
            fail("model", "must name one model file, for a variant of one arm")
        out[name] = Variant(name, tuple(arms), " ".join(source.split()), tuple(extends), overlay, model)
    if not out:
        raise VariantError("the variants file defines no variant")
    return out


def _model_data(name: str):
    """(path, the YAML structure) of a model file in config/, by name."""
    path = resolve_model_path(name)
    return path, read_model_yaml(path)


def _apply(data: dict, overlay: dict, variant: str) -> None:
    joints = {j.get("name"): j for j in data["joints"]}
    for jname, fields in overlay.items():
        if jname not in joints:
            raise VariantError(f"variant {variant!r}, overlay: no joint {jname!r} in the model "
                               f"(joints: {', '.join(map(str, joints))})")
        for key, value in fields.items():
            if key in ("link", "limits") and isinstance(value, dict):
                joints[jname].setdefault(key, {}).update(copy.deepcopy(value))
            else:
                joints[jname][key] = copy.deepcopy(value)


def variant_model(variants: dict[str, Variant], name: str, arm: str):
    """The model of ``arm`` under variant ``name``: its model file, then the overlays of what it
    extends (in order, recursively), then its own; validated as any model file is."""
    if name not in variants:
        raise VariantError(f"unknown variant {name!r}; known: {', '.join(variants)}")
    v = variants[name]
    if arm not in v.arms:
        raise VariantError(f"variant {name!r} is for {', '.join(v.arms)}, not {arm!r}")
    chain: list[Variant] = []

    def collect(x: Variant):
        for e in x.extends:
            collect(variants[e])
        chain.append(x)
    collect(v)
    path, data = _model_data(next((x.model for x in reversed(chain) if x.model), None) or arm)
    for x in chain:
        _apply(data, x.overlay, x.name)
    return model_from_dict(data, source=f"{path} (variant {name})")


def variant_models(name: str, variants: dict[str, Variant] | None = None) -> dict:
    """{arm: model} for every arm of variant ``name``."""
    variants = variants or load_variants()
    if name not in variants:
        raise VariantError(f"unknown variant {name!r}; known: {', '.join(variants)}")
    return {arm: variant_model(variants, name, arm) for arm in variants[name].arms}


def cell_ratios(computed_rows, published=None) -> np.ndarray:
    """computed / published for every cell that has both."""
    pub = {(r["table"], r["arm"], r["v"]): r for r in (published or paper.published_rows())}
    out = []
    for r in computed_rows:
        p = pub.get((r["table"], r["arm"], r["v"]))
        if p is not None:
            out += [r[f"E{i}"] / p[f"E{i}"] for i in range(1, 7)]
    return np.asarray(out)


def summary(variants: dict[str, Variant] | None = None, payload_model: str = "paper") -> list[dict]:
    """One row per (variant, arm): cells within 10 %, of how many, median and max computed/published."""
    variants = variants or load_variants()
    rows = []
    for v in variants.values():
        for arm, model in variant_models(v.name, variants).items():
            computed = paper.compute_rows(arms=[arm], payload_model=payload_model, models={arm: model})
            hit, total = paper.agreement(computed)[arm]
            ratio = cell_ratios(computed)
            rows.append({"variant": v.name, "arm": arm, "cells_within_10pct": hit, "cells_total": total,
                         "median_ratio": float(np.median(ratio)), "max_ratio": float(np.max(ratio))})
    return rows


def summary_csv(rows) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=SUMMARY_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (repr(r[k]) if isinstance(r[k], float) else r[k]) for k in SUMMARY_COLUMNS})
    return buf.getvalue()


def format_summary(rows, variants: dict[str, Variant] | None = None, fmt: str = "text") -> str:
    """The variants side by side (text for a terminal, or Markdown), each with its source."""
    variants = variants or load_variants()
    header = ["variant", "arm", "cells within 10 %", "median computed/published", "max computed/published"]
    body = [[r["variant"], paper.ARM_TITLES.get(r["arm"], r["arm"]),
             f"{r['cells_within_10pct']}/{r['cells_total']}", f"{r['median_ratio']:.3g}",
             f"{r['max_ratio']:.3g}"] for r in rows]
    out = []
    if fmt == "markdown":
        out.append("| " + " | ".join(header) + " |")
        out.append("|" + "---|" * len(header))
        out += ["| " + " | ".join(b) + " |" for b in body]
        out.append("")
        out += [f"- `{v.name}`: {v.source}" for v in variants.values()]
    else:
        widths = [max(len(h), *(len(b[k]) for b in body)) for k, h in enumerate(header)]
        out.append("  ".join(h.ljust(w) for h, w in zip(header, widths)))
        out += ["  ".join(c.ljust(w) for c, w in zip(b, widths)) for b in body]
        out.append("")
        out += [f"{v.name}: {v.source}" for v in variants.values()]
    return "\n".join(out) + "\n"


def com_sweep(distances, arm: str = "stanford", payload_model: str = "paper") -> list[int]:
    """Cells within 10 % with link 6's COM at each distance (m) from the wrist along joint 6's axis
    (d6 = 0, everything else as in the model file)."""
    counts = []
    for z in distances:
        path, data = _model_data(arm)
        last = data["joints"][-1]
        com = [float(c) for c in last["link"]["com"][:2]] + [float(z)]
        _apply(data, {last["name"]: {"d": 0.0, "link": {"com": com}}}, f"link 6 COM at {z:g} m")
        model = model_from_dict(data, source=f"{path} (link 6 COM at {z:g} m)")
        computed = paper.compute_rows(arms=[arm], payload_model=payload_model, models={arm: model})
        counts.append(paper.agreement(computed)[arm][0])
    return counts
