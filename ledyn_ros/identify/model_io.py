"""The model to identify, and the identified description written back.

``load_for_identification(source, root, tip)`` loads the model as the node does (``load_model``,
same root/tip, mimic joints, held joints), but a URDF whose links lack ``<inertial>`` — usual for
descriptions made for motion planning — is loaded too: those links get a massless placeholder
(the kinematics are all the regressor needs) and are listed, so that estimation knows which
bodies have no nominal values to stay near.

``identified_urdf(text, model, params, friction)`` is the user's description with each moving
body's ``<inertial>`` replaced by the identified one (in the body's link frame: the child link of
its joint) and ``<dynamics damping="f_v" friction="f_c"/>`` on each coordinate joint (with
``ledyn:offset`` and ``ledyn:armature`` when those were identified); everything
else (visuals, collisions, comments, other links) stays as written. A body is the joint's child
link and every link rigidly attached to it (fixed joints; held joints off the chain): the data
identify the body as a whole, so the child link gets the whole body less the others' own
inertials where that difference is a physical body, and otherwise the whole body while the other
links of the body are made massless (a comment in the file says which). ``identified_yaml`` does
the same for a DH model file.
"""
from __future__ import annotations

import io
import warnings

import numpy as np
import yaml
from lxml import etree

from ..dynamics import load_model
from ..dynamics.loader import read_model_yaml, resolve_model_path
from ..dynamics.model import pseudo_inertia
from ..dynamics.urdf_model import LEDYN_NS, urdf_text
from .regressor import body_of_params, params_of_body


def is_urdf(source) -> bool:
    if isinstance(source, bytes) or urdf_text(source) is not None:
        return True
    return str(source).endswith((".urdf", ".xml"))


def read_text(source) -> str:
    t = urdf_text(source) if not isinstance(source, bytes) else source.decode()
    if t is not None:
        return t
    return resolve_model_path(source).read_text()


def _parse(text: str):
    parser = etree.XMLParser(remove_blank_text=False, resolve_entities=False, no_network=True)
    return etree.parse(io.BytesIO(text.encode() if isinstance(text, str) else text), parser)


def with_placeholders(text: str) -> tuple[str, list]:
    """The description with a massless ``<inertial>`` on every link that has none, and those links."""
    tree = _parse(text)
    missing = []
    for link in tree.getroot().findall("link"):
        if link.find("inertial") is None:
            missing.append(link.get("name"))
            el = etree.SubElement(link, "inertial")
            etree.SubElement(el, "mass", value="0")
            etree.SubElement(el, "inertia", ixx="0", ixy="0", ixz="0", iyy="0", iyz="0", izz="0")
    if not missing:
        return text, []
    return etree.tostring(tree, encoding="unicode"), missing


class Loaded:
    """What was loaded: the model, the description's text (URDF) or YAML path, the links that had
    no inertial, and per body whether it has nominal values."""

    def __init__(self, model, kind, text=None, path=None, missing=()):
        self.model, self.kind, self.text, self.path, self.missing = model, kind, text, path, list(missing)

    def body_links(self) -> list:
        """Per body, the URDF links it is made of (the joint's child link first)."""
        if self.kind != "urdf":
            return [[l.name] for l in self.model.links]
        root = _parse(self.text).getroot()
        children: dict = {}
        child_of = {}
        for j in root.findall("joint"):
            children.setdefault(j.find("parent").get("link"), []).append(j)
            child_of[j.get("name")] = j.find("child").get("link")
        bodies = set(jt.name for jt in self.model.joints)
        out = []
        for jt in self.model.joints:
            first = child_of[jt.name]
            links, stack = [first], [first]
            while stack:
                ln = stack.pop()
                for j in children.get(ln, []):
                    if j.get("name") in bodies:
                        continue
                    c = j.find("child").get("link")
                    links.append(c)
                    stack.append(c)
            out.append(links)
        return out

    def has_nominal(self) -> list:
        """Per body: whether every link of it had an ``<inertial>`` in the description."""
        miss = set(self.missing)
        return [not any(ln in miss for ln in links) for links in self.body_links()]


def load_for_identification(source, root=None, tip=None) -> tuple:
    """(model, Loaded) — see the module docstring. Raises the loader's ModelError."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if is_urdf(source):
            text = read_text(source)
            filled, missing = with_placeholders(text)
            model = load_model(filled, root=root, tip=tip)
            return model, Loaded(model, "urdf", text=text, missing=missing)
        path = resolve_model_path(source)
        model = load_model(path)
        return model, Loaded(model, "dh", path=path)


def _num(x: float) -> str:
    return repr(float(x))


def _is_physical(mass, com, inertia) -> bool:
    if not mass > 0:
        return False
    lam = np.linalg.eigvalsh(pseudo_inertia(mass, com, inertia))
    return bool(lam[0] > 1e-12 * max(lam[-1], 1e-300))


def _link_inertial(link_el, T_parent_link):
    """(mass, COM, inertia about the COM) of a URDF link's <inertial> in the frame T maps it to."""
    from ..dynamics.transforms import rpy_matrix
    inert = link_el.find("inertial")
    if inert is None:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    o = inert.find("origin")
    xyz = np.array([float(v) for v in (o.get("xyz", "0 0 0").split() if o is not None else "0 0 0".split())])
    rpy = np.array([float(v) for v in (o.get("rpy", "0 0 0").split() if o is not None else "0 0 0".split())])
    m = float(inert.find("mass").get("value"))
    i = {a: float(inert.find("inertia").get(a, 0.0)) for a in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
    I = np.array([[i["ixx"], i["ixy"], i["ixz"]], [i["ixy"], i["iyy"], i["iyz"]], [i["ixz"], i["iyz"], i["izz"]]])
    R = rpy_matrix(rpy)
    Rt, pt = T_parent_link[:3, :3], T_parent_link[:3, 3]
    return m, Rt @ (R @ np.zeros(3) + xyz) + pt, Rt @ R @ I @ R.T @ Rt.T


def _set_inertial(link_el, mass, com, inertia):
    old = link_el.find("inertial")
    new = etree.Element("inertial")
    new.text, new.tail = "\n      ", (old.tail if old is not None else "\n  ")
    o = etree.SubElement(new, "origin", xyz=" ".join(_num(v) for v in com), rpy="0 0 0")
    o.tail = "\n      "
    mm = etree.SubElement(new, "mass", value=_num(mass))
    mm.tail = "\n      "
    I = 0.5 * (np.asarray(inertia) + np.asarray(inertia).T)
    ii = etree.SubElement(new, "inertia", ixx=_num(I[0, 0]), ixy=_num(I[0, 1]), ixz=_num(I[0, 2]),
                          iyy=_num(I[1, 1]), iyz=_num(I[1, 2]), izz=_num(I[2, 2]))
    ii.tail = "\n    "
    if old is not None:
        link_el.replace(old, new)
    else:
        link_el.append(new)


def _poses_in_body(root_el, first: str, links: list) -> dict:
    """Pose (4×4) of each link of a body in the frame of its first link (through fixed joints;
    a held moving joint at its zero position as written — the loader's default)."""
    from ..dynamics.transforms import homogeneous, rpy_matrix
    joints = {j.find("child").get("link"): j for j in root_el.findall("joint")}
    want = set(links)
    poses = {first: np.eye(4)}
    changed = True
    while changed:
        changed = False
        for ln in links:
            if ln in poses:
                continue
            j = joints.get(ln)
            parent = j.find("parent").get("link") if j is not None else None
            if parent in poses and parent in want:
                o = j.find("origin")
                xyz = [float(v) for v in (o.get("xyz", "0 0 0").split() if o is not None else [0, 0, 0])]
                rpy = [float(v) for v in (o.get("rpy", "0 0 0").split() if o is not None else [0, 0, 0])]
                poses[ln] = poses[parent] @ homogeneous(rpy_matrix(rpy), np.array(xyz))
                changed = True
    return poses


def identified_urdf(loaded: Loaded, body_params, viscous=None, coulomb=None, note: str = "", offset=None,
                    armature=None) -> str:
    """The user's URDF with identified inertials (``body_params``: per body π in its joint frame,
    = the child link's frame) and friction per coordinate joint (see the module docstring):
    ``<dynamics damping friction>``, and ``offset``/``armature`` as the project's
    ``ledyn:offset``/``ledyn:armature`` attributes of it (``urdf_model.LEDYN_NS``, declared on
    ``<robot>``), which URDF has no tag for and urdfdom and Pinocchio ignore."""
    tree = _parse(loaded.text)
    root = tree.getroot()
    links = {l.get("name"): l for l in root.findall("link")}
    joints = {j.get("name"): j for j in root.findall("joint")}
    zeroed = []
    for b, parts in enumerate(loaded.body_links()):
        m, c, I = body_of_params(body_params[b])
        first = parts[0]
        others = parts[1:]
        rest = np.zeros(10)
        poses = _poses_in_body(root, first, parts) if others else {}
        held_poses_ok = all(o in poses for o in others)
        for o in others:
            if o in poses:
                mo, co, Io = _link_inertial(links[o], poses[o])
                rest += params_of_body(mo, co, Io)
        own = np.asarray(body_params[b]) - rest
        mo, co, Io = body_of_params(own)
        if others and held_poses_ok and _is_physical(mo, co, Io):
            _set_inertial(links[first], mo, co, Io)
        else:
            _set_inertial(links[first], m, c, I)
            for o in others:
                if links[o].find("inertial") is not None:
                    _set_inertial(links[o], 0.0, np.zeros(3), np.zeros((3, 3)))
                    zeroed.append(o)
    coords = [loaded.model.joints[i].name for i in loaded.model.coordinates]
    for k, jn in enumerate(coords):
        j = joints[jn]
        old = j.find("dynamics")
        attrs = {}
        if viscous is not None:
            attrs["damping"] = _num(max(0.0, viscous[k]))
        if coulomb is not None:
            attrs["friction"] = _num(max(0.0, coulomb[k]))
        if offset is not None:
            attrs[f"{{{LEDYN_NS}}}offset"] = _num(offset[k])
        if armature is not None:
            attrs[f"{{{LEDYN_NS}}}armature"] = _num(max(0.0, armature[k]))
        if not attrs:
            continue
        new = etree.Element("dynamics", attrs, nsmap={"ledyn": LEDYN_NS} if offset or armature else None)
        if old is not None:
            new.tail = old.tail
            j.replace(old, new)
        else:
            last = j[-1] if len(j) else None
            new.tail = last.tail if last is not None else "\n  "
            if last is not None:
                last.tail = "\n    "
            j.append(new)
    if offset is not None or armature is not None:      # the declaration once, on <robot>
        etree.cleanup_namespaces(tree, top_nsmap={"ledyn": LEDYN_NS})
    text = note + (f" Links made massless (their mass is in their body's identified inertial): "
                   f"{', '.join(zeroed)}." if zeroed else "")
    if text:
        c = etree.Comment(" " + text.replace("--", "- -") + " ")
        c.tail = "\n  "
        root.insert(0, c)
    return _serialise(tree)


def _serialise(tree) -> str:
    """The document as text, its top-level comments each on a line of their own (the parser keeps
    no whitespace between top-level nodes)."""
    root = tree.getroot()
    before = list(root.itersiblings(preceding=True))[::-1]
    after = list(root.itersiblings())
    parts = [etree.tostring(n, encoding="unicode", with_tail=False) for n in before]
    parts.append(etree.tostring(root, encoding="unicode", with_tail=False))
    parts += [etree.tostring(n, encoding="unicode", with_tail=False) for n in after]
    return "\n".join(parts) + "\n"


def identified_yaml(loaded: Loaded, link_params) -> str:
    """The DH model file with each link's mass, COM and inertia (``link_params``: π in the model's
    link frames) replaced."""
    data = read_model_yaml(loaded.path)
    for jd, p in zip(data["joints"], link_params):
        m, c, I = body_of_params(p)
        jd["link"]["mass"] = float(m)
        jd["link"]["com"] = [float(v) for v in c]
        I = 0.5 * (I + I.T)
        jd["link"]["inertia"] = [float(I[0, 0]), float(I[1, 1]), float(I[2, 2]), float(I[0, 1]),
                                 float(I[0, 2]), float(I[1, 2])]
    data["description"] = (str(data.get("description", "")) + " (inertials identified by ledyn_identify)").strip()
    return yaml.safe_dump(data, sort_keys=False)
