"""Issue 18: a recorded payload is taken in its ``header.frame_id``, as the node takes it.

A rosbags-written JointState bag of a UR5 (example-robot-data's URDF) whose payload is given in
``tool0``, a frame fixed to the last moving link with a rotation and an offset: the split the
offline analysis computes equals Pinocchio's with the payload as a body fixed on ``tool0``. A
payload in a frame not fixed to the last link ("world"), or one the model refuses, is counted by
the node's reason and the payload before it stays in effect.
"""
from __future__ import annotations

import numpy as np
import pytest

import robot_bags as rb
from urdf_reference import description, payload_on, pin_parts, rel_err
from ledyn_ros.analysis import cli
from ledyn_ros.analysis.bag_tables import Recompute, RunAnalysis
from ledyn_ros.pipeline.payload import payload_frames
from ledyn_ros.analysis.states import StatesAnalysis
from ledyn_ros.bags.stamps import sec_nanosec
from ledyn_ros.dynamics import load_model, split_torques

TEXT = description("ur_description/urdf/ur5_robot.urdf")
UR5 = load_model(TEXT)                 # last link wrist_3_link; tool0 is fixed to it, turned and offset
COM = (0.03, -0.02, 0.08)
I = np.array([[0.004, 0.0004, -0.0002], [0.0004, 0.003, 0.0003], [-0.0002, 0.0003, 0.005]])


def inertia_msg(stamp_ns, mass, frame, com=COM, inertia=I):
    T = rb.ROS2.types
    sec, nanosec = sec_nanosec(stamp_ns)
    return T["geometry_msgs/msg/InertiaStamped"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                        frame_id=frame),
        inertia=T["geometry_msgs/msg/Inertia"](
            m=float(mass), com=T["geometry_msgs/msg/Vector3"](x=com[0], y=com[1], z=com[2]),
            ixx=float(inertia[0][0]), ixy=float(inertia[0][1]), ixz=float(inertia[0][2]),
            iyy=float(inertia[1][1]), iyz=float(inertia[1][2]), izz=float(inertia[2][2])))


def test_tool0_is_fixed_to_the_last_link_off_its_origin():
    k, T = UR5.frame_pose("tool0")
    assert "tool0" in payload_frames(UR5) and k == UR5.n - 1
    assert not np.allclose(T[:3, :3], np.eye(3)) and np.linalg.norm(T[:3, 3]) > 0.05


def test_a_recorded_payload_in_a_tool_frame_is_transformed_as_the_node_does(tmp_path):
    N = 600
    t, q, qd, _ = rb.sinusoid(UR5.n, N)
    msgs = list(rb.joint_states_messages("mcap", UR5.joint_names, t, q, qd))
    extra = [(100, inertia_msg(t[100], 1.7, "tool0")),
             (300, inertia_msg(t[300], 3.0, "world")),                     # not fixed to the last link
             (400, inertia_msg(t[400], 1.0, "tool0", inertia=-I))]         # not a physical body
    for i, m in sorted(extra, key=lambda e: -e[0]):
        msgs.insert(i, ("/payload", "geometry_msgs/msg/InertiaStamped", m, int(t[i])))
    bag = rb.write_bag(tmp_path / "ur5_tool0", "mcap", msgs)
    got = []

    def rows(source, stamps, q, qd, qdd, inertial, coriolis, gravity, total, err, loads, **kw):
        got.append((stamps, q, qd, qdd, inertial, coriolis, gravity, total, loads))

    states = StatesAnalysis(UR5, "rigid_body", rows=rows)
    cli.analyse_bag(bag, progress=False, states=states)
    res = states.result()
    assert res.rejected == {"payload_frame": 1, "payload_inertia": 1}
    assert res.payloads_seen == [1.7]
    stamps, q_, qd_, qdd_, *parts, loads = (np.concatenate(x) for x in zip(*got))
    loaded = loads == 1.7
    assert loaded.sum() > 400 and (~loaded).sum() > 50 and set(np.unique(loads)) == {0.0, 1.7}
    assert stamps[loaded].min() >= t[100]          # the payload holds from its message on, the
    # refused ones changed nothing: Pinocchio with the payload as a body fixed on tool0
    ref = pin_parts(payload_on(TEXT, "tool0", 1.7, COM, I), UR5.joint_names, q_[loaded], qd_[loaded], qdd_[loaded])
    for name, got_part in zip(("inertial", "coriolis", "gravity", "total"), parts):
        assert rel_err(got_part[loaded], ref[name]) < 1e-9, name
    # ... and not as if the payload were given in the last link's own frame (the frame matters)
    wrong = split_torques(UR5.with_payload(1.7, com=COM, inertia=I), q_[loaded], qd_[loaded], qdd_[loaded])
    assert rel_err(wrong.total, ref["total"]) > 1e-4


def test_the_recomputed_split_takes_the_recorded_frame_and_counts_a_bad_one():
    from ledyn_ros.ros.conversions import payload_msg
    re = Recompute("ur5", "rigid_body", model=UR5)
    run = RunAnalysis(recompute=re)
    run.feed("payload", payload_msg(1.7, COM, I, frame_id="tool0"))
    assert run.payload[3] == "tool0"
    q, qd, qdd = (np.random.default_rng(4).uniform(-1, 1, (5, UR5.n)) for _ in range(3))
    m = re.model_for(run.payload)
    ref = pin_parts(payload_on(TEXT, "tool0", 1.7, COM, I), UR5.joint_names, q, qd, qdd)
    assert rel_err(split_torques(m, q, qd, qdd).total, ref["total"]) < 1e-9
    run.feed("payload", payload_msg(2.0, frame_id="base_link"))             # refused: 1.7 kg stays
    run.feed("payload", payload_msg(2.0, frame_id="base_link"), owned=False)  # context: not counted
    run.feed("payload", payload_msg(-1.0, frame_id="tool0"))                 # refused: a negative mass
    assert run.payload[0] == 1.7 and run.result().payload_rejected == {"payload_frame": 1, "payload_mass": 1}
    assert run.result().payloads_seen == [1.7]


@pytest.mark.parametrize("frame", ["", "wrist_3_link"])
def test_the_last_links_frame_and_an_empty_frame_id_are_the_same(frame):
    states = StatesAnalysis(UR5, "rigid_body")
    p = (1.7, COM, tuple(I.ravel()), frame)
    q, qd, qdd = (np.random.default_rng(5).uniform(-1, 1, (5, UR5.n)) for _ in range(3))
    want = split_torques(UR5.with_payload(1.7, com=COM, inertia=I), q, qd, qdd).total
    assert np.array_equal(split_torques(states.model_for(p), q, qd, qdd).total, want)


def test_payload_reasons_are_the_nodes():
    from ledyn_ros.dynamics import PayloadError
    from ledyn_ros.pipeline.payload import payload_reason
    from ledyn_ros.pipeline.reasons import Reason
    for fld, want in (("mass", "payload_mass"), ("com", "payload_non_finite"), ("payload_model", "payload_model"),
                      ("inertia", "payload_inertia"), ("frame", "payload_inertia"), (None, "payload_inertia")):
        exc = PayloadError("x", field=fld)
        assert exc.reason == want and payload_reason(exc) is Reason(want)
