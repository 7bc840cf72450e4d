"""Load robot models: YAML files in ``config/`` (DH parameters), by name or by path.

A YAML model file::

    name: puma560
    dh_convention: modified          # standard (Paul 1981) | modified (Craig 1986)
    gravity: [0.0, 0.0, -9.81]       # base frame, m/s²
    joints:                          # base to hand
      - name: joint_1
        type: revolute               # revolute | prismatic
        a: 0.0                       # modified DH: a_{i-1}, alpha_{i-1}, d_i, theta_i
        alpha: 0.0
        d: 0.0
        theta: 0.0                   # offset of the joint variable (theta, or d if prismatic)
        limits: {lower: -2.8, upper: 2.8, velocity: 4.0, effort: 100.0}   # optional
        link:
          name: link_1
          mass: 0.0                  # kg
          com: [0.0, 0.0, 0.0]       # m, link frame
          inertia: [0.175, 0.175, 0.35]   # kg·m² about the COM: [Ixx, Iyy, Izz] or
                                          # [Ixx, Iyy, Izz, Ixy, Ixz, Iyz] or a 3x3 matrix
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import yaml

from .errors import ModelError
from .model import JOINT_TYPES, Joint, Link, RobotModel, check_inertial
from .transforms import dh_split

TOP_KEYS = {"name", "description", "dh_convention", "gravity", "joints"}
TOP_REQUIRED = {"name", "dh_convention", "joints"}
JOINT_KEYS = {"name", "type", "a", "alpha", "d", "theta", "limits", "link"}
JOINT_REQUIRED = {"name", "type", "a", "alpha", "d", "theta", "link"}
LINK_KEYS = {"name", "mass", "com", "inertia"}
LIMIT_KEYS = {"lower", "upper", "velocity", "effort"}


def model_search_path() -> list[Path]:
    """Where a model given by name is looked for, in order.

    ``$LEDYN_MODEL_PATH`` (os.pathsep-separated), the source tree's ``config/``, and the installed
    ``share/ledyn_ros/config`` of the prefix this package lives in (colcon or pip).
    """
    paths = [Path(p) for p in os.environ.get("LEDYN_MODEL_PATH", "").split(os.pathsep) if p]
    here = Path(__file__).resolve()
    paths.append(here.parents[2] / "config")                       # source checkout
    for prefix in (here.parents[5] if len(here.parents) > 5 else None,  # <prefix>/lib/pythonX/site-packages
                   Path(os.sys.prefix)):
        if prefix is not None:
            paths.append(prefix / "share" / "ledyn_ros" / "config")
    return paths


def available_models() -> list[str]:
    names = set()
    for d in model_search_path():
        if d.is_dir():
            # node parameter files (``node: ros__parameters:``) live in config/ too; they are no models
            names.update(p.stem for p in d.glob("*.yaml") if "ros__parameters" not in p.read_text())
    return sorted(names)


def resolve_model_path(name_or_path: str | os.PathLike) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml", ".urdf", ".xml") or p.exists():
        if not p.exists():
            raise ModelError(f"no such model file: {p}", source=str(p))
        return p
    for d in model_search_path():
        cand = d / f"{name_or_path}.yaml"
        if cand.is_file():
            return cand
    raise ModelError(f"unknown model '{name_or_path}'; available: {', '.join(available_models()) or 'none'}",
                     source=str(name_or_path))


BOM = "\ufeff"


def urdf_text(source) -> bytes | None:
    """The document of ``source`` if it is URDF text -- a string or bytes whose first character
    after blanks and a byte-order mark is '<' -- as UTF-8 bytes from that '<' on; else None (a
    name or a path)."""
    if isinstance(source, bytes):
        source = source.decode("utf-8", errors="replace")
    if not isinstance(source, str):
        return None
    text = source.lstrip().lstrip(BOM).lstrip()
    return text.encode("utf-8") if text.startswith("<") else None


def load_model(name_or_path, **urdf_options) -> RobotModel:
    """Load a model by name (``"puma560"``), from a YAML or URDF path, or from a URDF string.

    URDF options (``root``, ``tip``) are passed to :func:`ledyn_ros.dynamics.urdf_model.model_from_urdf`.
    """
    if isinstance(name_or_path, bytes) or urdf_text(name_or_path) is not None:
        from .urdf_model import model_from_urdf
        return model_from_urdf(name_or_path, **urdf_options)
    path = resolve_model_path(name_or_path)
    if path.suffix in (".urdf", ".xml"):
        from .urdf_model import model_from_urdf
        return model_from_urdf(path, **urdf_options)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ModelError(f"not valid YAML: {exc}", source=str(path)) from None
    return model_from_dict(data, source=str(path))


def _number(value, fail, fld) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        fail(fld, f"must be a number, got {value!r}")
    v = float(value)
    if not np.isfinite(v):
        fail(fld, f"must be finite, got {v}")
    return v


def _keys(d, allowed, required, fail, what):
    if not isinstance(d, dict):
        fail(what, f"must be a mapping, got {type(d).__name__}")
    unknown = sorted(set(d) - allowed)
    if unknown:
        fail(unknown[0], f"unknown key in {what} (allowed: {', '.join(sorted(allowed))})")
    missing = sorted(required - set(d))
    if missing:
        fail(missing[0], f"missing key in {what}")


def _inertia_matrix(value, fail) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        fail("inertia", f"must be numbers, got {value!r}")
    if a.shape == (3,):
        return np.diag(a)
    if a.shape == (6,):
        ixx, iyy, izz, ixy, ixz, iyz = a
        return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    if a.shape == (3, 3):
        return a
    fail("inertia", f"must have 3, 6 or 3x3 entries, got shape {a.shape}")


def model_from_dict(data, source: str = "<dict>") -> RobotModel:
    """Build and validate a model from the YAML structure described in the module docstring."""
    def top_fail(fld, msg):
        raise ModelError(msg, source=source, field=fld)

    _keys(data, TOP_KEYS, TOP_REQUIRED, top_fail, "model")
    convention = data["dh_convention"]
    if convention not in ("standard", "modified"):
        top_fail("dh_convention", f"must be 'standard' or 'modified', got {convention!r}")
    g = data.get("gravity", [0.0, 0.0, -9.81])
    if not isinstance(g, (list, tuple)) or len(g) != 3:
        top_fail("gravity", f"must be a list of 3 numbers, got {g!r}")
    gravity = np.array([_number(v, top_fail, "gravity") for v in g])
    if not isinstance(data["joints"], list) or not data["joints"]:
        top_fail("joints", "must be a non-empty list")

    joints, links = [], []
    for idx, jd in enumerate(data["joints"]):
        label = jd.get("name", f"#{idx + 1}") if isinstance(jd, dict) else f"#{idx + 1}"

        def fail(fld, msg, _label=label):
            raise ModelError(msg, source=source, link=str(_label), field=fld)

        _keys(jd, JOINT_KEYS, JOINT_REQUIRED, fail, "joint")
        if jd["type"] not in JOINT_TYPES:
            fail("type", f"unknown joint type {jd['type']!r} (expected one of {', '.join(JOINT_TYPES)})")
        a, alpha, d, theta = (_number(jd[k], fail, k) for k in ("a", "alpha", "d", "theta"))
        limits = jd.get("limits") or {}
        _keys(limits, LIMIT_KEYS, set(), fail, "limits")
        lim = {k: _number(v, fail, f"limits.{k}") for k, v in limits.items()}
        pre, post, offset = dh_split(convention, jd["type"] == "prismatic", a, alpha, d, theta)

        ld = jd["link"]
        lname = str(ld.get("name", f"link of {label}")) if isinstance(ld, dict) else f"link of {label}"

        def lfail(fld, msg, _l=lname):
            raise ModelError(msg, source=source, link=_l, field=fld)

        _keys(ld, LINK_KEYS, LINK_KEYS, lfail, "link")

        com = ld["com"]
        if not isinstance(com, (list, tuple)) or len(com) != 3:
            lfail("com", f"must be a list of 3 numbers, got {com!r}")
        com = [_number(v, lfail, "com") for v in com]
        mass = _number(ld["mass"], lfail, "mass")
        inertia = _inertia_matrix(ld["inertia"], lfail)
        m, c, I = check_inertial(mass, com, inertia, lfail)
        joints.append(Joint(str(jd["name"]), jd["type"], _ro(pre), _ro([0.0, 0.0, 1.0]), offset, _ro(post),
                            **lim))
        links.append(Link(lname, m, _ro(c), _ro(I)))
    try:
        return RobotModel(str(data["name"]), tuple(joints), tuple(links), _ro(gravity), source=source,
                          convention=convention)
    except ModelError:
        raise
    except ValueError as exc:  # pragma: no cover - defensive
        raise ModelError(str(exc), source=source) from None


def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a
