"""``ledyn_identify``: identify the arm's inertial and friction parameters from its own bags.

    ledyn_identify BAG... --model MODEL [--root-link R] [--tip-link T] [--joint-names ...] \\
        --out OUT.urdf [--json REPORT.json] [--validate BAG...]
    ledyn_identify BAG... --model MODEL --payload [--payload-frame FRAME] --json REPORT.json \\
        [--inertia-yaml PAYLOAD.yaml]

BAG: a bag, a folder of bags, a glob or a URL, as ``ledyn_tables`` takes them (rosbag2 MCAP or
SQLite3, ROS 1, the node's recordings; s3:// and gs:// with ``--storage-options``). The bags must
hold ``sensor_msgs/JointState`` with position and effort of the model's joints (``--topic``,
default /joint_states; names matched, extra joints ignored; ``--joint-names`` gives the bag's
names of the model's joints where they differ).

The model: a URDF (links without ``<inertial>`` are fine: only the kinematics are needed) or a DH
model (name or YAML). It is identified as the node loads it (``--root-link``/``--tip-link``).
Steps: base parameters (``base.py``), streamed normal equations (``data.py``), weighted least
squares and the physically consistent SDP (``estimate.py``). ``--out`` gets the description with
identified inertials and ``<dynamics damping friction>`` (a URDF; with ``--friction ... offset
armature`` also ``ledyn:offset`` and ``ledyn:armature``, which the core reads), or a DH model YAML
(``--out X.yaml`` with a DH model). The report (text on stdout, ``--json``) gives the base
parameter count, the condition number, per-joint RMSE and relative error of the identified and
the nominal model on the data and on ``--validate`` bags, and warns about poor excitation.

``--payload``: the model is taken as known (its inertials and friction, e.g. identified first)
and only what the hand carries is estimated — mass, COM and inertia, physically consistent, in
``--payload-frame`` (default: the tip frame; any frame fixed to the last moving link), as the node
takes payloads; ``--inertia-yaml`` writes it as a ``geometry_msgs/InertiaStamped`` message.

Nothing is written unless everything succeeded (each file written to a temporary name beside it,
then renamed). Exit 0 on success, 2 on bad input or unidentifiable data (the message says what).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from ..bags.locations import expand_bags, parse_storage_options
from ..bags.reader import BagError
from ..dynamics.errors import LedynError
from .data import IdentifyError, Job, Settings, accumulate, check_data

FRICTION = ("viscous", "coulomb")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="ledyn_identify", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bags", nargs="+", metavar="BAG", help="bags with the arm's joint states and efforts")
    ap.add_argument("--model", required=True, help="URDF path, or a DH model name or YAML")
    ap.add_argument("--root-link", help="URDF: the chain's root link (as the node's root_link)")
    ap.add_argument("--tip-link", help="URDF: the chain's tip link (as the node's tip_link)")
    ap.add_argument("--joint-names", nargs="+", metavar="NAME",
                    help="the bag's names of the model's joints, in model order (default: the model's)")
    ap.add_argument("--out", help="the identified description to write (.urdf; .yaml for a DH model)")
    ap.add_argument("--json", help="write the report as JSON here")
    ap.add_argument("--validate", nargs="+", metavar="BAG", default=[], help="held-out bags to evaluate on")
    ap.add_argument("--payload", action="store_true", help="estimate the payload only (the model is known)")
    ap.add_argument("--payload-frame", help="with --payload: the frame to give it in (default: the tip)")
    ap.add_argument("--inertia-yaml", help="with --payload: write a geometry_msgs/InertiaStamped YAML here")
    ap.add_argument("--topic", default="/joint_states", help="the JointState topic (default /joint_states)")
    ap.add_argument("--rate", type=float, default=100.0, help="samples kept per second (default 100)")
    ap.add_argument("--window", type=int, default=31, help="samples of the zero-phase fit (odd, default 31)")
    ap.add_argument("--reversal", type=float, default=0.02,
                    help="|q̇| below which a joint's row is left out (Coulomb friction; default 0.02)")
    ap.add_argument("--friction", nargs="*", default=list(FRICTION),
                    choices=("viscous", "coulomb", "offset", "armature"),
                    help="friction columns per joint (default: viscous coulomb)")
    ap.add_argument("--no-consistent", action="store_true", help="skip the physical-consistency SDP")
    ap.add_argument("--workers", type=int, metavar="N", help="run on a local Dask cluster of N workers")
    ap.add_argument("--scheduler", metavar="ADDRESS", help="run on this Dask scheduler")
    ap.add_argument("--task-bytes", type=int, default=None, metavar="BYTES",
                    help="split MCAP bags into tasks of about this many bytes (default with Dask: 64 MiB)")
    ap.add_argument("--storage-options", action="append", default=[], metavar="KEY=VALUE")
    return ap


def _atomic_write(path: str, text: str) -> None:
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", dir=str(p.parent) if str(p.parent) else ".")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _refs(items, options):
    errors: list = []
    refs = expand_bags(items, options, errors=errors)
    if errors:
        raise IdentifyError("; ".join(str(e) for e in errors))
    return refs


def rmse_table(arrays, pi, bp):
    """Per joint (RMSE, RMS of the measured torque, rows) of parameters π on some sums."""
    from .estimate import base_normal, sse
    G, b, c, rows = arrays
    Gb, bb = base_normal(G, b, bp)
    e = sse(bp.of(pi), Gb, bb, c)
    r = np.maximum(rows, 1)
    return np.sqrt(e / r), np.sqrt(c / r), rows


def _fmt_joint_table(names, cols, heads) -> str:
    w = max(len(n) for n in names + ["joint"])
    lines = ["  " + "joint".ljust(w) + "".join(h.rjust(14) for h in heads)]
    for k, nm in enumerate(names):
        lines.append("  " + nm.ljust(w) + "".join(f"{c[k]:14.5g}" for c in cols))
    return "\n".join(lines)


def _finite(x):
    x = float(x)
    return x if math.isfinite(x) else None


def run(args) -> int:
    from .base import base_parameters
    from .estimate import estimate
    from .model_io import identified_urdf, identified_yaml, load_for_identification
    from .regressor import Regressor, body_of_params, params_of_body, transform_params

    if not args.payload and not args.out:
        raise IdentifyError("give --out OUT.urdf (or --payload with --json)")
    if args.payload and not args.json:
        raise IdentifyError("--payload needs --json REPORT.json")
    if (args.payload_frame or args.inertia_yaml) and not args.payload:
        raise IdentifyError("--payload-frame and --inertia-yaml go with --payload")
    options = parse_storage_options(args.storage_options)
    model, loaded = load_for_identification(args.model, args.root_link, args.tip_link)
    if args.out and loaded.kind == "dh" and not args.out.endswith((".yaml", ".yml", ".urdf")):
        raise IdentifyError(f"--out {args.out}: a DH model is written as .yaml (or .urdf)")
    if args.joint_names is not None and len(args.joint_names) != model.n:
        raise IdentifyError(f"--joint-names gives {len(args.joint_names)} names, the model has {model.n} "
                            f"joints: {model.joint_names}")
    if args.payload_frame is not None:
        model.frame_pose(args.payload_frame)          # refuses an unknown frame, listing the accepted
    friction = tuple(args.friction)
    reg = Regressor(model, friction=friction)
    bp = base_parameters(reg)
    settings = Settings(topic=args.topic, rate=args.rate, window=args.window, reversal=args.reversal)
    job = Job(str(args.model), args.root_link, args.tip_link, friction, settings,
              tuple(args.joint_names) if args.joint_names else None)
    names = list(args.joint_names or model.joint_names)
    t0 = time.perf_counter()
    train_refs = _refs(args.bags, options)
    sums = accumulate(train_refs, reg, job, workers=args.workers, scheduler=args.scheduler,
                      target_bytes=args.task_bytes)
    check_data(sums, names, args.bags, args.topic)
    arrays = sums.arrays()
    read_s = time.perf_counter() - t0
    nominal = reg.nominal()
    report = {"model": str(args.model), "joints": model.joint_names, "bags": [str(r) for r in train_refs],
              "base_parameters": bp.rank_inertial, "base_parameters_with_friction": bp.rank,
              "standard_parameters": reg.p, "samples": sums.samples, "messages": sums.messages,
              "skipped": sums.skipped, "near_reversal": dict(zip(model.joint_names, sums.near_reversal)),
              "seconds_reading": read_s}
    if args.payload:
        return _payload(args, model, reg, bp, arrays, nominal, report)
    fit = estimate(arrays, reg, bp, nominal, loaded.has_nominal(), consistent=not args.no_consistent)
    pi = fit.pi
    # the outputs, built before anything is written
    bodies = [pi[10 * k:10 * k + 10] for k in range(reg.bodies)]
    per_joint = {kind: [float(pi[reg.friction_column(k, kind)]) for k in range(model.n)] for kind in friction}
    fv, fc = per_joint.get("viscous"), per_joint.get("coulomb")
    off, ia = per_joint.get("offset"), per_joint.get("armature")
    note = (f"inertials and joint friction identified by ledyn_identify from {len(train_refs)} bag(s), "
            f"{sums.samples} samples; base parameters {bp.rank_inertial}, condition number {fit.condition_number:.4g}.")
    out_text = None
    if args.out:
        if loaded.kind == "urdf":
            out_text = identified_urdf(loaded, bodies, fv, fc, note=note, offset=off, armature=ia)
        elif args.out.endswith((".yaml", ".yml")):
            out_text = identified_yaml(loaded, [reg.to_link_frame(k, bodies[k]) for k in range(reg.bodies)])
        else:
            import dataclasses
            from ..dynamics.model import Link
            from ..dynamics.urdf_export import to_urdf
            links, joints = [], []
            for k, (j, l) in enumerate(zip(model.joints, model.links)):
                m, c, I = body_of_params(reg.to_link_frame(k, bodies[k]))
                links.append(Link(l.name, m, c, I))
                joints.append(dataclasses.replace(j, damping=max(0.0, fv[k]) if fv else 0.0,
                                                  friction=max(0.0, fc[k]) if fc else 0.0,
                                                  torque_offset=off[k] if off else 0.0,
                                                  armature=max(0.0, ia[k]) if ia else 0.0))
            out_text = to_urdf(dataclasses.replace(model, links=tuple(links), joints=tuple(joints), bare_links=None))
        _check_loads(out_text, args, loaded)
    train_id = rmse_table(arrays, pi, bp)
    train_nom = rmse_table(arrays, nominal, bp)
    report.update({
        "condition_number": _finite(fit.condition_number),
        "condition_number_scaled": _finite(fit.condition_scaled),
        "rmse": dict(zip(model.joint_names, map(float, train_id[0]))),
        "relative_error": dict(zip(model.joint_names, map(float, train_id[0] / np.maximum(train_id[1], 1e-300)))),
        "rmse_nominal": dict(zip(model.joint_names, map(float, train_nom[0]))),
        "relative_error_nominal": dict(zip(model.joint_names,
                                           map(float, train_nom[0] / np.maximum(train_nom[1], 1e-300)))),
        "rms_torque": dict(zip(model.joint_names, map(float, train_id[1]))),
        "noise_std": dict(zip(model.joint_names, map(float, fit.sigma))),
        "loss_unconstrained": fit.loss_unconstrained, "loss_constrained": fit.loss_constrained,
        "loss_ratio": fit.loss_ratio, "rmse_ratio": math.sqrt(fit.loss_ratio),
        "physically_consistent": not args.no_consistent, "sdp_seconds": fit.sdp_seconds,
        "sdp_status": fit.sdp_status,
        "base": [{"name": f"beta_{k + 1}", "value": float(fit.beta[k]), "std": float(fit.beta_std[k]),
                  "terms": [[cf, nm] for cf, nm in bp.combination(k)]} for k in range(bp.rank)],
        "friction": {nm: {kind: float(pi[reg.friction_column(k, kind)]) for kind in friction}
                     for k, nm in enumerate(model.joint_names)},
        "bodies": {},
        "warnings": list(fit.warnings),
    })
    for k, link in enumerate(model.links):
        m, c, I = body_of_params(reg.to_link_frame(k, bodies[k]))
        report["bodies"][link.name] = {"mass": m, "com": c.tolist(), "inertia": I.tolist(),
                                       "nominal": bool(loaded.has_nominal()[k])}
    in_bodies = [ln for links in loaded.body_links() for ln in links if ln in set(loaded.missing)]
    if in_bodies:
        report["warnings"].append(f"links without <inertial> in the description (no nominal values to stay "
                                  f"near where the data say nothing): {', '.join(in_bodies)}")
    if args.validate:
        vrefs = _refs(args.validate, options)
        vs = accumulate(vrefs, reg, job, workers=args.workers, scheduler=args.scheduler, target_bytes=args.task_bytes)
        check_data(vs, names, args.validate, args.topic)
        va = vs.arrays()
        v_id, v_nom = rmse_table(va, pi, bp), rmse_table(va, nominal, bp)
        report["validation"] = {
            "bags": [str(r) for r in vrefs], "samples": vs.samples,
            "rmse": dict(zip(model.joint_names, map(float, v_id[0]))),
            "relative_error": dict(zip(model.joint_names, map(float, v_id[0] / np.maximum(v_id[1], 1e-300)))),
            "rmse_nominal": dict(zip(model.joint_names, map(float, v_nom[0]))),
            "relative_error_nominal": dict(zip(model.joint_names,
                                               map(float, v_nom[0] / np.maximum(v_nom[1], 1e-300)))),
        }
    report["seconds_total"] = time.perf_counter() - t0
    text = _text_report(report, bp, fit, model)
    if args.out:
        _atomic_write(args.out, out_text)
    if args.json:
        _atomic_write(args.json, json.dumps(report, indent=2, allow_nan=False) + "\n")
    print(text)
    if args.out:
        print(f"wrote {args.out}")
    return 0


def _check_loads(text, args, loaded) -> None:
    """The identified description must load as the node loads it, with no tolerance."""
    try:
        _loads(text, args, loaded)
    except LedynError as exc:
        hint = (" (the unconstrained estimate need not be a physical body: drop --no-consistent)"
                if args.no_consistent else "")
        raise IdentifyError(f"the identified description does not load: {exc}{hint}; nothing written") from None


def _loads(text, args, loaded) -> None:
    from ..dynamics import load_model
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if loaded.kind == "urdf" or text.lstrip().startswith("<"):
            load_model(text, root=args.root_link if loaded.kind == "urdf" else None,
                       tip=args.tip_link if loaded.kind == "urdf" else None)
        else:
            import yaml
            from ..dynamics import model_from_dict
            model_from_dict(yaml.safe_load(text), source=str(args.out))


def _text_report(r, bp, fit, model) -> str:
    names = model.joint_names
    lines = [f"ledyn_identify: {r['model']}, {len(names)} joints, {r['samples']} samples from "
             f"{len(r['bags'])} bag(s) ({r['messages']} joint states)"]
    if r["skipped"]:
        lines.append(f"  skipped: {r['skipped']}")
    lines.append(f"base parameters: {bp.rank_inertial} inertial (+{bp.rank - bp.rank_inertial} friction) of "
                 f"{r['standard_parameters']} standard; condition number {fit.condition_number:.4g} "
                 f"(scaled {fit.condition_scaled:.4g})")
    lines.append(f"physically consistent fit: RMSE {r['rmse_ratio']:.4f}x the unconstrained one "
                 f"(SDP {r['sdp_seconds']:.2f} s, {r['sdp_status']})")
    heads = ["RMSE N·m", "rel. error", "nominal RMSE", "nominal rel.", "noise std"]
    cols = [[r["rmse"][n] for n in names], [r["relative_error"][n] for n in names],
            [r["rmse_nominal"][n] for n in names], [r["relative_error_nominal"][n] for n in names],
            [r["noise_std"][n] for n in names]]
    lines.append("training data:")
    lines.append(_fmt_joint_table(names, cols, heads))
    if "validation" in r:
        v = r["validation"]
        lines.append(f"validation ({v['samples']} samples):")
        lines.append(_fmt_joint_table(names, [[v["rmse"][n] for n in names], [v["relative_error"][n] for n in names],
                                              [v["rmse_nominal"][n] for n in names],
                                              [v["relative_error_nominal"][n] for n in names]], heads[:4]))
    lines.append("friction (viscous N·m·s/rad, Coulomb N·m" + (", offset N·m" if "offset" in r["friction"][names[0]]
                                                               else "")
                 + (", armature kg·m²" if "armature" in r["friction"][names[0]] else "") + "):")
    for n in names:
        f = r["friction"][n]
        lines.append(f"  {n}: " + ", ".join(f"{k} {v:.4g}" for k, v in f.items()))
    for w in r["warnings"]:
        lines.append(f"WARNING: {w}")
    return "\n".join(lines)


def _payload(args, model, reg, bp, arrays, nominal, report) -> int:
    """The payload on a known model: least squares of the residual τ − Y π_model on the payload
    body's ten columns and the friction columns (changes of the model's friction), then the payload
    made physical (its pseudo-inertia PSD: the same LMI), given in the frame asked for."""
    import cvxpy as cp
    from .estimate import EPS_J, _JMAP
    from .regressor import body_of_params, transform_params
    G, b, c, rows = arrays
    G, b = G.sum(axis=0), b.sum(axis=0)
    k, T = model.frame_pose(args.payload_frame)
    cols = list(range(10 * k, 10 * k + 10)) + list(range(reg.n_inertial, reg.p))
    Gs = G[np.ix_(cols, cols)]
    rhs = b[cols] - G[cols] @ nominal
    lam = np.linalg.eigvalsh(Gs / np.outer(np.sqrt(np.diag(Gs)), np.sqrt(np.diag(Gs))))
    if lam[0] < 1e-10 * lam[-1]:
        raise IdentifyError("the motion does not identify the payload: its ten parameters (and the joint friction) "
                            "are not all excited; move the wrist joints over more of their range")
    x = cp.Variable(len(cols))
    L = np.linalg.cholesky(Gs)
    sol = np.linalg.solve(Gs, rhs)
    X = cp.Variable((4, 4), PSD=True)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(L.T @ (x - sol))),
                      [cp.vec(X, order="F") == _JMAP @ x[:10] - 0.0 * np.eye(4).ravel()])
    prob.solve(solver="CLARABEL")
    if x.value is None:
        raise IdentifyError(f"the payload's consistency SDP failed: {prob.status}")
    dpi = np.asarray(x.value)[:10]
    in_link = reg.to_link_frame(k, dpi)
    Tinv = np.linalg.inv(T)
    in_frame = transform_params(in_link, Tinv)
    m, com, I = body_of_params(in_frame)
    frame = args.payload_frame or model.payload_frames[0]
    # the residual r = τ − Y π_model: Σr² = Στ² − 2 π_mᵀ b + π_mᵀ G π_m; after the fit Σr² − rhsᵀ sol
    res0 = float(np.sum(c)) - 2.0 * nominal @ b + nominal @ G @ nominal
    s2 = max(res0 - float(sol @ rhs), 0.0) / max(int(np.sum(rows)) - len(cols), 1)
    cov = np.linalg.inv(Gs) * s2
    report["payload"] = {"mass": float(m), "com": [float(v) for v in com], "inertia": np.asarray(I).tolist(),
                         "frame": frame, "mass_std": float(np.sqrt(max(cov[0, 0], 0.0))),
                         "unconstrained_mass": float(sol[0])}
    report["condition_number"] = float(np.sqrt(np.linalg.eigvalsh(Gs)[-1] / np.linalg.eigvalsh(Gs)[0]))
    report["rmse"] = {}
    yaml_text = None
    if args.inertia_yaml:
        import yaml
        msg = {"header": {"frame_id": str(frame)},
               "inertia": {"m": float(m), "com": {"x": float(com[0]), "y": float(com[1]), "z": float(com[2])},
                           "ixx": float(I[0, 0]), "ixy": float(I[0, 1]), "ixz": float(I[0, 2]),
                           "iyy": float(I[1, 1]), "iyz": float(I[1, 2]), "izz": float(I[2, 2])}}
        yaml_text = yaml.safe_dump(msg, sort_keys=False, default_flow_style=None)
    _atomic_write(args.json, json.dumps(report, indent=2, allow_nan=False) + "\n")
    if yaml_text is not None:
        _atomic_write(args.inertia_yaml, yaml_text)
    print(f"payload in '{frame}': mass {m:.5g} kg (± {report['payload']['mass_std']:.2g}), "
          f"COM [{com[0]:.4g}, {com[1]:.4g}, {com[2]:.4g}] m")
    print(f"wrote {args.json}" + (f" and {args.inertia_yaml}" if args.inertia_yaml else ""))
    return 0


def main(argv=None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    try:
        return run(args)
    except (IdentifyError, LedynError, BagError) as exc:
        print(f"ledyn_identify: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"ledyn_identify: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
