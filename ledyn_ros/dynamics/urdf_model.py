"""Robot models from URDF: the whole kinematic tree below a link, or the chain between two links.

    from ledyn_ros.dynamics import load_model
    m = load_model("arm.urdf", root="base_link", tip="tool0")     # or a URDF string, or model_from_urdf
    t = load_model("robot.urdf")                                  # no tip: the tree below the root

Without ``tip`` (and a description that branches into more than one moving chain) the model is the
fixed-base tree below ``root``: every revolute, continuous and prismatic joint, depth first with
children in document order (parents first, ``model.parents``), each link in its own frame. Mimic
joints (on a tree or a chain) follow their master, q = multiplier·q_master + offset (likewise q̇,
q̈), their force folded onto the master's; they are bodies but no coordinates (``model.joint_names``
are the coordinates). A floating or planar joint is refused: a fixed base is assumed. The rest of
this docstring is about chains; a tree takes the same rules wherever they apply (a payload may be
given in a frame fixed to any of its links: ``with_payload(frame=)``).

How a URDF chain becomes a :class:`~ledyn_ros.dynamics.model.RobotModel` (see also doc/urdf.md):

* Joints. Every revolute, continuous or prismatic joint on the path from ``root`` to ``tip`` is one
  model joint, in path order, with its URDF name. A continuous joint is a revolute one with one
  coordinate, the angle, and no position limits. ``pre`` is the joint's origin, preceded by the
  origins of the fixed joints between it and the previous moving joint; ``axis`` is the URDF axis,
  normalised; ``offset`` is 0; ``post`` is the identity, except for the last joint (below).
  ``<dynamics damping="" friction="">`` become the joint's ``damping`` (viscous) and ``friction``
  (Coulomb), 0 where absent: ``RobotModel.friction_torque``; they are no part of the split.
  Its attributes ``ledyn:offset`` and ``ledyn:armature`` in the namespace ``LEDYN_NS`` (declared
  on ``<robot>`` as ``xmlns:ledyn="urn:ledyn_ros:urdf"``) become ``torque_offset`` (a constant
  torque) and ``armature`` (rotor inertia, >= 0), with the friction too.
* Link frames. Model link i is the child link of moving joint i, in that URDF link's own frame,
  except the last one, which is expressed in the frame of the ``tip`` link: the last joint's
  ``post`` is the fixed transform from its child link to ``tip``. A payload (``with_payload``) is
  given in the tip frame by default, or in any link rigidly attached to the last moving link
  (``frame=``: the model's ``frames`` hold their poses in the tip frame).
* Inertials. A link's ``<inertial>`` (origin xyz/rpy, mass, full inertia tensor about the COM in the
  inertial frame) becomes COM = the origin's translation and inertia R·I·Rᵀ in the link frame.
  Every link rigidly attached to a moving link is part of that body: through fixed joints (on the
  path or hanging off it), and through moving joints off the chain, which are held at
  ``locked[name]`` (default 0; a mimic joint follows its held master) and listed in a warning and
  in ``model.locked``. Masses, COMs and inertias add by the parallel-axis theorem. Links attached
  to the root through fixed joints only never move and are left out, and so is anything hanging
  off them (a second arm on a fixed torso moves nothing the chain carries).
* Checks, each raising :class:`ModelError` naming the element: XML that is not well formed (no
  recovery), DTDs and entities, xacro left unexpanded (an element or attribute in a xacro
  namespace, a ``${...}``/``$(...)`` expression; the bare ``xmlns:xacro`` declaration that xacro's
  output keeps is harmless), missing or duplicate names, dangling parent/child links, a link with
  two parents, numbers that are malformed or not finite, a missing ``<inertial>`` on the child
  link of a moving joint of the chain, a missing ``<mass>`` or inertia component (never
  defaulted), a body (after folding) whose inertia is not physical (``model.check_inertial``,
  with ``inertia_tolerance`` as relative slack on the triangle inequality, admitted with a
  warning), a zero axis, a missing ``<limit>`` or limit effort/velocity on a revolute or prismatic
  joint, a negative ``<dynamics damping|friction>``, a mimic joint whose master is not in the model, floating and planar joints, unknown
  ``root``/``tip`` links, a tip not below the root. A link that is not physical
  on its own although its body is gets a warning naming it. Warnings are
  :class:`~ledyn_ros.dynamics.errors.ModelWarning` s, their text also in ``model.warnings``.

Parsing: the document (a string or bytes whose first character after blanks and a byte-order mark
is '<', else a path) is read by lxml with a strict parser (no recovery, no network, no entity
expansion, no DTD); the checks above run on that XML tree, then ``yourdfpy`` (a maintained URDF
parser on PyPI) builds the link/joint structure from its links and joints, stripped of visuals,
collisions and everything else that plays no part in the dynamics: it never loads a mesh or fetches
a file. yourdfpy alone would not do: it falls back to a recovering XML parser on malformed input,
defaults a missing inertia component to 1 and a missing mass to 0, and its errors name no element,
so the strict checks are ours. No ROS import here.
"""
from __future__ import annotations

import difflib
import io
import os
import re
import warnings
from pathlib import Path

import numpy as np
from lxml import etree

from .errors import ModelError, ModelWarning
from .model import PRISMATIC, REVOLUTE, Joint, Link, RobotModel, check_inertial, triangle_excess
from .transforms import axis_motion, inverse

STRING_SOURCE = "<urdf string>"
URDF_JOINT_TYPES = ("revolute", "continuous", "prismatic", "fixed", "floating", "planar")
MOVING_TYPES = {"revolute": REVOLUTE, "continuous": REVOLUTE, "prismatic": PRISMATIC}
INERTIA_ATTRS = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
AXIS_MIN_NORM = 1e-9
# the project's URDF namespace: ``<robot xmlns:ledyn="urn:ledyn_ros:urdf">`` and on a joint's
# ``<dynamics>`` the attributes ledyn:offset (a constant joint torque, N·m or N) and ledyn:armature
# (rotor inertia reflected to the joint, kg·m² or kg), which URDF has no tag for; urdfdom,
# Pinocchio and yourdfpy ignore attributes they do not know
LEDYN_NS = "urn:ledyn_ros:urdf"
LEDYN_DYNAMICS = {"offset": "torque_offset", "armature": "armature"}   # attribute -> Joint field
_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?\Z")


def _is_xacro_ns(uri) -> bool:
    """http://www.ros.org/wiki/xacro, http://ros.org/wiki/xacro, http://wiki.ros.org/xacro, ..."""
    return bool(uri) and uri.rstrip("/#").endswith("/xacro")


# ---- errors ---------------------------------------------------------------------------------


class _Where:
    """Raises ModelError for one document, naming the link or joint and the field."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, msg, *, field=None, link=None):
        raise ModelError(msg, source=self.source, link=link, field=field)

    def joint(self, name, msg, field):
        # worded like the link errors: "<source>: joint 'j': field 'f': msg"; .joint and .field set
        err = ModelError(f"joint '{name}': field '{field}': {msg}", source=self.source)
        err.joint, err.field = name, field
        raise err

    def link(self, name, msg, field):
        raise ModelError(msg, source=self.source, link=name, field=field)


# ---- reading and checking the XML ---------------------------------------------------------------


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


def _read(source) -> tuple[bytes, str]:
    """The document's bytes and its name (see ``urdf_text``: a string is a document or a path)."""
    text = urdf_text(source)
    if text is not None:
        return text, STRING_SOURCE
    if isinstance(source, bytes):
        return source, STRING_SOURCE           # no '<' at all: the XML parser says what is wrong
    if isinstance(source, (str, os.PathLike)):
        p = Path(source)
        try:
            return p.read_bytes(), str(p)
        except OSError as exc:
            raise ModelError(f"cannot read URDF file: {exc.strerror or exc}", source=str(p)) from None
    raise ModelError(f"a URDF source is a string, bytes or a path, got {type(source).__name__}",
                     source=STRING_SOURCE)


def _parse_xml(data: bytes, w: _Where):
    parser = etree.XMLParser(resolve_entities=False, no_network=True, load_dtd=False, huge_tree=False,
                             remove_comments=True, remove_pis=True, remove_blank_text=True)
    try:
        root = etree.fromstring(data, parser)
    except etree.XMLSyntaxError as exc:
        w.fail(f"not well-formed XML: {exc}", field="xml")
    docinfo = root.getroottree().docinfo
    if docinfo.doctype or docinfo.internalDTD is not None:
        w.fail("a DOCTYPE (DTD or entity declarations) is not accepted in a URDF", field="xml")
    for el in root.iter():
        if not isinstance(el.tag, str):
            w.fail("entity references are not accepted in a URDF", field="xml")
        if _is_xacro_ns(etree.QName(el).namespace):
            w.fail(f"<{etree.QName(el).localname}> is a xacro element: expand with xacro first "
                   "(xacro arm.urdf.xacro > arm.urdf)", field="xml")
        for attr, value in el.attrib.items():
            # xacro's output keeps the xmlns:xacro declaration, harmless; anything *in* the
            # namespace, or a ${...}/$(...) expression, is xacro left unexpanded
            if _is_xacro_ns(etree.QName(attr).namespace) or "${" in value or "$(" in value:
                w.fail(f"<{etree.QName(el).localname} {etree.QName(attr).localname}=\"{value}\"> is xacro "
                       "(a xacro attribute or expression): expand with xacro first "
                       "(xacro arm.urdf.xacro > arm.urdf)", field="xml")
    if root.tag != "robot":
        w.fail(f"the document element must be <robot>, got <{root.tag}>", field="robot")
    if not root.get("name"):
        w.fail("<robot> has no name", field="robot name")
    return root


def _numbers(el, attr, count, w, where, default=None):
    """``count`` finite numbers from attribute ``attr`` of ``el``; ``default`` is the value when the
    attribute is absent, and None makes the attribute required."""
    text = el.get(attr)
    if text is None:
        if default is None:
            where(f"<{el.tag}> has no '{attr}'", f"{el.tag} {attr}")
        return default
    parts = text.split()
    if len(parts) != count or not all(_NUMBER.match(p) for p in parts):
        where(f"<{el.tag} {attr}=\"{text}\"> must be {count} finite number{'s' * (count > 1)}",
              f"{el.tag} {attr}")
    return [float(p) for p in parts]


def _one(parent, tag, where, required: bool):
    found = parent.findall(tag)
    if len(found) > 1:
        where(f"more than one <{tag}> in <{parent.tag}>", tag)
    if not found and required:
        where(f"<{parent.tag}> has no <{tag}>", tag)
    return found[0] if found else None


def _check_origin(parent, w, where):
    o = _one(parent, "origin", where, required=False)
    if o is not None:
        _numbers(o, "xyz", 3, w, where, default=[0.0] * 3)
        _numbers(o, "rpy", 3, w, where, default=[0.0] * 3)


def _check_link(el, w):
    name = el.get("name")

    def where(msg, fld):
        w.link(name, msg, fld)

    inertial = _one(el, "inertial", where, required=False)
    if inertial is None:
        return

    def iwhere(msg, fld):
        w.link(name, msg, f"inertial/{fld}")

    _check_origin(inertial, w, iwhere)
    mass = _one(inertial, "mass", iwhere, required=True)
    _numbers(mass, "value", 1, w, iwhere)
    inertia = _one(inertial, "inertia", iwhere, required=True)
    for a in INERTIA_ATTRS:
        _numbers(inertia, a, 1, w, iwhere)


def _check_joint(el, link_names, w):
    name = el.get("name")

    def where(msg, fld):
        w.joint(name, msg, fld)

    jtype = el.get("type")
    if jtype not in URDF_JOINT_TYPES:
        where(f"type {jtype!r} is not a URDF joint type ({', '.join(URDF_JOINT_TYPES)})", "type")
    ends = {}
    for tag in ("parent", "child"):
        e = _one(el, tag, where, required=True)
        ln = e.get("link")
        if not ln:
            where(f"<{tag}> has no 'link'", f"{tag} link")
        if ln not in link_names:
            where(f"<{tag} link=\"{ln}\"> names no link of the robot", f"{tag} link")
        ends[tag] = ln
    _check_origin(el, w, where)
    axis = _one(el, "axis", where, required=False)
    if axis is not None:
        _numbers(axis, "xyz", 3, w, where, default=[1.0, 0.0, 0.0])
    limit = _one(el, "limit", where, required=jtype in ("revolute", "prismatic"))
    if limit is not None:
        required = jtype in ("revolute", "prismatic")
        lim = {}
        for a in ("effort", "velocity"):
            v = _numbers(limit, a, 1, w, where, default=None if required else [np.inf])
            lim[a] = v[0]
            if v[0] < 0:
                where(f"<limit {a}> must be >= 0, got {v[0]}", f"limit {a}")
        for a in ("lower", "upper"):
            lim[a] = _numbers(limit, a, 1, w, where, default=[0.0])[0]
        if required and lim["lower"] > lim["upper"]:
            where(f"<limit> lower {lim['lower']} is above upper {lim['upper']}", "limit lower")
    _one(el, "mimic", where, required=False)
    dyn = _one(el, "dynamics", where, required=False)
    if dyn is not None:
        for a in ("damping", "friction"):
            v = _numbers(dyn, a, 1, w, where, default=[0.0])[0]
            if v < 0:
                where(f"<dynamics {a}> must be >= 0, got {v}", f"dynamics {a}")
        for a, v in _ledyn_dynamics(dyn, where).items():
            if a == "armature" and v < 0:
                where(f"<dynamics ledyn:armature> must be >= 0, got {v}", "dynamics ledyn:armature")
    return ends["parent"], ends["child"]


def _ledyn_dynamics(dyn, where) -> dict:
    """The ``ledyn:`` attributes of a ``<dynamics>`` element that are there: name -> a finite number."""
    out = {}
    for a in LEDYN_DYNAMICS:
        text = dyn.get(f"{{{LEDYN_NS}}}{a}")
        if text is None:
            continue
        if not _NUMBER.match(text.strip()):
            where(f"<dynamics ledyn:{a}=\"{text}\"> must be a finite number", f"dynamics ledyn:{a}")
        out[a] = float(text)
    return out


def _joint_extras(xml, w) -> dict:
    """Per joint name, the Joint fields of its ``<dynamics>``'s ``ledyn:`` attributes (checked)."""
    out = {}
    for el in xml.findall("joint"):
        dyn = el.find("dynamics")
        if dyn is not None:
            vals = _ledyn_dynamics(dyn, lambda msg, fld, n=el.get("name"): w.joint(n, msg, fld))
            if vals:
                out[el.get("name")] = {LEDYN_DYNAMICS[a]: v for a, v in vals.items()}
    return out


def _check_tree(root, w):
    """Names, references and the tree shape; returns (link names, parent joint of each link, children)."""
    links, joints = root.findall("link"), root.findall("joint")
    link_names = []
    for el in links:
        n = el.get("name")
        if not n:
            w.fail("a <link> has no name", field="link name")
        if n in link_names:
            w.fail(f"two links are named '{n}'", link=n, field="name")
        link_names.append(n)
        _check_link(el, w)
    if not link_names:
        w.fail("the robot has no links", field="link")
    known = set(link_names)
    parent_joint: dict[str, str] = {}
    children: dict[str, list[str]] = {n: [] for n in link_names}
    seen = set()
    for el in joints:
        n = el.get("name")
        if not n:
            w.fail("a <joint> has no name", field="joint name")
        if n in seen:
            w.joint(n, "two joints have this name", "name")
        seen.add(n)
        parent, child = _check_joint(el, known, w)
        if child in parent_joint:
            w.link(child, f"is the child of joints '{parent_joint[child]}' and '{n}': a URDF is a tree",
                   "child")
        if child == parent:
            w.joint(n, f"joins link '{child}' to itself", "child link")
        parent_joint[child] = n
        children[parent].append(n)
    return link_names, parent_joint, children


def _yourdfpy_robot(root, w):
    """The yourdfpy Robot of the links and joints alone (no visuals, collisions, meshes or plugins)."""
    import yourdfpy

    slim = etree.Element("robot", name=root.get("name"))
    for el in root:
        if el.tag in ("link", "joint"):
            copy = etree.SubElement(slim, el.tag, dict(el.attrib))
            for sub in el:
                if sub.tag not in ("visual", "collision"):
                    copy.append(etree.fromstring(etree.tostring(sub)))
    try:
        urdf = yourdfpy.URDF.load(io.BytesIO(etree.tostring(slim)), build_scene_graph=False,
                                  build_collision_scene_graph=False, load_meshes=False,
                                  load_collision_meshes=False,
                                  filename_handler=yourdfpy.filename_handler_null)
    except Exception as exc:  # the checks above should leave nothing for yourdfpy to trip on
        w.fail(f"yourdfpy could not read the URDF: {exc}", field="xml")
    return urdf.robot


# ---- the chain --------------------------------------------------------------------------------


def _leaves(start, children, joints):
    """The leaves below ``start`` that hang from it through at least one moving joint (a leaf
    fixed to ``start`` through fixed joints only -- UR's ``base``, a world frame -- never moves)."""
    out, stack = [], [(start, False)]
    while stack:
        ln, moved = stack.pop()
        kids = children[ln]
        if not kids and moved:
            out.append(ln)
        stack.extend((joints[j].child, moved or joints[j].type != "fixed") for j in reversed(kids))
    return out


def _default_root(link_names, parent_joint, w):
    roots = [n for n in link_names if n not in parent_joint]
    if len(roots) != 1:
        w.fail(f"the URDF has {len(roots)} root links ({', '.join(roots) or 'none: the joints form a loop'}); "
               "give root= the link the arm is fixed to", field="root")
    return roots[0]


def _default_tip(root, children, parent_joint, joints, w):
    """The one leaf below ``root`` that moves; else the last moving link when every such leaf
    hangs from the same one (frames fixed to it -- UR's ee_link and tool0 -- are payload frames
    of that link); else None: the robot below ``root`` is a tree."""
    leaves = _leaves(root, children, joints)
    if not leaves:
        w.fail(f"no moving joint below root link '{root}'", field="tip")
    if len(leaves) == 1:
        return leaves[0]
    ends = []
    for leaf in leaves:
        ln = leaf
        while joints[parent_joint[ln]].type == "fixed":
            ln = joints[parent_joint[ln]].parent
        if ln not in ends:
            ends.append(ln)
    if len(ends) == 1:
        return ends[0]
    return None                   # a tree


def _path(root, tip, parent_joint, joints, w):
    """Joint names from root down to tip."""
    path, ln, seen = [], tip, {tip}
    while ln != root:
        jn = parent_joint.get(ln)
        if jn is None:
            w.fail(f"tip link '{tip}' is not below root link '{root}'", field="tip")
        path.append(jn)
        ln = joints[jn].parent
        if ln in seen:
            w.fail(f"the joints above link '{tip}' form a loop through link '{ln}'", field="tip")
        seen.add(ln)
    return path[::-1]


def _origin(j) -> np.ndarray:
    return np.eye(4) if j.origin is None else np.asarray(j.origin, dtype=float)


class _Unphysical(Exception):
    pass


def _part(ylink, T_link, w):
    """(name, pose of the inertial frame in the body frame, mass, inertia about the COM, problem)
    or None; ``problem`` says what is not physical about this link's inertia alone (or is None):
    only the rigid body it is part of must be physical."""
    inert = ylink.inertial
    if inert is None:
        return None
    fields = {"mass": "inertial/mass", "inertia": "inertial/inertia", "com": "inertial/origin"}

    def fail(fld, msg):
        if fld == "inertia":
            raise _Unphysical(msg)
        w.link(ylink.name, msg, fields.get(fld, f"inertial/{fld}"))

    T_in = np.eye(4) if inert.origin is None else np.asarray(inert.origin, dtype=float)
    I = np.asarray(inert.inertia, dtype=float)
    try:
        m, _, I = check_inertial(inert.mass, np.zeros(3), I, fail)
        problem = None
    except _Unphysical as exc:
        m, problem = float(inert.mass), str(exc)
    return ylink.name, T_link @ T_in, m, I, problem


def _combine(parts):
    """Mass, COM and inertia about the COM of rigidly joined parts, in the body frame (parallel axis)."""
    M = float(sum(p[2] for p in parts))
    if M > 0:
        com = sum(p[2] * p[1][:3, 3] for p in parts) / M
    else:
        com = np.zeros(3)
    I = np.zeros((3, 3))
    for _, T, m, Ic, _ in parts:
        R = T[:3, :3]
        d = T[:3, 3] - com
        I += R @ Ic @ R.T
        if m > 0:
            I += m * (np.dot(d, d) * np.eye(3) - np.outer(d, d))
    return M, com, 0.5 * (I + I.T)


def _dynamics(j) -> dict:
    """The joint's ``<dynamics damping friction>`` (checked finite and >= 0; absent: 0): viscous
    friction (N·m·s/rad or N·s/m) and Coulomb friction (N·m or N)."""
    d = j.dynamics
    damping = d.damping if d is not None and d.damping is not None else 0.0
    friction = d.friction if d is not None and d.friction is not None else 0.0
    return dict(damping=float(damping), friction=float(friction))


def _limits(j):
    if j.type == "continuous":
        lim = j.limit
        vel = lim.velocity if lim is not None and lim.velocity is not None else np.inf
        eff = lim.effort if lim is not None and lim.effort is not None else np.inf
        return dict(lower=-np.inf, upper=np.inf, velocity=float(vel), effort=float(eff))
    lim = j.limit      # checked present, with effort and velocity; lower/upper default to 0 (URDF)
    return dict(lower=float(lim.lower if lim.lower is not None else 0.0),
                upper=float(lim.upper if lim.upper is not None else 0.0),
                velocity=float(lim.velocity), effort=float(lim.effort))


def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


def _below(root, children, joints) -> list:
    """Every joint below link ``root``, depth first, children in document order."""
    out, stack = [], list(reversed(children[root]))
    while stack:
        jn = stack.pop()
        out.append(jn)
        stack.extend(reversed(children[joints[jn].child]))
    return out


def _mimic_table(joints, yjoints, w):
    """Per model joint None or (master index, multiplier, offset), a master that mimics none
    (a mimic of a mimic composes: q = a·(b·q_m + c) + d)."""
    index = {jd["name"]: i for i, jd in enumerate(joints)}
    table = []
    for jd in joints:
        mim, mult, off, seen = jd["mimic"], 1.0, 0.0, {jd["name"]}
        while mim is not None:
            master = mim.joint
            if master not in yjoints or yjoints[master].type not in MOVING_TYPES:
                w.joint(jd["name"], f"mimics '{master}', which is no moving joint of the robot", "mimic")
            if master not in index:
                w.joint(jd["name"], f"mimics joint '{master}', which is not a joint of the model: choose "
                                    "root and tip so that both are on the chain, or neither", "mimic")
            if master in seen:
                w.joint(jd["name"], "mimic joints form a loop", "mimic")
            seen.add(master)
            a = 1.0 if mim.multiplier is None else float(mim.multiplier)
            b = 0.0 if mim.offset is None else float(mim.offset)
            mult, off = mult * a, mult * b + off
            nxt = joints[index[master]]["mimic"]
            if nxt is None:
                break
            mim = nxt
        table.append(None if jd["mimic"] is None else (index[master], mult, off))
    return tuple(table) if any(m is not None for m in table) else None


def _locked_positions(coords, yjoints, locked, w) -> dict:
    """The position of every moving joint that is no model joint: ``locked[name]`` (default 0); a
    mimic joint follows its master (q = multiplier·q_master + offset)."""
    locked = dict(locked or {})
    for jn, q in locked.items():
        j = yjoints.get(jn)
        if j is None or j.type not in MOVING_TYPES:
            w.fail(f"locked: '{jn}' is no revolute, continuous or prismatic joint of the robot", field="locked")
        if jn in coords:
            w.joint(jn, "is a joint of the model, it cannot be locked", "locked")
        if j.mimic is not None:
            w.joint(jn, f"mimics joint '{j.mimic.joint}': lock that one instead", "locked")
        try:
            locked[jn] = float(q)
        except (TypeError, ValueError):
            w.joint(jn, f"locked position must be a number, got {q!r}", "locked")
        if not np.isfinite(locked[jn]):
            w.joint(jn, f"locked position must be finite, got {q!r}", "locked")
    out = {}

    def position(jn, seen=()):
        if jn in out:
            return out[jn]
        j = yjoints[jn]
        if j.mimic is None:
            out[jn] = locked.get(jn, 0.0)
            return out[jn]
        master = j.mimic.joint
        if master not in yjoints or yjoints[master].type not in MOVING_TYPES:
            w.joint(jn, f"mimics '{master}', which is no moving joint of the robot", "mimic")
        if master in coords:
            w.joint(jn, f"mimics joint '{master}' of the model but hangs off it: it is not rigid; "
                        "choose a tip below it", "mimic")
        if master in seen:
            w.joint(jn, "mimic joints form a loop", "mimic")
        mult = 1.0 if j.mimic.multiplier is None else float(j.mimic.multiplier)
        off = 0.0 if j.mimic.offset is None else float(j.mimic.offset)
        out[jn] = mult * position(master, seen + (jn,)) + off
        return out[jn]

    for jn, j in yjoints.items():
        if j.type in MOVING_TYPES and jn not in coords:
            position(jn)
    return out


def _axis(j, w) -> np.ndarray:
    u = np.asarray(j.axis if j.axis is not None else (1.0, 0.0, 0.0), dtype=float)
    norm = float(np.linalg.norm(u))
    if not norm > AXIS_MIN_NORM:
        w.joint(j.name, f"axis {u.tolist()} has no direction", "axis xyz")
    return u / norm


def _walk(root, coords, children, yjoints, ylinks, positions, w):
    """The bodies of the model from ``root`` down: every joint in ``coords`` starts a body, every
    other joint is rigid (fixed, or moving and held at ``positions``).

    Returns (joints, parents, bodies, frames, folded): one dict per model joint in depth-first
    order (children in document order), the index of each one's parent body (-1: the root), the
    parts of each body posed in its link frame, the links rigidly attached to each body (name ->
    pose; links past a held moving joint are not), and the held moving joints hanging from a moving body (name, position, that body's link).
    """
    joints, parents, bodies, frames, folded = [], [], [], [], []

    def walk(link, T, body, rigid):
        if body >= 0:
            p = _part(ylinks[link], T, w)
            if p is not None:
                bodies[body].append(p)
            if rigid:
                frames[body][link] = T
        for jn in children[link]:
            j = yjoints[jn]
            if jn in coords:
                if j.type in ("floating", "planar"):
                    w.joint(jn, f"is a {j.type} joint: a fixed base is assumed; give root='{j.child}' "
                                "to take the robot from the link it carries", "type")
                if ylinks[j.child].inertial is None:
                    w.link(j.child, f"has no <inertial>, but joint '{jn}' moves it (give its mass, origin "
                                    "and inertia; <mass value=\"0\"/> for a massless link)", "inertial")
                joints.append(dict(name=jn, type=MOVING_TYPES[j.type], pre=T @ _origin(j), axis=_axis(j, w),
                                   mimic=j.mimic, **_limits(j), **_dynamics(j)))
                parents.append(body)
                bodies.append([])
                frames.append({})
                walk(j.child, np.eye(4), len(joints) - 1, True)
            elif j.type == "fixed":
                walk(j.child, T @ _origin(j), body, rigid)
            elif body >= 0:              # a moving joint off the model, on a moving body: held
                if j.type in ("floating", "planar"):
                    w.joint(jn, f"is a {j.type} joint hanging off the model: it cannot be held rigid",
                            "type")
                motion = axis_motion(_axis(j, w), j.type == "prismatic", positions[jn])
                folded.append((jn, positions[jn], yjoints[joints[body]["name"]].child))
                walk(j.child, T @ _origin(j) @ motion, body, False)
            # a moving joint on the root's rigid part moves nothing the model carries: left out

    walk(root, np.eye(4), -1, True)
    return joints, parents, bodies, frames, folded


def _check_body(lname, parts, tolerance, w, notes):
    """The body's (mass, COM, inertia about the COM) after checking it (with ``tolerance``) and
    noting the links fixed to it that are not physical on their own."""
    M, com, I = _combine(parts)
    bad = [(n, prob) for n, _, _, _, prob in parts if prob is not None]
    alone = "".join(f"; link '{n}' alone: {prob}" for n, prob in bad)

    def fail(fld, msg):
        w.link(lname, f"the rigid body (with the links fixed to it): {msg}{alone}", f"inertial/{fld}")

    M, com, I = check_inertial(M, com, I, fail, slack=tolerance)
    excess = triangle_excess(I)
    if excess > 1e-9:
        notes.append(f"link '{lname}': the rigid body's principal moments break the triangle "
                     f"inequality by {100 * excess:.3g} %, admitted by inertia_tolerance={tolerance}")
    for n, prob in bad:
        if n != lname or len(parts) > 1:
            notes.append(f"link '{n}' (part of the rigid body of link '{lname}'): its own inertia is not "
                         f"physical ({prob}); the body it is part of is, so it is loaded")
    return M, com, I


def model_from_urdf(source, root=None, tip=None, name=None, gravity=(0.0, 0.0, -9.81), locked=None,
                    inertia_tolerance: float = 0.0) -> RobotModel:
    """The chain from link ``root`` to link ``tip`` of a URDF (a document string or a path), or
    the whole tree below ``root``.

    ``root`` defaults to the URDF's root link, ``tip`` to the single leaf below ``root`` reached
    through a moving joint (or the one last moving link they all hang from); a description that
    branches into several moving chains gives the tree. Moving joints off the chain are
    held at ``locked[name]`` (default 0) and their links folded into the body they hang from.
    ``inertia_tolerance`` is the relative slack on the triangle inequality of each body's inertia.
    ``name`` defaults to the robot's name; ``gravity`` is in the root link's frame. See the module
    docstring for the link frames, folding and checks.
    """
    data, src = _read(source)
    w = _Where(src)
    try:
        g = np.asarray(gravity, dtype=float)
    except (TypeError, ValueError):
        w.fail(f"must be 3 numbers, got {gravity!r}", field="gravity")
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        w.fail(f"must be 3 finite numbers, got {gravity!r}", field="gravity")
    try:
        tolerance = float(inertia_tolerance)
    except (TypeError, ValueError):
        tolerance = float("nan")
    if not 0.0 <= tolerance < 1.0:
        w.fail(f"must be a number in [0, 1), got {inertia_tolerance!r}", field="inertia_tolerance")

    xml = _parse_xml(data, w)
    link_names, parent_joint, children = _check_tree(xml, w)
    robot = _yourdfpy_robot(xml, w)
    extras = _joint_extras(xml, w)
    ylinks = {l.name: l for l in robot.links}
    yjoints = {j.name: j for j in robot.joints}

    for fld, val in (("root", root), ("tip", tip)):
        if val is not None and val not in ylinks:
            close = difflib.get_close_matches(str(val), link_names, n=5, cutoff=0.5)
            hint = f"did you mean {', '.join(close)}? " if close else ""
            shown = ", ".join(link_names[:30]) + (", ..." if len(link_names) > 30 else "")
            w.fail(f"unknown {fld} link '{val}'; {hint}the robot's {len(link_names)} links are: {shown}",
                   field=fld)
    root = _default_root(link_names, parent_joint, w) if root is None else root
    tip = _default_tip(root, children, parent_joint, yjoints, w) if tip is None else tip
    tree = tip is None
    if tree:                                     # the whole tree below root
        coords = set(_below(root, children, yjoints)) - {jn for jn, j in yjoints.items() if j.type == "fixed"}
    else:
        path = _path(root, tip, parent_joint, yjoints, w)
        coords = {jn for jn in path if yjoints[jn].type != "fixed"}
    positions = _locked_positions(coords, yjoints, locked, w)
    joints, parents, bodies, frames, folded = _walk(root, coords, children, yjoints, ylinks, positions, w)
    if not joints:
        w.fail(f"no revolute, continuous or prismatic joint between root '{root}' and tip '{tip}'",
               field="tip")
    mimic = _mimic_table(joints, yjoints, w)
    if tip is None:
        tip = yjoints[joints[-1]["name"]].child  # a tree's default payload frame: its last link

    # the last link is expressed in the tip's frame: post = pose of the tip in that link's frame
    T = frames[-1][tip]
    T_inv = inverse(T)
    bodies[-1] = [(n, T_inv @ Tp, m, I, prob) for n, Tp, m, I, prob in bodies[-1]]
    last = len(joints) - 1
    tip_frames = {tip: (last, np.eye(4))}
    tip_frames.update((n, (last, T_inv @ Tf)) for n, Tf in frames[-1].items() if n != tip)
    if tree:                                     # a payload may go in a frame fixed to any link
        for k in range(last):
            tip_frames.update((n, (k, Tf)) for n, Tf in frames[k].items())
    notes = []
    if folded:
        notes.append("moving joints off the chain held rigid and folded into the body they hang from: "
                     + ", ".join(f"{jn} at {q:g} (into '{body}')" for jn, q, body in folded))
    model_joints, model_links = [], []
    for k, (jd, parts) in enumerate(zip(joints, bodies)):
        last = k == len(joints) - 1
        post = T if last else np.eye(4)
        lname = yjoints[jd["name"]].child
        M, com, I = _check_body(lname, parts, tolerance, w, notes)
        model_joints.append(Joint(jd["name"], jd["type"], _ro(jd["pre"]), _ro(jd["axis"]), 0.0, _ro(post),
                                  lower=jd["lower"], upper=jd["upper"], velocity=jd["velocity"],
                                  effort=jd["effort"], damping=jd["damping"], friction=jd["friction"],
                                  **extras.get(jd["name"], {})))
        model_links.append(Link(lname, M, _ro(com), _ro(I)))
    for note in notes:
        warnings.warn(f"{src}: {note}", ModelWarning, stacklevel=2)
    return RobotModel(str(name) if name is not None else robot.name, tuple(model_joints),
                      tuple(model_links), _ro(g), source=src, convention="urdf",
                      frames={n: (k, _ro(Tf)) for n, (k, Tf) in tip_frames.items()}, warnings=tuple(notes),
                      locked={jn: q for jn, q, _ in folded}, parents=tuple(parents), mimic=mimic)
