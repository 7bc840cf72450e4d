"""The node with real branching descriptions (example-robot-data): the chain picked by
``tip_link`` (root_link, gravity as parameters), joints off it held at their latest measured
position, a payload in a tool frame; ``~/total`` against Pinocchio with the payload placed there
and the off-chain joints locked where the messages put them. As topic and as parameter.
"""
import textwrap
import time
import warnings

import numpy as np
import pytest
from std_msgs.msg import String

from ledyn_ros.dynamics import load_model
from ledyn_ros.dynamics.errors import ModelWarning
from node_support import Client, NodeProcess, Stamps, init_rclpy, shutdown_rclpy, unique_ns
from test_urdf_robots import payload_on
from urdf_reference import description, pin_parts, rel_err

pytestmark = pytest.mark.timeout(300)
# numba takes from seconds to minutes to compile a whole tree's kernels the first time (see
# benchmarks/bench_trees.py); the wiring is tested on the Python kernels, which give the same
# results bit for bit (test/test_jit.py)
NO_JIT = {"LEDYN_JIT": "off"}

PANDA = description("panda_description/urdf/panda.urdf")
PR2 = description("pr2_description/urdf/pr2.urdf")


@pytest.fixture(scope="module")
def ros():
    init_rclpy()
    yield
    shutdown_rclpy()


def chain(text, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ModelWarning)
        return load_model(text, **kw)


def reference(text, tip, names, q, qd, measured, gravity=(0.0, 0.0, -9.81), payload=None):
    """Pinocchio's total for the chain to ``tip`` with the joints off it locked at ``measured``
    (mimic joints following their master there) and ``payload`` = (frame, mass, com, I) fixed on."""
    held = chain(text, tip=tip, locked={k: v for k, v in measured.items() if k not in names}).locked
    if payload is not None:
        frame, m, com, I = payload
        text = payload_on(text, frame, m, com, I)
    return pin_parts(text, names, q[None], qd[None], np.zeros((1, len(names))), gravity=gravity,
                     held=held)["total"][0]


def answer(client, stamps, names, q, qd):
    t = stamps.fresh()                               # a gap: q̈ restarts at 0
    client.publish_js(names, q, qd, t)
    out = client.wait_outputs(t)
    assert list(out["total"].name) == [n for n in names if n in set(out["total"].name)]
    return np.asarray(out["total"].effort), list(out["total"].name)


def test_panda_chain_from_the_topic_payload_in_a_tool_frame_fingers_measured(ros):
    ns = unique_ns()
    proc = NodeProcess("-p", "model:=robot_description", "-p", "tip_link:=panda_hand_tcp",
                       "-p", "diagnostics_period:=0.2", ns=ns, env=NO_JIT)
    client = Client(ns)
    stamps = Stamps(time.time_ns())
    m = chain(PANDA, tip="panda_hand_tcp")
    arm = m.joint_names
    fingers = ["panda_finger_joint1", "panda_finger_joint2"]
    try:
        client.wait_connected(proc, inputs=("js", "payload", "description"))
        client.pub_description.publish(String(data=PANDA))
        client.wait_diag(lambda v: v["model"] == "panda" and v["joint_names"] == ",".join(arm))
        log = proc.log()
        assert "held off the chain: panda_finger_joint1" in log and "panda_hand" in log
        I = np.array([[0.004, 0.0004, -0.0002], [0.0004, 0.003, 0.0003], [-0.0002, 0.0003, 0.005]])
        com = (0.03, -0.02, 0.08)
        client.publish_payload(1.7, com, I, frame="panda_hand")          # a frame fixed to the hand
        client.wait_diag(lambda v: v["payload_frame"] == "panda_hand")
        names = arm + fingers                                             # as joint_state_publisher has them
        client.warm_up(lambda t: client.publish_js(names, np.zeros(9), np.zeros(9), t), stamps)
        rng = np.random.default_rng(5)
        for opening in (0.0, 0.04, 0.01):
            q, qd = rng.uniform(-1, 1, 7), rng.uniform(-1, 1, 7)
            got, out_names = answer(client, stamps, names, np.r_[q, opening, opening], np.r_[qd, 0.0, 0.0])
            assert out_names == arm                                       # the chain's joints only
            ref = reference(PANDA, "panda_hand_tcp", arm, q, qd, {"panda_finger_joint1": opening},
                            payload=("panda_hand", 1.7, com, I))
            assert rel_err(got, ref) < 1e-9, (opening, got, ref)
        # the arm's joints alone (fingers not measured): the last measured opening stays
        q, qd = rng.uniform(-1, 1, 7), rng.uniform(-1, 1, 7)
        got, _ = answer(client, stamps, arm, q, qd)
        ref = reference(PANDA, "panda_hand_tcp", arm, q, qd, {"panda_finger_joint1": 0.01},
                        payload=("panda_hand", 1.7, com, I))
        assert rel_err(got, ref) < 1e-9
        # a frame not fixed to the hand is refused, listing the accepted ones
        client.publish_payload(1.0, frame="panda_link5")
        client.wait_diag(lambda v: int(v["rejected.payload_frame"]) >= 1)
        assert "accepted: panda_hand_tcp" in proc.log()
        assert proc.alive()
    finally:
        client.close()
        proc.close()


def test_pr2_right_arm_from_the_parameter_root_gravity_and_held_torso_load(ros, tmp_path):
    """PR2 from base_footprint: tip_link picks the right arm (with the torso joint); head and left
    arm are held at the positions joint_states gives; gravity as a parameter."""
    ns = unique_ns()
    g = (0.3, -0.2, -9.7)
    params = tmp_path / "params.yaml"
    params.write_text(f"{ns}/inverse_dynamics:\n  ros__parameters:\n    model: robot_description\n"
                      f"    root_link: base_footprint\n    tip_link: r_gripper_tool_frame\n"
                      f"    gravity: [{g[0]}, {g[1]}, {g[2]}]\n    diagnostics_period: 0.2\n"
                      "    robot_description: |\n" + textwrap.indent(PR2, " " * 6) + "\n")
    proc = NodeProcess("--params-file", str(params), ns=ns, env=NO_JIT)
    client = Client(ns)
    stamps = Stamps(time.time_ns())
    m = chain(PR2, tip="r_gripper_tool_frame")
    arm = m.joint_names
    VMAX = np.array([j.velocity for j in m.joints])
    assert arm[0] == "torso_lift_joint" and len(arm) == 8
    tree = chain(PR2)
    others = [n for n in tree.joint_names if n not in arm]
    try:
        client.wait_connected(proc)
        client.warm_up(lambda t: client.publish_js(tree.joint_names, np.zeros(tree.n), np.zeros(tree.n), t),
                       stamps)
        rng = np.random.default_rng(6)
        for _ in range(2):
            q_all = dict(zip(tree.joint_names, rng.uniform(-0.8, 0.8, tree.n)))
            q_all["torso_lift_joint"] = 0.1
            # within the model's velocity limits (the torso lifts at 0.013 m/s at most): a faster
            # state is refused as implausible (velocity_limit_factor)
            q, qd = np.array([q_all[n] for n in arm]), rng.uniform(-1, 1, 8) * np.minimum(1.0, VMAX)
            measured = {n: q_all[n] for n in others}
            names = others[:5] + arm + others[5:]                         # any order, all the robot's joints
            msg_q = np.array([q_all[n] for n in names])
            msg_qd = np.array([dict(zip(arm, qd)).get(n, 0.0) for n in names])
            got, out_names = answer(client, stamps, names, msg_q, msg_qd)
            assert out_names == arm
            ref = reference(PR2, "r_gripper_tool_frame", arm, q, qd, measured, gravity=g)
            assert rel_err(got, ref) < 1e-9
            zero_held = reference(PR2, "r_gripper_tool_frame", arm, q, qd, {}, gravity=g)
            assert rel_err(got, zero_held) > 1e-6                         # the held positions matter
        assert proc.alive()
    finally:
        client.close()
        proc.close()


def test_whole_tree_needs_every_joint_and_urdf_options_refused_for_yaml_models(ros, tmp_path):
    ns = unique_ns()
    params = tmp_path / "params.yaml"
    params.write_text(f"{ns}/inverse_dynamics:\n  ros__parameters:\n    model: robot_description\n"
                      "    diagnostics_period: 0.2\n    robot_description: |\n" + textwrap.indent(PANDA, " " * 6) + "\n")
    proc = NodeProcess("--params-file", str(params), ns=ns, env=NO_JIT)
    client = Client(ns)
    stamps = Stamps(time.time_ns())
    tree = chain(PANDA)
    try:
        client.wait_connected(proc)
        client.warm_up(lambda t: client.publish_js(tree.joint_names, np.zeros(8), np.zeros(8), t), stamps)
        rng = np.random.default_rng(7)
        q, qd = rng.uniform(-1, 1, 8), rng.uniform(-1, 1, 8)
        got, out_names = answer(client, stamps, tree.joint_names, q, qd)
        assert out_names == tree.joint_names                              # 7 + the finger master
        ref = pin_parts(PANDA, tree.joint_names, q[None], qd[None], np.zeros((1, 8)),
                        mimic={"panda_finger_joint2": ("panda_finger_joint1", 1.0, 0.0)})["total"][0]
        assert rel_err(got, ref) < 1e-9
        t_part = stamps.fresh()
        client.publish_js(tree.joint_names[:7], q[:7], qd[:7], t_part)   # a finger missing: a part, waits
        t = stamps.fresh()                                                # the next state gives it up
        client.publish_js(tree.joint_names, q, qd, t)
        client.wait_outputs(t)
        assert not client.answered(t_part)
        client.wait_diag(lambda v: int(v["rejected.stale_joint"]) >= 1)
    finally:
        client.close()
        proc.close()
    proc = NodeProcess("-p", "model:=puma560", "-p", "tip_link:=link_6", ns=unique_ns())
    try:
        deadline = time.monotonic() + 60
        while proc.alive() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not proc.alive()
        assert "tip_link apply to URDF models only" in proc.log(), proc.log()
    finally:
        proc.close()
