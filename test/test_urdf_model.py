"""URDF models: round trip of the exported arms, a non-DH arm against Pinocchio, refusals.

Plain pytest, no ROS. Pinocchio (``pin``) loads the same URDF strings through urdfdom, independently
of yourdfpy and of this package's kinematics and dynamics.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from urdf_reference import pin_parts
from ledyn_ros.dynamics import ModelError, inertia_matrix, load_model, split_torques
from ledyn_ros.dynamics.errors import ModelWarning
from ledyn_ros.dynamics.model import pseudo_inertia
from ledyn_ros.dynamics.urdf_export import hand_frame_name, to_urdf
from ledyn_ros.dynamics.urdf_model import model_from_urdf

PARTS = ("inertial", "coriolis", "gravity", "total")
G = (0.0, 0.0, -9.81)


def rel_err(a, b) -> float:
    """max over states of ‖a − b‖∞ / ‖b‖∞."""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    scale = np.maximum(np.abs(b).max(axis=1), 1e-300)
    return float((np.abs(a - b).max(axis=1) / scale).max())


def states(n, N, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.5, 1.5, (N, n)), rng.uniform(-2.0, 2.0, (N, n)), rng.uniform(-3.0, 3.0, (N, n))


# ---- an arm with no DH structure, written for these tests ------------------------------------
# Axes along y, (1,1,0)/√2, an oblique prismatic, an oblique continuous joint and -z; rpy on every
# joint origin; inertial origins with offsets and rotations; full tensors with products of inertia;
# massive links fixed to the base (they must not count), a massive link fixed in the middle of the
# chain (elbow_housing), one fixed off the chain (camera) and one fixed at the tip (flange), and a
# massless tool0 at the very end. Visuals, collisions, meshes and plugins must be ignored.


def inertial(xyz, rpy, mass, ixx, ixy, ixz, iyy, iyz, izz):
    return (f'<inertial><origin xyz="{xyz}" rpy="{rpy}"/><mass value="{mass}"/>'
            f'<inertia ixx="{ixx}" ixy="{ixy}" ixz="{ixz}" iyy="{iyy}" iyz="{iyz}" izz="{izz}"/></inertial>')


ARM_BODY = f"""
  <link name="base_link">
    {inertial("0 0 0.05", "0 0 0", 4.0, 0.1, 0, 0, 0.1, 0, 0.1)}
    <visual><geometry><mesh filename="package://no_such_package/meshes/base.dae"/></geometry></visual>
  </link>
  <joint name="base_plate_joint" type="fixed">
    <parent link="base_link"/><child link="base_plate"/><origin xyz="0 0 0.05" rpy="0 0 0.4"/>
  </joint>
  <link name="base_plate">{inertial("0 0 0", "0 0 0", 2.0, 0.02, 0, 0, 0.02, 0, 0.03)}</link>
  <joint name="j1" type="revolute">
    <parent link="base_plate"/><child link="l1"/>
    <origin xyz="0.05 -0.02 0.3" rpy="0.1 -0.2 0.3"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.9" upper="2.9" effort="150" velocity="2.5"/>
    <dynamics damping="0.5" friction="0.1"/>
  </joint>
  <link name="l1">
    {inertial("0.02 0.11 -0.03", "0.3 0.2 -0.5", 3.7, 0.030, 0.002, -0.001, 0.025, 0.0015, 0.018)}
    <visual><origin xyz="0 0 0"/><geometry><mesh filename="http://example.invalid/l1.stl" scale="1 1 1"/></geometry></visual>
    <collision><geometry><cylinder radius="0.05" length="0.3"/></geometry></collision>
  </link>
  <joint name="j2" type="revolute">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0.0 0.2 0.1" rpy="-0.4 0.0 0.25"/>
    <axis xyz="0.7071067811865476 0.7071067811865476 0"/>
    <limit lower="-2.0" upper="2.0" effort="120" velocity="2.0"/>
  </joint>
  <link name="l2">{inertial("0.15 0.01 0.02", "0 0.7 0.1", 2.9, 0.012, -0.0008, 0.0011, 0.041, 0.0005, 0.039)}</link>
  <joint name="camera_joint" type="fixed">
    <parent link="l2"/><child link="camera"/><origin xyz="0.1 0.05 0.04" rpy="1.0 0.2 -0.3"/>
  </joint>
  <link name="camera">{inertial("0.01 0 0.02", "0.5 0 0", 0.4, 0.0004, 0.00001, 0, 0.0003, -0.00002, 0.0005)}</link>
  <joint name="j3" type="prismatic">
    <parent link="l2"/><child link="l3"/>
    <origin xyz="0.3 0.0 0.0" rpy="0.0 0.3 0.0"/>
    <axis xyz="0.36 -0.48 0.8"/>
    <limit lower="-0.1" upper="0.4" effort="300" velocity="0.5"/>
  </joint>
  <link name="l3">{inertial("0.0 0.0 0.12", "0.2 -0.1 0.6", 1.8, 0.021, 0.0012, -0.0009, 0.019, 0.0007, 0.006)}</link>
  <joint name="elbow_housing_joint" type="fixed">
    <parent link="l3"/><child link="elbow_housing"/><origin xyz="0.02 -0.03 0.25" rpy="0.6 -0.3 1.1"/>
  </joint>
  <link name="elbow_housing">{inertial("0.03 0.01 -0.02", "-0.2 0.4 0.0", 2.2, 0.008, 0.0005, 0.0003, 0.007, -0.0004, 0.009)}</link>
  <joint name="j4" type="continuous">
    <parent link="elbow_housing"/><child link="l4"/>
    <origin xyz="0.0 0.08 0.05" rpy="0.0 -0.5 0.2"/>
    <axis xyz="0.48 0.6 -0.64"/>
    <limit effort="40" velocity="3.0"/>
  </joint>
  <link name="l4">{inertial("0.01 0.05 -0.01", "0.9 0.1 -0.2", 1.1, 0.0031, -0.0002, 0.0001, 0.0027, 0.0003, 0.0019)}</link>
  <joint name="j5" type="revolute">
    <parent link="l4"/><child link="l5"/>
    <origin xyz="0.0 0.12 0.0" rpy="1.2 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-3" upper="3" effort="20" velocity="4"/>
  </joint>
  <link name="l5">{inertial("0.0 0.0 0.03", "0 0 0.3", 0.6, 0.0008, 0.00005, 0, 0.0009, 0, 0.0005)}</link>
  <joint name="flange_joint" type="fixed">
    <parent link="l5"/><child link="flange"/><origin xyz="0.01 0.0 0.07" rpy="0.1 0.2 0.3"/>
  </joint>
  <link name="flange">{inertial("0.0 0.02 0.015", "0.3 -0.6 0.2", 0.9, 0.0011, 0.0001, -0.00005, 0.0013, 0.00008, 0.0017)}</link>
  <joint name="tool_joint" type="fixed">
    <parent link="flange"/><child link="tool0"/><origin xyz="0 0 0.04" rpy="0 0 1.5707963267948966"/>
  </joint>
  <link name="tool0"/>
  <transmission name="t1"><type>transmission_interface/SimpleTransmission</type></transmission>
  <gazebo reference="l1"><material>Gazebo/Grey</material></gazebo>
"""
ARM_JOINTS = ["j1", "j2", "j3", "j4", "j5"]


def arm_urdf(extra: str = "", body: str = ARM_BODY) -> str:
    return f'<?xml version="1.0"?>\n<robot name="skew5">{body}{extra}\n</robot>\n'


ARM = arm_urdf()


@pytest.fixture(scope="module")
def arm():
    return model_from_urdf(ARM, tip="tool0")


def payload_link(mass, com, I):
    """A payload as a fixed body on tool0, for Pinocchio."""
    return (f'<joint name="payload_joint" type="fixed"><parent link="tool0"/><child link="payload"/></joint>'
            f'<link name="payload">{inertial(" ".join(repr(float(v)) for v in com), "0 0 0", mass, I[0, 0], I[0, 1], I[0, 2], I[1, 1], I[1, 2], I[2, 2])}</link>')


def pin_split(urdf, q, qd, qdd, gravity=G):
    """Pinocchio's (inertial, coriolis, gravity, total) for states of the 1-coordinate-per-joint arm."""
    pm = pin.buildModelFromXML(urdf)
    pm.gravity.linear = np.array(gravity, dtype=float)
    data = pm.createData()
    joints = list(pm.joints)[1:]
    assert [pm.names[i] for i in range(1, pm.njoints)] == ARM_JOINTS
    out = {p: np.empty_like(q) for p in PARTS}
    for k in range(q.shape[0]):
        qp = np.empty(pm.nq)
        for i, jm in enumerate(joints):
            if jm.nq == 2:       # a continuous joint: (cos, sin)
                qp[jm.idx_q:jm.idx_q + 2] = np.cos(q[k, i]), np.sin(q[k, i])
            else:
                qp[jm.idx_q] = q[k, i]
        g = pin.computeGeneralizedGravity(pm, data, qp).copy()
        out["gravity"][k] = g
        out["inertial"][k] = pin.rnea(pm, data, qp, np.zeros(pm.nv), qdd[k]) - g
        out["coriolis"][k] = pin.nonLinearEffects(pm, data, qp, qd[k]) - g
        out["total"][k] = pin.rnea(pm, data, qp, qd[k], qdd[k])
    return out, pm, data


# ---- round trip of the exported models ----------------------------------------------------------


@pytest.mark.parametrize("name", ["stanford", "puma560", "planar2"])
def test_export_round_trip_same_torques(name):
    m = load_model(name)
    u = model_from_urdf(to_urdf(m), gravity=m.gravity)
    assert u.joint_names == m.joint_names
    assert u.link_names == m.link_names
    assert u.convention == "urdf" and u.source == "<urdf string>"
    assert u.name == m.name
    assert np.array_equal(u.prismatic, m.prismatic)
    q, qd, qdd = states(m.n, 40, seed=1)
    for method in ("ne", "le"):
        a = split_torques(m, q, qd, qdd, method=method)
        b = split_torques(u, q, qd, qdd, method=method)
        for p in PARTS:
            assert rel_err(getattr(b, p), getattr(a, p)) < 1e-12, (method, p)
    # the hand frame comes back as the last link frame, so payloads land on the same point
    mp = m.with_payload(2.5, com=(0.02, -0.01, 0.06), inertia=np.diag([2e-3, 3e-3, 1e-3]))
    up = u.with_payload(2.5, com=(0.02, -0.01, 0.06), inertia=np.diag([2e-3, 3e-3, 1e-3]))
    assert rel_err(split_torques(up, q, qd, qdd).total, split_torques(mp, q, qd, qdd).total) < 1e-12


def test_round_trip_carries_limits():
    m = load_model("stanford")
    u = model_from_urdf(to_urdf(m))
    j3m, j3u = m.joints[2], u.joints[2]
    assert (j3u.lower, j3u.upper) == (j3m.lower, j3m.upper) == (0.305, 1.27)


def test_load_model_reads_a_urdf_file(tmp_path, arm):
    path = tmp_path / "skew5.urdf"
    path.write_text(ARM)
    m = load_model(str(path), tip="tool0")
    assert m.source == str(path) and m.convention == "urdf"
    assert m.joint_names == ARM_JOINTS
    q, qd, qdd = states(m.n, 5, seed=2)
    assert rel_err(split_torques(m, q, qd, qdd).total, split_torques(arm, q, qd, qdd).total) == 0.0
    m2 = load_model(path, tip="tool0", name="renamed")          # a pathlib.Path too
    assert m2.name == "renamed"
    s = load_model("   \n" + ARM, tip="tool0")                    # a string, leading blanks allowed
    assert s.source == "<urdf string>" and s.joint_names == ARM_JOINTS


def test_nothing_is_loaded_or_fetched(monkeypatch, arm):
    """Meshes (package://, http://) are never opened: visuals and collisions do not reach yourdfpy."""
    import urllib.request

    import trimesh

    def forbidden(*a, **k):
        raise AssertionError(f"tried to load {a!r}")

    for mod, fn in ((trimesh, "load"), (trimesh, "load_mesh"), (trimesh, "load_remote"),
                    (urllib.request, "urlopen")):
        monkeypatch.setattr(mod, fn, forbidden)
    m = model_from_urdf(ARM.encode(), tip="tool0")             # bytes are a document too
    assert m.joint_names == ARM_JOINTS and m.source == "<urdf string>"


def test_load_model_missing_urdf_file(tmp_path):
    with pytest.raises(ModelError, match="no such model file"):
        load_model(str(tmp_path / "absent.urdf"))


# ---- the non-DH arm against Pinocchio ------------------------------------------------------------


def test_arm_structure(arm):
    assert arm.n == 5 and arm.joint_names == ARM_JOINTS
    assert arm.link_names == ["l1", "l2", "l3", "l4", "l5"]
    assert list(arm.prismatic) == [False, False, True, False, False]
    np.testing.assert_allclose(arm.joints[1].axis, [2 ** -0.5, 2 ** -0.5, 0.0], rtol=0, atol=1e-16)
    # continuous: no position limits, the velocity and effort carried
    j4 = arm.joints[3]
    assert (j4.lower, j4.upper, j4.velocity, j4.effort) == (-np.inf, np.inf, 3.0, 40.0)
    j1 = arm.joints[0]
    assert (j1.lower, j1.upper, j1.velocity, j1.effort) == (-2.9, 2.9, 2.5, 150.0)
    # the mass of links fixed to the base does not count; fixed bodies on the chain do
    assert arm.total_mass == pytest.approx(3.7 + 2.9 + 0.4 + 1.8 + 2.2 + 1.1 + 0.6 + 0.9, rel=1e-15)
    assert arm.links[2].mass == pytest.approx(1.8 + 2.2, rel=1e-15)


@pytest.mark.parametrize("method", ["ne", "le"])
def test_arm_matches_pinocchio(arm, method):
    q, qd, qdd = states(arm.n, 25, seed=3)
    ref, _, _ = pin_split(ARM, q, qd, qdd)
    s = split_torques(arm, q, qd, qdd, method=method)
    for p in PARTS:
        assert rel_err(getattr(s, p), ref[p]) < 1e-9, p


@pytest.mark.parametrize("method", ["ne", "le"])
def test_arm_with_payload_matches_pinocchio(arm, method):
    I = np.array([[0.004, 0.0004, -0.0002], [0.0004, 0.003, 0.0003], [-0.0002, 0.0003, 0.005]])
    com = (0.03, -0.02, 0.08)
    loaded = arm.with_payload(1.7, com=com, inertia=I, payload_model="rigid_body")
    q, qd, qdd = states(arm.n, 25, seed=4)
    ref, _, _ = pin_split(arm_urdf(payload_link(1.7, com, I)), q, qd, qdd)
    s = split_torques(loaded, q, qd, qdd, method=method)
    for p in PARTS:
        assert rel_err(getattr(s, p), ref[p]) < 1e-9, p
    bare = split_torques(arm, q, qd, qdd, method=method)
    assert rel_err(bare.total, ref["total"]) > 1e-3          # the payload matters


def test_arm_other_gravity_matches_pinocchio(arm):
    g = (1.2, -3.4, -8.9)
    m = model_from_urdf(ARM, tip="tool0", gravity=g)
    q, qd, qdd = states(m.n, 10, seed=5)
    ref, _, _ = pin_split(ARM, q, qd, qdd, gravity=g)
    for method in ("ne", "le"):
        assert rel_err(split_torques(m, q, qd, qdd, method=method).gravity, ref["gravity"]) < 1e-9


def test_arm_le_ne_agree_and_D_is_spd(arm):
    q, qd, qdd = states(arm.n, 30, seed=6)
    ne = split_torques(arm, q, qd, qdd, method="ne")
    le = split_torques(arm, q, qd, qdd, method="le")
    for p in PARTS:
        assert rel_err(le.__getattribute__(p), ne.__getattribute__(p)) < 1e-12, p
    D = inertia_matrix(arm, q)
    assert np.abs(D - np.swapaxes(D, -1, -2)).max() <= 1e-14 * np.abs(D).max()
    assert np.linalg.eigvalsh(D).min() > 0
    # and D is Pinocchio's joint-space inertia matrix
    _, pm, data = pin_split(ARM, q[:1], qd[:1], qdd[:1])
    for k in range(5):
        qp = np.concatenate([[q[k, 0], q[k, 1], q[k, 2]], [np.cos(q[k, 3]), np.sin(q[k, 3])], [q[k, 4]]])
        M = np.triu(pin.crba(pm, data, qp))
        M = M + np.triu(M, 1).T
        assert rel_err(D[k], M) < 1e-9


def test_fixed_bodies_fold_as_pseudo_inertias(arm):
    """l3 with elbow_housing fixed to it: pseudo-inertias add (independent of the parallel-axis code)."""
    from ledyn_ros.dynamics.transforms import homogeneous, rpy_matrix

    def J_of(xyz, rpy, mass, I, T_link=np.eye(4)):
        T = T_link @ homogeneous(rpy_matrix(rpy), xyz)
        return T @ pseudo_inertia(mass, np.zeros(3), I) @ T.T

    I3 = np.array([[0.021, 0.0012, -0.0009], [0.0012, 0.019, 0.0007], [-0.0009, 0.0007, 0.006]])
    Ih = np.array([[0.008, 0.0005, 0.0003], [0.0005, 0.007, -0.0004], [0.0003, -0.0004, 0.009]])
    T_h = homogeneous(rpy_matrix((0.6, -0.3, 1.1)), (0.02, -0.03, 0.25))
    J = J_of((0, 0, 0.12), (0.2, -0.1, 0.6), 1.8, I3) + J_of((0.03, 0.01, -0.02), (-0.2, 0.4, 0.0), 2.2, Ih, T_h)
    np.testing.assert_allclose(arm.links[2].J, J, rtol=0, atol=1e-14)


def test_moving_side_branch_is_folded(arm):
    """A finger on a moving joint off the chain is held (at 0, or as given) and folded into l4."""
    finger = ('<joint name="finger_joint" type="prismatic"><parent link="l4"/><child link="finger"/>'
              '<axis xyz="1 0 0"/><limit lower="0" upper="0.04" effort="10" velocity="0.1"/></joint>'
              f'<link name="finger">{inertial("0 0 0.02", "0 0 0", 0.3, 1e-4, 0, 0, 1e-4, 0, 1e-4)}</link>')
    with pytest.warns(ModelWarning, match=r"finger_joint at 0 \(into 'l4'\)"):
        m = model_from_urdf(arm_urdf(finger), tip="tool0")
    assert m.joint_names == ARM_JOINTS and m.locked == {"finger_joint": 0.0}
    assert m.links[3].mass == pytest.approx(arm.links[3].mass + 0.3)
    q, qd, qdd = states(m.n, 5, seed=7)
    for held in (0.0, 0.03):
        mh = model_from_urdf(arm_urdf(finger), tip="tool0", locked={"finger_joint": held})
        ref = pin_parts(arm_urdf(finger), ARM_JOINTS, q, qd, qdd, held={"finger_joint": held})
        for p in PARTS:
            assert rel_err(getattr(split_torques(mh, q, qd, qdd), p), ref[p]) < 1e-9, p
    assert rel_err(split_torques(m, q, qd, qdd).total, split_torques(arm, q, qd, qdd).total) > 1e-3


def test_unnormalised_axis_is_normalised(arm):
    m = model_from_urdf(ARM.replace('<axis xyz="0 1 0"/>', '<axis xyz="0 2.5 0"/>'), tip="tool0")
    assert np.array_equal(m.joints[0].axis, [0.0, 1.0, 0.0])
    q, qd, qdd = states(m.n, 5, seed=8)
    assert rel_err(split_torques(m, q, qd, qdd).total, split_torques(arm, q, qd, qdd).total) < 1e-15


def test_default_axis_and_missing_origins():
    """No <axis>: URDF's (1, 0, 0); no <origin>: identity; no inertial origin: COM at the link origin."""
    urdf = """<robot name="r"><link name="b"/>
      <joint name="j" type="continuous"><parent link="b"/><child link="l"/></joint>
      <link name="l"><inertial><mass value="2"/><inertia ixx="1" ixy="0" ixz="0" iyy="2" iyz="0" izz="2"/></inertial></link>
    </robot>"""
    m = model_from_urdf(urdf)
    assert np.array_equal(m.joints[0].axis, [1.0, 0.0, 0.0])
    assert np.array_equal(m.joints[0].pre, np.eye(4)) and np.array_equal(m.joints[0].post, np.eye(4))
    assert np.array_equal(m.links[0].com, [0.0, 0.0, 0.0])
    assert m.joints[0].velocity == np.inf and m.joints[0].effort == np.inf
    s = split_torques(m, [0.3], [0.0], [2.0])
    assert s.total[0] == pytest.approx(2.0 * 1.0)      # Ixx · q̈, no gravity moment


# ---- root and tip on a branching tree ------------------------------------------------------------


def two_arm_tree():
    """A torso carrying a left and a right two-joint arm; a fixed camera on the torso."""
    def arm(side, sgn):
        return f"""
      <joint name="{side}_j1" type="revolute"><parent link="torso"/><child link="{side}_l1"/>
        <origin xyz="0 {sgn * 0.2} 0.5" rpy="{sgn * 0.3} 0 0"/><axis xyz="0 1 0"/>
        <limit lower="-2" upper="2" effort="50" velocity="2"/></joint>
      <link name="{side}_l1">{inertial("0.1 0 0", "0 0.2 0", 1.5, 0.01, 0.001, 0, 0.02, 0, 0.02)}</link>
      <joint name="{side}_j2" type="revolute"><parent link="{side}_l1"/><child link="{side}_l2"/>
        <origin xyz="0.3 0 0" rpy="0 0 0.1"/><axis xyz="0 0 1"/>
        <limit lower="-2" upper="2" effort="30" velocity="3"/></joint>
      <link name="{side}_l2">{inertial("0.12 0.01 0", "0.1 0 0", 0.8, 0.004, 0, 0.0002, 0.009, 0, 0.008)}</link>
      <joint name="{side}_tool_joint" type="fixed"><parent link="{side}_l2"/><child link="{side}_tool"/>
        <origin xyz="0.25 0 0"/></joint>
      <link name="{side}_tool"/>"""
    return f"""<robot name="twins">
      <link name="world"/>
      <joint name="torso_joint" type="revolute"><parent link="world"/><child link="torso"/>
        <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="100" velocity="1"/></joint>
      <link name="torso">{inertial("0 0 0.3", "0 0 0", 10, 0.5, 0, 0, 0.5, 0, 0.2)}</link>
      <joint name="camera_joint" type="fixed"><parent link="torso"/><child link="camera"/>
        <origin xyz="0.1 0 0.7"/></joint>
      <link name="camera">{inertial("0 0 0", "0 0 0", 0.5, 0.001, 0, 0, 0.001, 0, 0.001)}</link>
      {arm("left", 1)}{arm("right", -1)}
    </robot>"""


def test_branching_tree_without_tip_is_the_whole_tree():
    tree = two_arm_tree()
    m = model_from_urdf(tree)
    assert m.joint_names == ["torso_joint", "left_j1", "left_j2", "right_j1", "right_j2"]
    assert m.body_parents == (-1, 0, 1, 0, 3) and not m.serial
    q, qd, qdd = states(m.n, 6, seed=8)
    ref = pin_parts(tree, m.joint_names, q, qd, qdd)
    for p in PARTS:
        assert rel_err(getattr(split_torques(m, q, qd, qdd), p), ref[p]) < 1e-9, p


def test_tip_selects_one_arm():
    tree = two_arm_tree()
    left = model_from_urdf(tree, tip="left_tool")
    right = model_from_urdf(tree, tip="right_tool")
    assert left.joint_names == ["torso_joint", "left_j1", "left_j2"]
    assert right.joint_names == ["torso_joint", "right_j1", "right_j2"]
    # the torso body carries the camera and the other arm, held at 0
    assert left.links[0].mass == pytest.approx(10.5 + 1.5 + 0.8)
    assert left.locked == {"right_j1": 0.0, "right_j2": 0.0}
    assert left.total_mass == pytest.approx(10.5 + 2 * (1.5 + 0.8))


def test_tip_selection_matches_pinocchio():
    """The left arm chosen by tip= against Pinocchio's tree with the right arm locked."""
    tree = two_arm_tree()
    q, qd, qdd = states(3, 10, seed=10)
    for held in ({}, {"right_j1": 0.7, "right_j2": -1.2}):
        left = model_from_urdf(tree, tip="left_tool", locked=held)
        ref = pin_parts(tree, left.joint_names, q, qd, qdd, held=held)
        for method in ("ne", "le"):
            s = split_torques(left, q, qd, qdd, method=method)
            for p in PARTS:
                assert rel_err(getattr(s, p), ref[p]) < 1e-9, (method, p)


def test_root_in_the_middle():
    """root=left_l1: the chain starts after it; gravity is in the root link's frame."""
    tree = two_arm_tree()
    sub = model_from_urdf(tree, root="left_l1", tip="left_tool")
    assert sub.joint_names == ["left_j2"] and sub.link_names == ["left_l2"]
    # the same as a URDF whose root is left_l1
    alone = f"""<robot name="alone"><link name="left_l1"/>
      <joint name="left_j2" type="revolute"><parent link="left_l1"/><child link="left_l2"/>
        <origin xyz="0.3 0 0" rpy="0 0 0.1"/><axis xyz="0 0 1"/>
        <limit lower="-2" upper="2" effort="30" velocity="3"/></joint>
      <link name="left_l2">{inertial("0.12 0.01 0", "0.1 0 0", 0.8, 0.004, 0, 0.0002, 0.009, 0, 0.008)}</link>
      <joint name="t" type="fixed"><parent link="left_l2"/><child link="left_tool"/><origin xyz="0.25 0 0"/></joint>
      <link name="left_tool"/></robot>"""
    ref = model_from_urdf(alone, gravity=(0.0, -9.81, 0.0))
    sub_g = model_from_urdf(tree, root="left_l1", tip="left_tool", gravity=(0.0, -9.81, 0.0))
    q, qd, qdd = states(1, 5, seed=11)
    assert rel_err(split_torques(sub_g, q, qd, qdd).total, split_torques(ref, q, qd, qdd).total) == 0.0
    assert sub.source == "<urdf string>"


def test_tip_in_the_middle_of_the_chain(arm):
    m = model_from_urdf(ARM, tip="elbow_housing")
    assert m.joint_names == ["j1", "j2", "j3"]
    # l3 is expressed in elbow_housing's frame and carries it, and what hangs beyond, held at 0
    assert m.links[2].mass == pytest.approx(4.0 + 1.1 + 0.6 + 0.9)
    assert m.locked == {"j4": 0.0, "j5": 0.0}
    assert not np.allclose(m.joints[2].post, np.eye(4))


# ---- refusals, each naming the element ----------------------------------------------------------


def refuse(urdf, match, **kw):
    with pytest.raises(ModelError, match=match) as ei:
        model_from_urdf(urdf, **kw)
    return ei.value


def test_missing_inertial_on_a_moving_link():
    bad = ARM.replace(
        inertial("0.0 0.0 0.12", "0.2 -0.1 0.6", 1.8, 0.021, 0.0012, -0.0009, 0.019, 0.0007, 0.006), "")
    e = refuse(bad, r"link 'l3'.*field 'inertial'.*no <inertial>.*joint 'j3'", tip="tool0")
    assert e.link == "l3" and e.field == "inertial"


def test_missing_inertial_on_a_fixed_link_is_fine(arm):
    m = model_from_urdf(ARM.replace(
        inertial("0.03 0.01 -0.02", "-0.2 0.4 0.0", 2.2, 0.008, 0.0005, 0.0003, 0.007, -0.0004, 0.009), ""),
        tip="tool0")
    assert m.links[2].mass == pytest.approx(1.8)


def test_non_physical_inertia_names_link_and_field():
    # l2: principal moments 0.012 + 0.039 < 0.041 + 0.1: the triangle inequality fails
    bad = ARM.replace('iyy="0.041"', 'iyy="0.141"')
    e = refuse(bad, r"link 'l2'.*field 'inertial/inertia'.*triangle inequality", tip="tool0")
    assert (e.link, e.field) == ("l2", "inertial/inertia")
    # camera (fixed to l2) not physical alone, the body l2 + camera is: loaded, with a warning naming it
    with pytest.warns(ModelWarning, match=r"link 'camera' \(part of the rigid body of link 'l2'\): its own "
                                          r"inertia is not physical \(must be positive semi-definite"):
        m = model_from_urdf(ARM.replace('ixx="0.0004"', 'ixx="-0.0004"'), tip="tool0")
    assert len(m.warnings) == 1 and "camera" in m.warnings[0]
    # so bad that the body is not physical either: refused, naming the body and the part
    e = refuse(ARM.replace('ixx="0.0004"', 'ixx="-1.0"'), r"link 'l2'.*inertial/inertia.*link 'camera' alone: must be "
               r"positive semi-definite", tip="tool0")
    assert e.link == "l2"


def test_negative_mass_names_link_and_field():
    e = refuse(ARM.replace('<mass value="1.1"/>', '<mass value="-1.1"/>'),
               r"link 'l4'.*field 'inertial/mass'.*>= 0", tip="tool0")
    assert e.field == "inertial/mass"


@pytest.mark.parametrize("attr", ["ixx", "ixy", "izz"])
def test_missing_inertia_component_is_not_defaulted(attr):
    bad = ARM.replace(f'{attr}="0.0031"' if attr == "ixx" else
                      (f'{attr}="-0.0002"' if attr == "ixy" else f'{attr}="0.0019"'), "")
    e = refuse(bad, rf"link 'l4'.*field 'inertial/inertia {attr}'", tip="tool0")
    assert e.link == "l4"


def test_missing_mass_element():
    e = refuse(ARM.replace('<mass value="0.6"/>', ''), r"link 'l5'.*field 'inertial/mass'.*no <mass>",
               tip="tool0")
    assert e.field == "inertial/mass"


def test_malformed_numbers_name_the_field():
    refuse(ARM.replace('<mass value="2.9"/>', '<mass value="2,9"/>'), r"link 'l2'.*inertial/mass value",
           tip="tool0")
    refuse(ARM.replace('rpy="-0.4 0.0 0.25"', 'rpy="-0.4 0.0"'), r"joint 'j2'.*origin rpy.*3 finite",
           tip="tool0")
    refuse(ARM.replace('<axis xyz="0 1 0"/>', '<axis xyz="0 nan 0"/>'), r"joint 'j1'.*axis xyz",
           tip="tool0")
    refuse(ARM.replace('ixy="0.002"', 'ixy="inf"'), r"link 'l1'.*inertial/inertia ixy", tip="tool0")
    refuse(ARM.replace('xyz="0.02 0.11 -0.03"', 'xyz="0.02 0.11 1_0"'), r"link 'l1'.*inertial/origin xyz",
           tip="tool0")


def test_zero_axis():
    e = refuse(ARM.replace('<axis xyz="0 0 -1"/>', '<axis xyz="0 0 0"/>'), r"joint 'j5'.*has no direction",
               tip="tool0")
    assert e.field == "axis xyz" and e.joint == "j5"


def test_mimic_joint_on_the_chain_follows_its_master():
    mimic = ARM.replace('<limit lower="-2.0" upper="2.0" effort="120" velocity="2.0"/>',
                        '<limit lower="-2.0" upper="2.0" effort="120" velocity="2.0"/><mimic joint="j1" multiplier="2" offset="0.3"/>')
    m = model_from_urdf(mimic, tip="tool0")
    assert m.joint_names == ["j1", "j3", "j4", "j5"] and m.mimic[1] == (0, 2.0, 0.3)
    q, qd, qdd = states(m.n, 8, seed=12)
    ref = pin_parts(mimic, m.joint_names, q, qd, qdd, mimic={"j2": ("j1", 2.0, 0.3)})
    for p in PARTS:
        assert rel_err(getattr(split_torques(m, q, qd, qdd), p), ref[p]) < 1e-9, p
    with pytest.raises(ModelError, match="a chain with mimic joints: the Lagrange-Euler terms are for a serial arm"):
        split_torques(m, q, qd, qdd, method="le")


@pytest.mark.parametrize("jtype", ["floating", "planar"])
def test_floating_and_planar_bases_refused(jtype):
    base = f"""<link name="world"/><joint name="world_joint" type="{jtype}">
      <parent link="world"/><child link="base_link"/></joint>"""
    e = refuse(arm_urdf(body=base + ARM_BODY), rf"joint 'world_joint'.*{jtype} joint.*root='base_link'",
               tip="tool0")
    assert e.field == "type"
    # from the base link on, it is the arm
    assert model_from_urdf(arm_urdf(body=base + ARM_BODY), root="base_link", tip="tool0").joint_names == ARM_JOINTS


def test_unknown_joint_type():
    e = refuse(ARM.replace('name="j5" type="revolute"', 'name="j5" type="spherical"'),
               r"joint 'j5'.*'spherical' is not a URDF joint type", tip="tool0")
    assert e.field == "type"


def test_unknown_root_and_tip():
    e = refuse(ARM, r"field 'root'.*unknown root link 'shoulder'.*base_link", root="shoulder", tip="tool0")
    assert e.field == "root"
    e = refuse(ARM, r"field 'tip'.*unknown tip link 'gripper'.*tool0", tip="gripper")
    assert e.field == "tip"
    refuse(ARM, r"unknown tip link 'tool'; did you mean tool0\?", tip="tool")


def test_tip_not_below_root():
    refuse(ARM, r"tip link 'l2' is not below root link 'l4'", root="l4", tip="l2")
    refuse(two_arm_tree(), r"tip link 'right_tool' is not below root link 'left_l1'", root="left_l1",
           tip="right_tool")


def test_no_moving_joint_between_root_and_tip():
    refuse(ARM, r"no revolute, continuous or prismatic joint between root 'l5' and tip 'tool0'",
           root="l5", tip="tool0")


def test_revolute_needs_limit_effort_velocity():
    e = refuse(ARM.replace('<limit lower="-3" upper="3" effort="20" velocity="4"/>', ""),
               r"joint 'j5'.*field 'limit'.*no <limit>", tip="tool0")
    assert e.field == "limit"
    refuse(ARM.replace('effort="20" velocity="4"', 'effort="20"'), r"joint 'j5'.*limit velocity",
           tip="tool0")
    refuse(ARM.replace('lower="-3" upper="3"', 'lower="3" upper="-3"'), r"joint 'j5'.*lower 3.0 is above",
           tip="tool0")


def test_revolute_limits_default_to_zero_as_urdf_says():
    m = model_from_urdf(ARM.replace('lower="-3" upper="3" ', ""), tip="tool0")
    assert (m.joints[4].lower, m.joints[4].upper) == (0.0, 0.0)


def test_bad_documents():
    refuse("<robot name='x'><link name='a'></robot>", r"field 'xml'.*not well-formed")
    refuse("<model name='x'/>", r"field 'robot'.*<robot>, got <model>")
    refuse('<robot name="x" xmlns:xacro="http://www.ros.org/wiki/xacro"><xacro:property name="a" value="1"/>'
           '<link name="a"/></robot>', r"xacro element")
    refuse('<robot name="x" xmlns:xacro="http://wiki.ros.org/xacro"><link name="a"/>'
           '<xacro:include filename="arm.xacro"/></robot>', r"<include> is a xacro element")
    refuse('<?xml version="1.0"?><!DOCTYPE robot [<!ENTITY m "1.0">]><robot name="x"><link name="a"/></robot>',
           r"DOCTYPE")
    refuse('<robot name="x"><link name="a"/><link name="b"/><link name="c"/>'
           '<joint name="j" type="fixed"><parent link="a"/><child link="c"/></joint>'
           '<joint name="k" type="fixed"><parent link="b"/><child link="c"/></joint></robot>',
           r"link 'c'.*child of joints 'j' and 'k'")
    refuse(ARM.replace('<child link="l5"/>', '<child link="l6"/>'), r"joint 'j5'.*<child link=\"l6\"> names no link")
    refuse(ARM.replace('<link name="camera">', '<link name="l1">'), r"two links are named 'l1'")
    refuse(ARM.replace('name="j4"', 'name="j3"'), r"joint 'j3'.*two joints have this name")
    refuse("<robot name='x'><link name='a'/><link name='b'/></robot>", r"2 root links \(a, b\)")


def test_bad_gravity_and_source(tmp_path):
    refuse(ARM, r"field 'gravity'", tip="tool0", gravity=(0, 0))
    refuse(ARM, r"field 'gravity'", tip="tool0", gravity=(0, 0, float("nan")))
    refuse(str(tmp_path / "missing.urdf"), r"cannot read URDF file")
    with pytest.raises(ModelError, match="string, bytes or a path"):
        model_from_urdf(42)


def test_xacro_output_with_its_namespace_declaration_loads(arm):
    expanded = ARM.replace('<robot name="skew5">', '<robot name="skew5" xmlns:xacro="http://wiki.ros.org/xacro">')
    assert model_from_urdf(expanded, tip="tool0").joint_names == ARM_JOINTS


def test_dataclass_fields_are_read_only(arm):
    with pytest.raises(ValueError):
        arm.joints[0].pre[0, 0] = 2.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        arm.joints[0].name = "x"


def test_hand_frame_name_is_the_default_tip():
    m = load_model("puma560")
    u = model_from_urdf(to_urdf(m))
    np.testing.assert_allclose(u.joints[-1].post, m.joints[-1].post, rtol=0, atol=1e-15)
    assert hand_frame_name(m) == "link_6_frame"
