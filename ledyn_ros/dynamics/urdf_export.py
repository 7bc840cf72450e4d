"""URDF export of a model, so that other tools (Pinocchio, MuJoCo, RViz) load the very same arm.

URDF joints move their child link at the joint origin, with nothing after the motion, while a DH
link matrix is pre · motion · post. The export therefore puts each URDF link frame at the joint's
own frame (after the motion, before ``post``), writes the link's inertial with its origin and
rotation taken through ``post``, and starts the next joint's origin with that ``post``. A massless
``<last link>_frame`` link, fixed to the last one, is the model's own last link frame: the hand,
where payloads attach. The dynamics are exactly those of the model without its payload.
"""
from __future__ import annotations

import argparse
import sys
from xml.sax.saxutils import quoteattr

import numpy as np

from .transforms import axis_motion, matrix_rpy
from .urdf_model import LEDYN_DYNAMICS, LEDYN_NS

BASE_LINK = "base_link"


def _unique(name: str, taken) -> str:
    while name in taken:
        name += "_"
    return name


def base_link_name(model) -> str:
    """``base_link``, unless a model link is called that (then with underscores appended)."""
    return _unique(BASE_LINK, set(model.link_names))


def hand_frame_name(model) -> str:
    """The massless link fixed at the model's last link frame (the hand), unique in the URDF."""
    return _unique(f"{model.links[-1].name}_frame", set(model.link_names) | {base_link_name(model)})


def payload_message_frames(model) -> tuple:
    """The ``header.frame_id`` values a payload message may have for ``model`` (the node's
    ``payload`` topic, the offline analysis' recorded payloads): a URDF model's frames fixed to its
    last moving link (``payload_frames``); a YAML model's last link and its hand frame."""
    return model.payload_frames if model.frames else (model.links[-1].name, hand_frame_name(model))


def _num(x) -> str:
    """Shortest text that reads back as the same double."""
    return repr(float(x))


def _origin(T) -> str:
    xyz = " ".join(_num(v) for v in np.asarray(T)[:3, 3])
    rpy = " ".join(_num(v) for v in matrix_rpy(np.asarray(T)[:3, :3]))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def to_urdf(model) -> str:
    """The URDF of ``model`` without its payload, joints and links named as the model names them."""
    links = model.bare_links
    base = base_link_name(model)
    note = f"exported by ledyn_ros from {model.source} ({model.convention} kinematics)"
    note = note.replace("--", "- -").rstrip("-")          # '--' may not appear in an XML comment
    extra = any(j.torque_offset or j.armature for j in model.joints)
    ns = f' xmlns:ledyn="{LEDYN_NS}"' if extra else ""
    out = ['<?xml version="1.0"?>', f"<robot name={quoteattr(model.name)}{ns}>",
           f"  <!-- {note} -->",
           f"  <link name={quoteattr(base)}/>"]
    prev_link, prev_post = base, np.eye(4)
    for joint, link in zip(model.joints, links):
        origin = prev_post @ joint.pre @ axis_motion(joint.axis, joint.prismatic, joint.offset)
        # "revolute", never "continuous": tools give a continuous joint two configuration
        # coordinates (cos, sin), and every tool should see the model's n coordinates.
        jtype = "prismatic" if joint.prismatic else "revolute"
        axis = " ".join(_num(v) for v in joint.axis)
        out.append(f"  <joint name={quoteattr(joint.name)} type=\"{jtype}\">")
        out.append(f"    <parent link={quoteattr(prev_link)}/>")
        out.append(f"    <child link={quoteattr(link.name)}/>")
        out.append(f"    {_origin(origin)}")
        out.append(f'    <axis xyz="{axis}"/>')
        # URDF requires limits; where the model has none these are placeholders (no dynamics effect)
        default = 10.0 if joint.prismatic else 2 * np.pi
        lo = _num(joint.lower if np.isfinite(joint.lower) else -default)
        hi = _num(joint.upper if np.isfinite(joint.upper) else default)
        eff = _num(joint.effort if np.isfinite(joint.effort) else 1e4)
        vel = _num(joint.velocity if np.isfinite(joint.velocity) else 1e2)
        out.append(f'    <limit lower="{lo}" upper="{hi}" effort="{eff}" velocity="{vel}"/>')
        if joint.damping or joint.friction or joint.torque_offset or joint.armature:   # as it was read
            more = "".join(f' ledyn:{a}="{_num(getattr(joint, f))}"' for a, f in LEDYN_DYNAMICS.items()
                           if getattr(joint, f))
            out.append(f'    <dynamics damping="{_num(joint.damping)}" friction="{_num(joint.friction)}"{more}/>')
        out.append("  </joint>")
        # the inertial frame: the model's link frame (post) shifted to the COM
        T_in = joint.post.copy()
        T_in[:3, 3] = joint.post[:3, :3] @ link.com + joint.post[:3, 3]
        I = link.inertia
        out.append(f"  <link name={quoteattr(link.name)}>")
        out.append("    <inertial>")
        out.append(f"      {_origin(T_in)}")
        out.append(f'      <mass value="{_num(link.mass)}"/>')
        out.append(f'      <inertia ixx="{_num(I[0, 0])}" ixy="{_num(I[0, 1])}" ixz="{_num(I[0, 2])}" '
                   f'iyy="{_num(I[1, 1])}" iyz="{_num(I[1, 2])}" izz="{_num(I[2, 2])}"/>')
        out.append("    </inertial>")
        out.append("  </link>")
        prev_link, prev_post = link.name, joint.post
    out.append(f"  <joint name={quoteattr(hand_frame_name(model) + '_joint')} type=\"fixed\">")
    out.append(f"    <parent link={quoteattr(prev_link)}/>")
    out.append(f"    <child link={quoteattr(hand_frame_name(model))}/>")
    out.append(f"    {_origin(prev_post)}")
    out.append("  </joint>")
    out.append(f"  <link name={quoteattr(hand_frame_name(model))}/>")
    out.append("</robot>")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    from .errors import LedynError
    from .loader import load_model

    ap = argparse.ArgumentParser(prog="ledyn_urdf", description="Print the URDF of a ledyn_ros model.")
    ap.add_argument("model", help="model name (e.g. puma560) or path to a YAML/URDF model")
    ap.add_argument("-o", "--output", help="write to this file instead of stdout")
    args = ap.parse_args(argv)
    try:
        text = to_urdf(load_model(args.model))
    except LedynError as exc:
        print(f"ledyn_urdf: {exc}", file=sys.stderr)
        return 2
    if args.output:
        with open(args.output, "w") as fh:
            fh.write(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
