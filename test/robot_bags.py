"""Bags as a robot's own recorder leaves them, written with rosbags (not with this project's
recorder): ``sensor_msgs/JointState`` on ``/joint_states`` and whatever else a robot publishes,
in rosbag2 MCAP, rosbag2 SQLite3 or ROS 1 storage."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from ledyn_ros.bags.stamps import sec_nanosec

STORAGES = ("mcap", "sqlite3", "ros1")
ROS2 = get_typestore(Stores.ROS2_JAZZY)
ROS1 = get_typestore(Stores.ROS1_NOETIC)


def joint_state(store, stamp_ns: int, names, q=None, qd=None, effort=None, frame_id: str = ""):
    T = store.types
    sec, nanosec = sec_nanosec(stamp_ns)
    empty = np.zeros(0)
    # ROS 1's Header has a seq; ROS 2's has not
    header = (T["std_msgs/msg/Header"](seq=0, stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                       frame_id=frame_id)
              if store is ROS1 else
              T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                       frame_id=frame_id))
    return T["sensor_msgs/msg/JointState"](
        header=header, name=list(names),
        position=np.ascontiguousarray(q, float) if q is not None else empty,
        velocity=np.ascontiguousarray(qd, float) if qd is not None else empty,
        effort=np.ascontiguousarray(effort, float) if effort is not None else empty)


def inertia_stamped(store, stamp_ns: int, mass: float, frame_id: str, com=(0.0, 0.0, 0.0)):
    T = store.types
    sec, nanosec = sec_nanosec(stamp_ns)
    kw = dict(stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=frame_id)
    if store is ROS1:
        kw["seq"] = 0
    return T["geometry_msgs/msg/InertiaStamped"](
        header=T["std_msgs/msg/Header"](**kw),
        inertia=T["geometry_msgs/msg/Inertia"](m=float(mass), com=T["geometry_msgs/msg/Vector3"](
            x=float(com[0]), y=float(com[1]), z=float(com[2])), ixx=0.0, ixy=0.0, ixz=0.0, iyy=0.0,
            iyz=0.0, izz=0.0))


def write_bag(path, storage: str, messages) -> Path:
    """``messages``: (topic, type name, message object, log time ns), written in the given order.
    ``path``: a folder for rosbag2, a ``.bag`` file for ROS 1. Returns the path."""
    path = Path(path)
    conns = {}
    if storage == "ros1":
        store, ser = ROS1, ROS1.serialize_ros1
        writer = Writer1(path)
    else:
        store, ser = ROS2, ROS2.serialize_cdr
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=8, storage_plugin=plugin)
    with writer:
        for topic, typ, msg, t in messages:
            c = conns.get(topic)
            if c is None:
                c = conns[topic] = writer.add_connection(topic, typ, typestore=store)
            writer.write(c, int(t), bytes(ser(msg, typ)))
    return path


def sinusoid(n: int, N: int, rate_hz: float = 1000.0, amp=0.8, freq=0.5, t0_ns: int = 1_700_000_000 * 10**9):
    """(stamps ns, q, q̇, q̈) of q_i = 0.3 + amp·sin(2π f_i t + φ_i): a known trajectory."""
    t_ns = t0_ns + (np.arange(N) * (1e9 / rate_hz)).astype(np.int64)
    t = (t_ns - t0_ns) * 1e-9
    w = 2 * np.pi * freq * (1.0 + 0.15 * np.arange(n))
    ph = np.linspace(0, np.pi, n)
    q = 0.3 + amp * np.sin(w * t[:, None] + ph)
    qd = amp * w * np.cos(w * t[:, None] + ph)
    qdd = -amp * w * w * np.sin(w * t[:, None] + ph)
    return t_ns, q, qd, qdd


def joint_states_messages(storage: str, names, t_ns, q, qd=None, effort=None, topic: str = "/joint_states"):
    store = ROS1 if storage == "ros1" else ROS2
    for i in range(len(t_ns)):
        yield (topic, "sensor_msgs/msg/JointState",
               joint_state(store, t_ns[i], names, q[i], None if qd is None else qd[i],
                           None if effort is None else effort[i]),
               int(t_ns[i]) + 200_000)


def main(argv=None) -> int:
    """Write an example robot bag: what ``ros2 bag record /joint_states`` would leave on a PUMA 560
    moving along sinusoids, with efforts measured while it carried ``--effort-payload`` kg."""
    import argparse

    from ledyn_ros.dynamics import load_model, split_torques
    ap = argparse.ArgumentParser(description=main.__doc__.split("\n")[0])
    ap.add_argument("path", help="bag folder (rosbag2) or .bag file (ros1) to create")
    ap.add_argument("--storage", choices=STORAGES, default="mcap")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=500.0, help="Hz")
    ap.add_argument("--model", default="puma560")
    ap.add_argument("--effort-payload", type=float, default=1.0, metavar="KG",
                    help="the load the arm held while its efforts were recorded (0: no effort field)")
    a = ap.parse_args(argv)
    model = load_model(a.model)
    t, q, qd, qdd = sinusoid(model.n, int(a.seconds * a.rate), a.rate)
    effort = None
    if a.effort_payload > 0:
        held = model.with_payload(a.effort_payload, com=(0.0, 0.0, 0.05), payload_model="rigid_body")
        effort = split_torques(held, q, qd, qdd).total
    write_bag(a.path, a.storage, joint_states_messages(a.storage, model.joint_names, t, q, qd, effort))
    print(f"wrote {a.path}: {len(t)} JointState messages on /joint_states ({a.storage})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
