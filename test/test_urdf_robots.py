"""Real robot descriptions as users have them (the pinned example-robot-data wheel) against
Pinocchio: chains chosen by root/tip with the bodies off the chain folded rigidly at their held
positions (Pinocchio: buildReducedModel with those joints locked there), payloads in tool frames,
the tip chosen by default, xacro and byte-order marks, the inertia checks on folded bodies.

Plain pytest, no ROS.
"""
from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from lxml import etree

from urdf_reference import PARTS, description, payload_on, pin_parts, rel_err, states
from ledyn_ros.dynamics import (ModelError, OneState, PayloadError, inertia_matrix, inverse_dynamics, load_model,
                                split_torques)
from ledyn_ros.dynamics.errors import ModelWarning

# (description, root, tip, the moving joints held, with a position for some of them)
CHAINS = {
    "panda": ("panda_description/urdf/panda.urdf", "panda_link0", "panda_hand_tcp",
              {"panda_finger_joint1": 0.03}),
    "ur5": ("ur_description/urdf/ur5_robot.urdf", None, "tool0", {}),
    "kinova": ("kinova_description/robots/kinova.urdf", None, "j2s6s200_end_effector", {}),
    "pr2_right_arm": ("pr2_description/urdf/pr2.urdf", None, "r_gripper_palm_link",
                      {"head_pan_joint": 0.7, "head_tilt_joint": -0.3, "l_shoulder_pan_joint": 0.4,
                       "l_elbow_flex_joint": -1.1, "r_gripper_l_finger_joint": 0.05}),
    "baxter_left_arm": ("baxter_description/urdf/baxter.urdf", None, "left_gripper",
                        {"l_gripper_l_finger_joint": 0.01}),
    "tiago_arm": ("tiago_description/robots/tiago.urdf", None, "arm_tool_link",
                  {"head_1_joint": 0.4, "hand_thumb_joint": 0.5}),
    "talos_left_arm": ("talos_data/robots/talos_full_v2.urdf", None, "gripper_left_base_link",
                       {"arm_right_4_joint": -1.2, "head_2_joint": 0.2, "gripper_left_joint": -0.4}),
    "xarm7": ("xarm_description/urdf/xarm7.urdf", None, None, {}),
}


def load(text, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ModelWarning)
        return load_model(text, **kw)


@pytest.mark.parametrize("robot", sorted(CHAINS))
def test_real_chain_matches_pinocchio_reduced_model(robot):
    rel, root, tip, locked = CHAINS[robot]
    text = description(rel)
    m = load(text, root=root, tip=tip, locked=locked)
    assert set(locked) <= set(m.locked)
    assert all(m.locked[j] == q for j, q in locked.items())
    q, qd, qdd = states(m.n, 12, seed=len(robot))
    ref = pin_parts(text, m.joint_names, q, qd, qdd, held=m.locked)
    s = split_torques(m, q, qd, qdd)
    for p in PARTS:
        assert rel_err(getattr(s, p), ref[p]) < 1e-9, p
    one = split_torques(m, q[0], qd[0], qdd[0])              # the one-state path too
    assert rel_err(one.total, ref["total"][0]) < 1e-9


def test_held_positions_matter_and_are_listed():
    """PR2 torso to right arm: the head and the left arm are folded into the torso at their held
    positions (tens of kg); moving them changes the torso's torque, and the warning lists them."""
    text = description(CHAINS["pr2_right_arm"][0])
    with pytest.warns(ModelWarning, match=r"held rigid and folded.*l_shoulder_pan_joint at 0 \(into 'torso_lift_link'\)"):
        m0 = load_model(text, tip="r_gripper_palm_link")
    m1 = load(text, tip="r_gripper_palm_link", locked={"l_shoulder_lift_joint": 1.0, "l_elbow_flex_joint": -1.5})
    assert m0.joint_names == m1.joint_names and m0.joint_names[0] == "torso_lift_joint"
    assert m0.links[0].mass > 40.0                          # the torso carries the head and the left arm
    assert m1.links[0].mass == m0.links[0].mass
    assert np.abs(m1.links[0].com - m0.links[0].com).max() > 1e-3     # the left arm moved
    q, qd, qdd = states(m0.n, 3, seed=2)
    for m in (m0, m1):
        ref = pin_parts(text, m.joint_names, q, qd, qdd, held=m.locked)
        assert rel_err(split_torques(m, q, qd, qdd).total, ref["total"]) < 1e-9


def test_fingers_are_folded_not_dropped():
    """Panda to its TCP: the fingers (mimic: the second follows the first) are part of the hand."""
    text = description(CHAINS["panda"][0])
    m = load(text, tip="panda_hand_tcp", locked={"panda_finger_joint1": 0.04})
    assert m.locked == {"panda_finger_joint1": 0.04, "panda_finger_joint2": 0.04}
    doc = etree.fromstring(text.encode())
    masses = {el.get("name"): float(el.find("inertial/mass").get("value"))
              for el in doc.findall("link") if el.find("inertial") is not None}
    hand = ("panda_link7", "panda_link8", "panda_hand", "panda_leftfinger", "panda_rightfinger")
    assert masses["panda_leftfinger"] > 0
    assert m.links[-1].mass == pytest.approx(sum(masses.get(n, 0.0) for n in hand), rel=1e-12)


def test_default_tip_ignores_frames_fixed_to_the_root_and_to_the_last_link():
    """UR5: `base` hangs off base_link by a fixed joint, ee_link and tool0 off wrist_3_link: the
    chain is determined; the tip is the last moving link and the others are its payload frames."""
    m = load(description(CHAINS["ur5"][0]))
    assert m.n == 6 and m.links[-1].name == "wrist_3_link"
    assert set(m.payload_frames) == {"wrist_3_link", "ee_link", "tool0"}


# ---- whole trees: no tip ----------------------------------------------------------------------------

TREES = {
    "panda": "panda_description/urdf/panda.urdf",             # the fingers: one mimics the other
    "pr2": "pr2_description/urdf/pr2.urdf",                   # torso, head, two arms, grippers (mimic), casters
    "tiago": "tiago_description/robots/tiago.urdf",
    "talos": "talos_data/robots/talos_full_v2.urdf",          # legs, arms, head, grippers (mimic)
    "baxter": "baxter_description/urdf/baxter.urdf",
}


def mimic_of(m) -> dict:
    """name -> (master name, multiplier, offset) of the model's mimic joints."""
    return {m.joints[i].name: (m.joints[mm[0]].name, mm[1], mm[2]) for i, mm in enumerate(m.mimic or ()) if mm}


@pytest.fixture(scope="module", params=sorted(TREES))
def tree(request):
    text = description(TREES[request.param])
    return request.param, text, load(text)


def test_tree_matches_pinocchio_full_model(tree):
    """No tip: every moving joint below the root; mimic joints follow their master and their
    torque is folded onto it (Pinocchio's full model, projected the same way)."""
    name, text, m = tree
    assert not m.serial and m.locked == {}
    assert all(-1 <= p < i for i, p in enumerate(m.body_parents))          # parents first
    q, qd, qdd = states(m.n, 10, seed=3)
    ref = pin_parts(text, m.joint_names, q, qd, qdd, mimic=mimic_of(m))
    s = split_torques(m, q, qd, qdd)
    assert s.total.shape == (10, m.n)
    for p in PARTS:
        assert rel_err(getattr(s, p), ref[p]) < 1e-9, p
    assert rel_err(inverse_dynamics(m, q, qd, qdd), ref["total"]) < 1e-9
    one = split_torques(m, q[3], qd[3], qdd[3])
    assert one.total.shape == (m.n,)
    for p in PARTS:
        assert rel_err(getattr(one, p), ref[p][3]) < 1e-9, p
    arm = OneState(m)
    assert rel_err(np.array(arm.total(q[4].tolist(), qd[4].tolist(), qdd[4].tolist())), ref["total"][4]) < 1e-9


def test_tree_joint_order_and_mimic_joints():
    m = load(description(TREES["panda"]))
    assert m.joint_names == [f"panda_joint{i}" for i in range(1, 8)] + ["panda_finger_joint1"]
    assert [j.name for j in m.joints][-1] == "panda_finger_joint2"                # a body, not an output
    assert mimic_of(m) == {"panda_finger_joint2": ("panda_finger_joint1", 1.0, 0.0)}
    assert m.body_parents[-2:] == (6, 6)                                         # both fingers on the hand
    pr2 = load(description(TREES["pr2"]))
    names = [j.name for j in pr2.joints]
    # depth first, children in document order: the whole right arm comes before the left one
    assert names.index("r_wrist_roll_joint") < names.index("l_shoulder_pan_joint")
    assert "r_gripper_l_finger_joint" in pr2.joint_names and "r_gripper_r_finger_joint" not in pr2.joint_names


def test_lagrange_euler_refuses_a_tree():
    m = load(description(TREES["panda"]))
    q = np.zeros(m.n)
    with pytest.raises(ModelError, match=r"'panda' is a kinematic tree: the Lagrange-Euler terms are for a "
                                         r"serial arm; use method='ne'") as ei:
        split_torques(m, q, q, q, method="le")
    assert ei.value.field == "method"
    with pytest.raises(ModelError, match="kinematic tree"):
        inertia_matrix(m, q)


def test_mimic_joint_on_the_chain_with_its_master_off_it_is_refused():
    text = description(TREES["panda"])
    with pytest.raises(ModelError, match=r"joint 'panda_finger_joint2'.*mimics joint 'panda_finger_joint1', "
                                         r"which is not a joint of the model"):
        load(text, tip="panda_rightfinger")


def test_floating_base_is_refused_a_fixed_base_is_assumed():
    text = description(TREES["panda"])
    floating = text.replace('<link name="panda_link0">', '<link name="world"/><joint name="float" type="floating">'
                            '<parent link="world"/><child link="panda_link0"/></joint><link name="panda_link0">')
    with pytest.raises(ModelError, match=r"joint 'float'.*floating joint: a fixed base is assumed; give "
                                         r"root='panda_link0'"):
        load(floating)
    assert load(floating, root="panda_link0").n == 8


# ---- payload frames ------------------------------------------------------------------------------


@pytest.mark.parametrize("robot,frame", [("panda", "panda_hand"), ("panda", "panda_hand_tcp"),
                                         ("panda", "panda_link7"), ("ur5", "wrist_3_link"), ("ur5", "ee_link"),
                                         ("kinova", "j2s6s200_link_6"), ("kinova", "j2s6s200_end_effector")])
def test_payload_in_any_frame_fixed_to_the_last_link(robot, frame):
    rel, root, tip, locked = CHAINS[robot]
    text = description(rel)
    m = load(text, root=root, tip=tip, locked=locked)
    I = np.array([[0.004, 0.0004, -0.0002], [0.0004, 0.003, 0.0003], [-0.0002, 0.0003, 0.005]])
    com = (0.03, -0.02, 0.08)
    loaded = m.with_payload(1.7, com=com, inertia=I, frame=frame)
    assert loaded.payload.frame == frame
    q, qd, qdd = states(m.n, 8, seed=9)
    ref = pin_parts(payload_on(text, frame, 1.7, com, I), m.joint_names, q, qd, qdd, held=m.locked)
    s = split_torques(loaded, q, qd, qdd)
    for p in PARTS:
        assert rel_err(getattr(s, p), ref[p]) < 1e-9, p
    assert rel_err(split_torques(m, q, qd, qdd).total, ref["total"]) > 1e-3      # the payload matters


def test_payload_frame_not_fixed_to_the_last_link_is_refused():
    rel, root, tip, locked = CHAINS["panda"]
    m = load(description(rel), root=root, tip=tip)
    for frame in ("panda_link6", "panda_leftfinger", "world", "nonsense"):
        with pytest.raises(PayloadError, match=r"accepted: panda_hand_tcp, .*panda_hand") as ei:
            m.with_payload(1.0, frame=frame)
        assert ei.value.field == "frame" and f"'{frame}'" in str(ei.value)


# ---- xacro, byte-order marks ---------------------------------------------------------------------


@pytest.mark.parametrize("uri", ["http://ros.org/wiki/xacro", "http://www.ros.org/wiki/xacro",
                                 "http://wiki.ros.org/xacro"])
def test_xacro_left_in_is_refused(uri):
    text = description(CHAINS["ur5"][0])
    head = f'<robot xmlns:xacro="{uri}" name="ur5" '
    body = re.sub(r"<robot\s[^>]*>", head + ">", text, count=1)
    assert load(body).n == 6                                 # xacro's output keeps the declaration: fine
    for bad in ('<xacro:property name="pi" value="3.14159"/>', '<xacro:include filename="arm.xacro"/>'):
        with pytest.raises(ModelError, match=r"xacro element: expand with xacro first"):
            load(body.replace("</robot>", bad + "</robot>"))
    with pytest.raises(ModelError, match=r"xacro .*expand with xacro first"):
        load(body.replace('<link name="tool0"', '<link xacro:if="1" name="tool0"'))
    with pytest.raises(ModelError, match=r'name="\$\{pi/2\}"> is xacro.*expand with xacro first'):
        load(body.replace('<link name="tool0"', '<link name="${pi/2}"'))


def test_byte_order_mark_and_blanks_are_still_a_document():
    text = description(CHAINS["ur5"][0])
    ref = load(text)
    for doc in ("\ufeff" + text, "\ufeff\n  " + text, "\n \ufeff" + text, ("\ufeff" + text).encode("utf-8"),
                b"\n" + ("\ufeff" + text).encode("utf-8")):
        m = load(doc)
        assert m.joint_names == ref.joint_names and m.source == "<urdf string>"


# ---- inertia checks on the bodies the dynamics uses ------------------------------------------------


def test_unphysical_part_of_a_physical_body_is_a_warning():
    """PR2's sensor_mount_link (fixed to the torso) breaks the triangle inequality alone; the torso
    body it is part of does not: loaded, with a warning naming the link."""
    with pytest.warns(ModelWarning, match=r"link 'sensor_mount_link' \(part of the rigid body of link "
                                          r"'torso_lift_link'\): its own inertia is not physical"):
        m = load_model(description(CHAINS["pr2_right_arm"][0]), tip="r_gripper_palm_link")
    assert any("sensor_mount_link" in w for w in m.warnings)


def _skewed(text, link, factor):
    """``link``'s izz scaled so that its principal moments break the triangle inequality."""
    pat = re.compile(rf'(<link name="{link}">.*?izz=")([0-9.eE+-]+)(")', flags=re.S)
    return pat.sub(lambda mo: mo.group(1) + repr(float(mo.group(2)) * factor) + mo.group(3), text, count=1)


def test_inertia_tolerance_admits_slightly_off_real_data():
    text = description(CHAINS["ur5"][0])
    m = load(text)
    I = m.links[2].inertia                                    # forearm_link alone is its body
    lam = np.linalg.eigvalsh(I)
    # make izz so large that I_a + I_b = 0.98 I_c (2 % off), like TIAGo's arm_1_link
    ixx, iyy = float(re.search(r'<link name="forearm_link">.*?ixx="([^"]+)"', text, re.S).group(1)), \
        float(re.search(r'<link name="forearm_link">.*?iyy="([^"]+)"', text, re.S).group(1))
    izz = float(re.search(r'<link name="forearm_link">.*?izz="([^"]+)"', text, re.S).group(1))
    bad = _skewed(text, "forearm_link", (ixx + iyy) / 0.98 / izz)
    assert lam.size == 3
    with pytest.raises(ModelError, match=r"link 'forearm_link'.*triangle inequality.*by 2 %") as ei:
        load(bad)
    assert ei.value.field == "inertial/inertia"
    with pytest.raises(ModelError, match=r"more than the inertia tolerance 0.01"):
        load(bad, inertia_tolerance=0.01)
    with pytest.warns(ModelWarning, match=r"link 'forearm_link'.*by 2 %, admitted by inertia_tolerance=0.03"):
        ok = load_model(bad, inertia_tolerance=0.03)
    assert ok.n == 6
    for bad_tol in (-0.1, 1.0, "x", float("nan")):
        with pytest.raises(ModelError, match="inertia_tolerance"):
            load(text, inertia_tolerance=bad_tol)


# ---- held joints: what may be given --------------------------------------------------------------


def test_locked_refuses_what_cannot_be_held():
    rel, root, tip, _ = CHAINS["panda"]
    text = description(rel)
    with pytest.raises(ModelError, match=r"locked: 'nope' is no revolute"):
        load(text, tip=tip, locked={"nope": 0.0})
    with pytest.raises(ModelError, match=r"joint 'panda_joint3'.*is a joint of the model"):
        load(text, tip=tip, locked={"panda_joint3": 0.0})
    with pytest.raises(ModelError, match=r"joint 'panda_finger_joint2'.*mimics joint 'panda_finger_joint1'"):
        load(text, tip=tip, locked={"panda_finger_joint2": 0.01})
    with pytest.raises(ModelError, match=r"joint 'panda_finger_joint1'.*must be finite"):
        load(text, tip=tip, locked={"panda_finger_joint1": float("inf")})


def test_payload_on_any_link_of_a_tree():
    """PR2's whole tree with a payload in the left gripper's tool frame (not its last link):
    against Pinocchio with the payload fixed there."""
    text = description(TREES["pr2"])
    m = load(text)
    assert "l_gripper_tool_frame" in m.payload_frames and "r_gripper_tool_frame" in m.payload_frames
    I = np.diag([0.002, 0.003, 0.004])
    loaded = m.with_payload(2.0, com=(0.05, 0.0, 0.01), inertia=I, frame="l_gripper_tool_frame")
    assert loaded.payload_index != len(loaded.links) - 1
    q, qd, qdd = states(m.n, 4, seed=5)
    ref = pin_parts(payload_on(text, "l_gripper_tool_frame", 2.0, (0.05, 0.0, 0.01), I), m.joint_names, q, qd, qdd,
                    mimic=mimic_of(m))
    for p in PARTS:
        assert rel_err(getattr(split_torques(loaded, q, qd, qdd), p), ref[p]) < 1e-9, p
    assert rel_err(split_torques(m, q, qd, qdd).total, ref["total"]) > 1e-4
    # another payload on the same link shares the kernel; the bare model's differs (last link symbolic)
    from ledyn_ros.dynamics.newton_euler import kernels
    again = m.with_payload(0.5, frame="l_gripper_palm_link")
    assert kernels(again).split is kernels(loaded).split
    assert kernels(m).split is not kernels(loaded).split


def test_held_chain_on_the_tree_equals_the_folded_chain():
    """The node's way to follow held joints that move: the tree's kernel with the chain's state
    and the held joints at their positions (zero velocity) equals the chain folded there."""
    from ledyn_ros.dynamics.held import HeldChain
    text = description(CHAINS["pr2_right_arm"][0])
    tree = load(text)
    q, qd, qdd = states(8, 3, seed=21)
    for held in ({}, {"l_shoulder_lift_joint": 0.8, "head_pan_joint": -0.4, "r_gripper_l_finger_joint": 0.3}):
        chain = load(text, tip="r_gripper_palm_link", locked=held)
        arm = HeldChain(load(text, tip="r_gripper_palm_link"), tree)
        assert set(arm.held_names) == set(tree.joint_names) - set(chain.joint_names)
        arm.hold(list(held.items()) + [("no_such_joint", 1.0), ("l_elbow_flex_joint", float("nan"))])
        assert all(arm.held()[j] == v for j, v in held.items())
        for k in range(3):
            ref = split_torques(chain, q[k], qd[k], qdd[k])
            parts = arm.split(q[k].tolist(), qd[k].tolist(), qdd[k].tolist())
            for p in PARTS:
                assert rel_err(np.array(getattr(parts, p)), getattr(ref, p)) < 1e-9, p
            assert rel_err(np.array(arm.total(q[k].tolist(), qd[k].tolist(), qdd[k].tolist())), ref.total) < 1e-9


def test_paper_payload_on_a_held_chain():
    """The node's eq. 18 on a chain that holds joints: the same load as a rigid body on the tree."""
    from ledyn_ros.dynamics.held import HeldChain, paper_payload_as_rigid
    text = description(CHAINS["panda"][0])
    chain, tree = load(text, tip="panda_hand_tcp"), load(text)
    paper = chain.with_payload(2.0, payload_model="paper")
    com, I = paper_payload_as_rigid(chain, 2.0)
    np.testing.assert_allclose(chain.with_payload(2.0, com=com, inertia=I).links[-1].J, paper.links[-1].J,
                               rtol=0, atol=1e-14)
    arm = HeldChain(paper, tree.with_payload(2.0, com=com, inertia=I, frame="panda_hand_tcp"))
    q, qd, qdd = states(7, 3, seed=4)
    for k in range(3):
        ref = split_torques(paper, q[k], qd[k], qdd[k]).total
        assert rel_err(np.array(arm.total(q[k].tolist(), qd[k].tolist(), qdd[k].tolist())), ref) < 1e-9


# ---- the robot tables of README.md and doc/urdf.md -------------------------------------------------

ROOT = Path(__file__).resolve().parents[1]
_ROW = re.compile(r"^\| `([^`]+)` \|\s*([^|]*?)\s*\| (.*) \|$")


def robot_rows():
    rows = []
    for doc in ("README.md", "doc/urdf.md"):
        text = (ROOT / doc).read_text()
        blocks = re.findall(r"<!-- robots:.*?-->\n(.*?)<!-- end robots -->", text, flags=re.S)
        assert blocks, f"{doc} has no robot table"
        for block in blocks:
            rows += [(doc,) + _ROW.match(line).groups() for line in block.splitlines()
                     if line.startswith("| `")]
    return rows


def test_robot_tables_are_what_loading_gives():
    """Each row of the tables, loaded as it says: the kind, the joints, the tip, the held joints,
    or the refusal; each model that loads against Pinocchio (mimic projected, held joints locked)."""
    rows = robot_rows()
    assert len(rows) >= 20
    for doc, rel, opts, result in rows:
        kw = eval(f"dict({opts.strip().strip('`')})")
        text = description(rel)
        where = f"{doc}: {rel} {opts}"
        if result.startswith("refused: "):
            with pytest.raises(ModelError, match=result[len("refused: "):]):
                load(text, **kw)
            continue
        m = load(text, **kw)
        mo = re.match(r"(chain|tree), (\d+) joints(?: to `([^`]+)`)?(?: \((\d+) (?:with|held))?", result)
        assert mo, where
        kind, n, tip, extra = mo.groups()
        assert (m.parents is not None) == (kind == "tree") and m.n == int(n), where
        if tip:
            assert m.payload_frames[0] == tip, where
        if extra and kind == "tree":
            assert len(m.joints) == int(extra), where
        if extra and kind == "chain":
            assert len(m.locked) == int(extra), where
        q, qd, qdd = states(m.n, 2, seed=1)
        ref = pin_parts(text, m.joint_names, q, qd, qdd, held=m.locked, mimic=mimic_of(m))
        assert rel_err(split_torques(m, q, qd, qdd).total, ref["total"]) < 1e-9, where
