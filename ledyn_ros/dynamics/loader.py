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

A model file is read as hostile input: a regular file of at most ``MAX_FILE_BYTES``, UTF-8, YAML
without aliases (no alias bombs), nested at most ``MAX_DEPTH`` deep, no key twice in a mapping;
names are strings, limits ordered (lower <= upper) and velocity and effort limits not negative.
Anything else is a ModelError naming the file, the link and the field, with values shown short.
"""
from __future__ import annotations

import os
import reprlib
import stat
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
MAX_FILE_BYTES = 4 * 1024 * 1024      # a model file is a few kB
MAX_DEPTH = 32                        # a model nests five levels deep

_SHORT = reprlib.Repr()
_SHORT.maxstring = _SHORT.maxother = 60
_SHORT.maxlist = _SHORT.maxdict = _SHORT.maxtuple = 6


def short(value) -> str:
    """``repr(value)``, cut short: a hostile file's value never makes a huge message."""
    return _SHORT.repr(value)


class _ModelYamlLoader(yaml.SafeLoader):
    """yaml's safe loader without aliases, without deep nesting, without duplicate keys."""

    def compose_node(self, parent, index):
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise yaml.composer.ComposerError(None, None, f"alias *{event.anchor}: aliases are not accepted "
                                              "in a model file", event.start_mark)
        self._depth = getattr(self, "_depth", 0) + 1
        try:
            if self._depth > MAX_DEPTH:
                raise yaml.composer.ComposerError(None, None, f"nested more than {MAX_DEPTH} levels deep",
                                                  self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            try:
                dup = key in seen
            except TypeError:
                raise yaml.constructor.ConstructorError(None, None, f"a key that is no name: {short(key)}",
                                                        key_node.start_mark) from None
            if dup:
                raise yaml.constructor.ConstructorError(None, None, f"key {short(key)} appears twice",
                                                        key_node.start_mark)
            seen.add(key)
        return super().construct_mapping(node, deep)


def read_model_yaml(path: Path):
    """The YAML document of a model file, read as described in the module docstring."""
    try:
        st = os.stat(path)
        if not stat.S_ISREG(st.st_mode):
            raise ModelError("not a regular file", source=str(path))
        if st.st_size > MAX_FILE_BYTES:
            raise ModelError(f"{st.st_size} bytes is more than the {MAX_FILE_BYTES} a model file may have",
                             source=str(path))
        with open(path, "rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ModelError(f"cannot read: {exc.strerror or exc}", source=str(path)) from None
    if len(raw) > MAX_FILE_BYTES:
        raise ModelError(f"more than the {MAX_FILE_BYTES} bytes a model file may have", source=str(path))
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[:exc.start].count(b"\n") + 1
        raise ModelError(f"not UTF-8: byte 0x{raw[exc.start]:02x} at offset {exc.start} (line {line})",
                         source=str(path)) from None
    try:
        return yaml.load(text, Loader=_ModelYamlLoader)     # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise ModelError(f"not valid YAML: {short(str(exc)) if len(str(exc)) > 500 else exc}",
                         source=str(path)) from None
    except RecursionError:
        raise ModelError(f"nested too deep for the YAML parser (at most {MAX_DEPTH} levels)",
                         source=str(path)) from None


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
            names.update(p.stem for p in d.glob("*.yaml") if b"ros__parameters" not in p.read_bytes())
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


def load_model(name_or_path, **urdf_options) -> RobotModel:
    """Load a model by name (``"puma560"``), from a YAML or URDF path, or from a URDF string.

    URDF options (``root``, ``tip``) are passed to :func:`ledyn_ros.dynamics.urdf_model.model_from_urdf`.
    """
    from .urdf_model import model_from_urdf, urdf_text
    if isinstance(name_or_path, bytes) or urdf_text(name_or_path) is not None:
        return model_from_urdf(name_or_path, **urdf_options)
    path = resolve_model_path(name_or_path)
    if path.suffix in (".urdf", ".xml"):
        return model_from_urdf(path, **urdf_options)
    return model_from_dict(read_model_yaml(path), source=str(path))


def _number(value, fail, fld) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        fail(fld, f"must be a number, got {short(value)}")
    v = float(value)
    if not np.isfinite(v):
        fail(fld, f"must be finite, got {v}")
    return v


def _name(value, fail, fld):
    if not isinstance(value, str) or not value.strip():
        fail(fld, f"must be a non-empty string, got {short(value)}")


def _keys(d, allowed, required, fail, what):
    if not isinstance(d, dict):
        fail(what, f"must be a mapping, got {type(d).__name__}")
    unknown = sorted((str(k) for k in set(d) - allowed))
    if unknown:
        fail(short(unknown[0]), f"unknown key in {what} (allowed: {', '.join(sorted(allowed))})")
    missing = sorted(required - set(d))
    if missing:
        fail(missing[0], f"missing key in {what}")


def _inertia_matrix(value, fail) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        fail("inertia", f"must be numbers, got {short(value)}")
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
    _name(data["name"], top_fail, "name")
    convention = data["dh_convention"]
    if convention not in ("standard", "modified"):
        top_fail("dh_convention", f"must be 'standard' or 'modified', got {short(convention)}")
    g = data.get("gravity", [0.0, 0.0, -9.81])
    if not isinstance(g, (list, tuple)) or len(g) != 3:
        top_fail("gravity", f"must be a list of 3 numbers, got {short(g)}")
    gravity = np.array([_number(v, top_fail, "gravity") for v in g])
    if not isinstance(data["joints"], list) or not data["joints"]:
        top_fail("joints", "must be a non-empty list")

    joints, links = [], []
    for idx, jd in enumerate(data["joints"]):
        label = jd.get("name", f"#{idx + 1}") if isinstance(jd, dict) else f"#{idx + 1}"
        label = label if isinstance(label, str) else f"#{idx + 1}"

        def fail(fld, msg, _label=label):
            raise ModelError(msg, source=source, link=str(_label), field=fld)

        _keys(jd, JOINT_KEYS, JOINT_REQUIRED, fail, "joint")
        _name(jd["name"], fail, "name")
        if not isinstance(jd["type"], str) or jd["type"] not in JOINT_TYPES:
            fail("type", f"unknown joint type {short(jd['type'])} (expected one of {', '.join(JOINT_TYPES)})")
        a, alpha, d, theta = (_number(jd[k], fail, k) for k in ("a", "alpha", "d", "theta"))
        limits = jd.get("limits") or {}
        _keys(limits, LIMIT_KEYS, set(), fail, "limits")
        lim = {k: _number(v, fail, f"limits.{k}") for k, v in limits.items()}
        if "lower" in lim and "upper" in lim and lim["lower"] > lim["upper"]:
            fail("limits.lower", f"lower {lim['lower']:g} is above upper {lim['upper']:g}")
        for k in ("velocity", "effort"):
            if lim.get(k, 0.0) < 0:
                fail(f"limits.{k}", f"must be >= 0, got {lim[k]:g}")
        pre, post, offset = dh_split(convention, jd["type"] == "prismatic", a, alpha, d, theta)

        ld = jd["link"]
        lname = ld.get("name", f"link of {label}") if isinstance(ld, dict) else f"link of {label}"
        lname = lname if isinstance(lname, str) else f"link of {label}"

        def lfail(fld, msg, _l=lname):
            raise ModelError(msg, source=source, link=_l, field=fld)

        _keys(ld, LINK_KEYS, LINK_KEYS, lfail, "link")
        _name(ld["name"], lfail, "name")

        com = ld["com"]
        if not isinstance(com, (list, tuple)) or len(com) != 3:
            lfail("com", f"must be a list of 3 numbers, got {short(com)}")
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
