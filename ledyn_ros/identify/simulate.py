"""Truth bags: a robot whose true parameters only the caller knows, its measured motion, as a bag.

    python -m ledyn_ros.identify.simulate --model arm.urdf --tip-link tool0 --out bags/truth_run \\
        --truth-out truth.urdf --nominal-out nominal.urdf --seconds 30 --noise 0.3

The truth is the description with every link's inertial perturbed (mass, COM, inertia about the
COM each scaled by 1 + U(−p, p), ``--perturb`` p = 0.3; physical by construction) and viscous and
Coulomb friction on every joint (seeded); the nominal is the description as given, or with every
``<inertial>`` removed (``--strip-inertials``: what a description made for motion planning looks
like). The motion is a Fourier excitation (``excitation.random_trajectory``, or the optimised one
with ``--optimise``) within the joint limits, sampled at ``--rate`` Hz with a little stamp jitter;
the effort is the truth's torque — the core's inverse dynamics (eq. 2) plus the friction
f_v q̇ + f_c sign(q̇) — plus white noise of ``--noise`` N·m. An optional payload (``--payload-mass``,
``--payload-com``) rides on the tip frame. The bag is written with rosbags as ``ros2 bag record``
writes one (rosbag2, MCAP or SQLite3: ``--storage``), ``sensor_msgs/msg/JointState`` on
``/joint_states`` with the joints in reversed order and an extra joint the model does not have.
"""
from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

import numpy as np
from lxml import etree

from ..bags.stamps import sec_nanosec
from ..dynamics.urdf_model import LEDYN_NS
from .model_io import _num, _parse, load_for_identification

EXTRA_JOINT = "gripper_extra_joint"      # a joint in the bag that the model does not have


def perturbed(text: str, amount: float = 0.3, seed: int = 0, viscous=(0.5, 3.0), coulomb=(0.5, 3.0),
              friction_joints=None, offset=None, armature=None) -> str:
    """The truth: every link's inertial perturbed by up to ±``amount`` (mass, each COM component,
    the inertia about the COM as a whole) and ``<dynamics>`` with friction drawn from the ranges on
    every moving joint (or those in ``friction_joints``); with ``offset`` or ``armature`` ranges
    also a constant torque and a rotor inertia (``ledyn:offset``, ``ledyn:armature``), drawn after
    the rest (the other values are those of the same seed without them)."""
    rng = np.random.default_rng(seed)
    tree = _parse(text)
    root = tree.getroot()
    for link in root.findall("link"):
        inert = link.find("inertial")
        if inert is None:
            continue
        m = inert.find("mass")
        if float(m.get("value")) <= 0:
            continue
        m.set("value", _num(float(m.get("value")) * (1 + rng.uniform(-amount, amount))))
        o = inert.find("origin")
        if o is None:
            o = etree.SubElement(inert, "origin", xyz="0 0 0")
        xyz = np.array([float(v) for v in o.get("xyz", "0 0 0").split()])
        xyz = xyz * (1 + rng.uniform(-amount, amount, 3)) + rng.uniform(-0.01, 0.01, 3)
        o.set("xyz", " ".join(_num(v) for v in xyz))
        ii = inert.find("inertia")
        f = 1 + rng.uniform(-amount, amount)
        for a in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
            ii.set(a, _num(float(ii.get(a, "0")) * f))
    for j in root.findall("joint"):
        if j.get("type") not in ("revolute", "continuous", "prismatic") or j.find("mimic") is not None:
            continue
        if friction_joints is not None and j.get("name") not in friction_joints:
            continue
        for d in j.findall("dynamics"):
            j.remove(d)
        etree.SubElement(j, "dynamics", damping=_num(rng.uniform(*viscous)), friction=_num(rng.uniform(*coulomb)))
    if offset is not None or armature is not None:
        extra = np.random.default_rng(seed + 1)
        for d in root.iter("dynamics"):
            for name, span in (("offset", offset), ("armature", armature)):
                if span is not None:
                    d.set(f"{{{LEDYN_NS}}}{name}", _num(extra.uniform(*span)))
        etree.cleanup_namespaces(tree, top_nsmap={"ledyn": LEDYN_NS})
    return etree.tostring(tree, encoding="unicode")


def stripped(text: str) -> str:
    """The description with every ``<inertial>`` and ``<dynamics>`` removed."""
    tree = _parse(text)
    for link in tree.getroot().findall("link"):
        for el in link.findall("inertial"):
            link.remove(el)
    for j in tree.getroot().findall("joint"):
        for el in j.findall("dynamics"):
            j.remove(el)
    return etree.tostring(tree, encoding="unicode")


def measured(model, traj, seconds: float, rate: float = 1000.0, noise: float = 0.3, seed: int = 0,
             t0_ns: int = 1_767_225_600 * 10**9, jitter: float = 0.05):
    """(stamps ns, q, q̇, τ measured, τ true) of ``traj`` on ``model`` (its friction included)."""
    from ..dynamics import inverse_dynamics
    rng = np.random.default_rng(seed + 7)
    N = int(round(seconds * rate))
    dt = 1.0 / rate
    t = np.arange(N) * dt + rng.uniform(-jitter, jitter, N) * dt
    t[0] = 0.0
    q, qd, qdd = traj.at(t)
    tau = np.empty_like(q)
    for lo in range(0, N, 50_000):
        hi = min(N, lo + 50_000)
        tau[lo:hi] = inverse_dynamics(model, q[lo:hi], qd[lo:hi], qdd[lo:hi])
    tau += model.friction_torque(qd, qdd=qdd)
    t_ns = t0_ns + np.round(t * 1e9).astype(np.int64)
    return t_ns, q, qd, tau + rng.normal(0.0, noise, tau.shape), tau


def write_joint_states(path, t_ns, names, q, qd, effort, storage: str = "mcap", reorder: bool = True,
                       extra: bool = True, topic: str = "/joint_states", with_effort: bool = True) -> Path:
    """A rosbag2 bag (``storage`` "mcap" or "sqlite3") of JointState messages as a robot's
    driver publishes them and ``ros2 bag record`` stores them: joints in reversed order
    (``reorder``), one more joint than the model (``extra``). Written to a temporary name, then
    renamed (an existing ``path`` is an error)."""
    return write_joint_state_parts(path, names, [(t_ns, q, qd, effort)], storage, reorder, extra, topic, with_effort)


def write_joint_state_parts(path, names, parts, storage: str = "mcap", reorder: bool = True, extra: bool = True,
                            topic: str = "/joint_states", with_effort: bool = True) -> Path:
    """``write_joint_states`` of the motion in ``parts``, an iterable of (t_ns, q, q̇, effort)
    made one after another (a long bag without its whole motion in memory)."""
    import os
    import shutil
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    path = Path(path)
    if path.exists():
        raise FileExistsError(f"{path} exists")
    path.parent.mkdir(parents=True, exist_ok=True)
    import tempfile
    holder = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    tmp = holder / path.name          # rosbags names the data file after its folder
    order = list(range(len(names)))[::-1] if reorder else list(range(len(names)))
    out_names = [names[i] for i in order] + ([EXTRA_JOINT] if extra else [])
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    typ = "sensor_msgs/msg/JointState"
    try:
        with Writer(tmp, version=8, storage_plugin=plugin) as w:
            conn = w.add_connection(topic, typ, typestore=store)
            for t_ns, q, qd, effort in parts:
                for k in range(len(t_ns)):
                    sec, nsec = sec_nanosec(int(t_ns[k]))
                    pos = [q[k, i] for i in order] + ([0.01] if extra else [])
                    vel = [qd[k, i] for i in order] + ([0.0] if extra else [])
                    eff = ([effort[k, i] for i in order] + ([0.0] if extra else [])) if with_effort else []
                    msg = T[typ](header=T["std_msgs/msg/Header"](
                                     stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=""),
                                 name=out_names, position=np.array(pos, float), velocity=np.array(vel, float),
                                 effort=np.array(eff, float))
                    w.write(conn, int(t_ns[k]), bytes(store.serialize_cdr(msg, typ)))
        os.replace(tmp, path)
    finally:
        shutil.rmtree(holder, ignore_errors=True)
    return path


def example_text(rel: str) -> str:
    """A description shipped by the ``example-robot-data`` wheel (a test and demo dependency)."""
    import importlib.metadata
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        raise OSError("--example needs the example-robot-data wheel (pip install example-robot-data)") from None
    path = Path(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")) / rel
    if not path.is_file():
        raise OSError(f"no description {rel} in example-robot-data")
    return path.read_text()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m ledyn_ros.identify.simulate", description=__doc__.split("\n\n")[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--model", help="the description (URDF path)")
    src.add_argument("--example", metavar="REL", help="a description of the example-robot-data wheel, e.g. "
                                                      "ur_description/urdf/ur5_robot.urdf (if it is installed)")
    ap.add_argument("--root-link")
    ap.add_argument("--tip-link")
    ap.add_argument("--out", action="append", default=[],
                    help="bag folder to write (repeat for more bags; none: only --truth-out/--nominal-out)")
    ap.add_argument("--truth-out", help="write the truth URDF here")
    ap.add_argument("--nominal-out", help="write the nominal URDF here")
    ap.add_argument("--strip-inertials", action="store_true", help="the nominal has no <inertial> at all")
    ap.add_argument("--perturb", type=float, default=0.3)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--noise", type=float, default=0.3, help="torque noise, N·m (std)")
    ap.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--optimise", action="store_true", help="optimise the excitation (slower)")
    ap.add_argument("--payload-mass", type=float, default=0.0)
    ap.add_argument("--payload-com", type=float, nargs=3, default=(0.0, 0.0, 0.05))
    ap.add_argument("--no-effort", action="store_true", help="leave JointState.effort empty")
    args = ap.parse_args(argv)
    if not (args.out or args.truth_out or args.nominal_out):
        ap.error("nothing to write: give --out BAG, --truth-out or --nominal-out")
    try:
        text = Path(args.model).read_text() if args.model else example_text(args.example)
        truth_text = perturbed(text, args.perturb, args.seed)
        nominal_text = stripped(text) if args.strip_inertials else text
        truth, _ = load_for_identification(truth_text, args.root_link, args.tip_link)
        if args.payload_mass > 0:
            truth = truth.with_payload(args.payload_mass, com=args.payload_com,
                                       inertia=np.diag([2e-3, 2e-3, 1e-3]) * args.payload_mass)
        from .base import base_parameters
        from .excitation import optimise, random_trajectory
        from .regressor import Regressor
        for k, out in enumerate(args.out):
            if args.optimise:
                reg = Regressor(truth)
                traj, cond = optimise(reg, base_parameters(reg), seed=args.seed + k)
                print(f"excitation: condition number {cond:.4g}")
            else:
                traj = random_trajectory(truth, seed=args.seed + 100 * k + 1)
            t_ns, q, qd, tau, _ = measured(truth, traj, args.seconds, args.rate, args.noise, args.seed + k)
            write_joint_states(out, t_ns, truth.joint_names, q, qd, tau, storage=args.storage,
                               with_effort=not args.no_effort)
            print(f"wrote {out}: {len(t_ns)} joint states, {args.seconds:g} s at {args.rate:g} Hz")
        for dest, body in ((args.truth_out, truth_text), (args.nominal_out, nominal_text)):
            if dest:
                Path(dest).write_text(body)
    except (OSError, ValueError) as exc:
        print(f"simulate: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
