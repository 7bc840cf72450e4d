"""A joint's torque offset and rotor inertia (armature), issue 24 item 5: read from a URDF's
``<dynamics ledyn:offset ledyn:armature>`` (the project's namespace, which urdfdom/Pinocchio ignore),
in the core's friction torque and the node's friction part (never in the report's split), written
back by ledyn_identify ``--friction ... offset armature`` and by the URDF export, and simulated by
MuJoCo (armature) and the sim arm (the offset)."""
from __future__ import annotations

import dataclasses
import warnings

import mujoco
import numpy as np
import pytest

from urdf_reference import description
from ledyn_ros.dynamics import LedynError, inverse_dynamics, load_model
from ledyn_ros.dynamics.urdf_export import to_urdf
from ledyn_ros.dynamics.urdf_model import LEDYN_NS
from ledyn_ros.identify import cli, simulate
from ledyn_ros.identify.excitation import random_trajectory
from ledyn_ros.identify.base import base_parameters
from ledyn_ros.identify.regressor import Regressor
from ledyn_ros.pipeline.session import Config, Sample, Session
from ledyn_ros.sim import build_sim_model
from ledyn_ros.sim.arm import SimArm

OFFSET = [0.3, -0.2, 0.0, 0.15, -0.05, 0.1]
ARMATURE = [0.0, 0.2, 0.1, 0.05, 0.02, 0.01]
TWO = """<robot name="two" xmlns:ledyn="urn:ledyn_ros:urdf">
  <link name="base"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="3"/>
    <dynamics damping="0.5" friction="1.25" ledyn:offset="-0.75" ledyn:armature="0.125"/></joint>
  <link name="l1"><inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0.5 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="3"/><dynamics DYN/></joint>
  <link name="l2"><inertial><mass value="1"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial></link>
</robot>"""


def two(dyn='damping="0.1"'):
    with warnings.catch_warnings():
        warnings.simplefilter("error")                   # read without any warning
        return load_model(TWO.replace("DYN", dyn))


def puma_with_extras():
    m = load_model("puma560")
    joints = tuple(dataclasses.replace(j, damping=0.4 + 0.1 * k, friction=0.8, torque_offset=OFFSET[k],
                                       armature=ARMATURE[k]) for k, j in enumerate(m.joints))
    return dataclasses.replace(m, joints=joints)


def test_the_attributes_are_read_into_the_joints():
    m = two()
    assert (m.joints[0].torque_offset, m.joints[0].armature) == (-0.75, 0.125)
    assert (m.joints[1].torque_offset, m.joints[1].armature) == (0.0, 0.0)      # absent: 0
    assert m.has_friction and m.has_armature
    # no namespace, or another one, is not ours: ignored
    assert two('damping="0.1" armature="5" offset="1"').joints[1].armature == 0.0
    other = two('xmlns:x="urn:other" x:armature="5"').joints[1]
    assert (other.armature, other.torque_offset) == (0.0, 0.0)
    assert not two().joints[1].torque_offset and two('ledyn:offset="2"').joints[1].torque_offset == 2.0


@pytest.mark.parametrize("dyn, words", [
    ('ledyn:armature="-0.1"', "ledyn:armature> must be >= 0"),
    ('ledyn:offset="nan"', "ledyn:offset=\"nan\"> must be a finite number"),
    ('ledyn:armature="a lot"', "must be a finite number"),
])
def test_bad_values_are_refused_naming_the_joint_and_field(dyn, words):
    with pytest.raises(LedynError) as e:
        two(dyn)
    assert words in str(e.value) and "j2" in str(e.value)


def test_the_friction_torque_adds_the_offset_and_the_armature():
    m = two('damping="0.25" friction="0.5" ledyn:offset="0.375"')
    qd = np.array([[1.0, -2.0], [0.0, 0.5]])
    qdd = np.array([[4.0, 8.0], [-2.0, 0.0]])
    want = np.array([[0.5 * 1 + 1.25 - 0.75 + 0.125 * 4, 0.25 * -2 - 0.5 + 0.375],
                     [0.0 + 0.0 - 0.75 + 0.125 * -2, 0.25 * 0.5 + 0.5 + 0.375]])
    assert np.array_equal(m.friction_torque(qd, qdd=qdd), want)
    with pytest.raises(ValueError, match="needs qdd"):
        m.friction_torque(qd)                               # an armature needs q̈
    with pytest.raises(ValueError, match="shape"):
        m.friction_torque(qd, qdd=qdd[0])
    no_arm = load_model(TWO.replace('ledyn:armature="0.125"', "").replace("DYN", 'ledyn:offset="1"'))
    assert np.array_equal(no_arm.friction_torque(qd), [[0.5 + 1.25 - 0.75, 1.0], [-0.75, 1.0]])


def test_the_regressor_with_offset_and_armature_columns_is_the_cores_torque():
    m = puma_with_extras()
    reg = Regressor(m, friction=("viscous", "coulomb", "offset", "armature"))
    rng = np.random.default_rng(5)
    q, qd, qdd = rng.uniform(-1, 1, (3, 50, 6))
    got = np.einsum("snp,p->sn", reg.matrix(q, qd, qdd), reg.nominal())
    want = inverse_dynamics(m, q, qd, qdd) + m.friction_torque(qd, qdd=qdd)
    assert np.max(np.abs(got - want)) < 1e-10 * max(1.0, np.max(np.abs(want)))


def test_the_node_friction_part_is_the_cores_with_the_reference_qdd():
    """~/friction = f_v q̇ + f_c sign(q̇) + τ_0 + I_a q̈ of the reference, bit for bit the core's; the
    three-part split and ~/total do not change."""
    m = puma_with_extras()
    plain = dataclasses.replace(m, joints=tuple(dataclasses.replace(j, torque_offset=0.0, armature=0.0,
                                                                    damping=0.0, friction=0.0) for j in m.joints))
    sessions = []
    for model in (m, plain):
        s = Session(Config(state_source="reference", command_terms=("inertial", "coriolis", "gravity", "friction")))
        assert s.set_model(model) is None
        sessions.append(s)
    rng = np.random.default_rng(9)
    names = list(m.joint_names)
    for k in range(8):
        q, qd, qdd = rng.uniform(-1, 1, (3, 6))
        t = 1_800_000_000 * 10**9 + k * 5_000_000
        out, bare = (s.reference(t, 0, names, q.tolist(), qd.tolist(), qdd.tolist(), t) for s in sessions)
        assert isinstance(out, Sample) and isinstance(bare, Sample)
        fr = m.friction_torque(qd, qdd=qdd)
        assert out.output("friction") == fr.tolist()
        assert out.total == bare.total and out.split() == bare.split()
        p = out.split()
        assert out.output("effort_command") == [a + b + c + f for a, b, c, f in
                                                zip(p.inertial, p.coriolis, p.gravity, fr.tolist())]
        for s, o in zip(sessions, (out, bare)):
            s.commit(o)


def test_the_export_writes_them_and_pinocchio_and_mujoco_load_it():
    pinocchio = pytest.importorskip("pinocchio")
    m = puma_with_extras()
    text = to_urdf(m)
    assert f'xmlns:ledyn="{LEDYN_NS}"' in text and 'ledyn:armature="0.2"' in text
    back = load_model(text)
    assert [j.torque_offset for j in back.joints] == OFFSET
    assert [j.armature for j in back.joints] == ARMATURE
    pm = pinocchio.buildModelFromXML(text)               # urdfdom: the attributes are ignored
    assert pm.nv == 6 and np.allclose(pm.damping, [j.damping for j in m.joints])
    assert "xmlns:ledyn" not in to_urdf(load_model("puma560"))           # nothing to declare
    sm = build_sim_model(back)
    assert np.array_equal(sm.mj.dof_armature[sm.dof_adr], ARMATURE)      # MuJoCo's joint armature
    assert not np.any(build_sim_model(back, armature=0.0).mj.dof_armature)


def test_mujoco_with_the_armature_needs_the_cores_torque_plus_i_a_qdd():
    m = puma_with_extras()
    sm = build_sim_model(m, damping=0.0, frictionloss=0.0)
    data = mujoco.MjData(sm.mj)
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, qd, qdd = rng.uniform(-1, 1, (3, 6))
        data.qpos[sm.qpos_adr], data.qvel[sm.dof_adr], data.qacc[sm.dof_adr] = q, qd, qdd
        mujoco.mj_inverse(sm.mj, data)
        want = inverse_dynamics(m, q, qd, qdd) + np.array(ARMATURE) * qdd
        assert np.allclose(data.qfrc_inverse[sm.dof_adr], want, rtol=1e-8, atol=1e-8)


def test_the_sim_arm_takes_the_offset_off_the_applied_force():
    """Held still with no PD and a feed-forward of gravity + τ_0, the arm does not move; with
    gravity alone it does (the motors must supply the offset)."""
    m = puma_with_extras()
    still = dataclasses.replace(m, joints=tuple(dataclasses.replace(j, damping=0.0, friction=0.0, armature=0.0)
                                                for j in m.joints))
    q0 = np.array([0.1, -0.4, 0.3, 0.2, -0.5, 0.1])
    grav = inverse_dynamics(still, q0, np.zeros(6), np.zeros(6))
    moved = []
    for ff in (grav + np.array(OFFSET), grav):
        arm = SimArm(build_sim_model(still), kp=0.0, kd=0.0, q0=q0)
        arm.set_feedforward(ff, t=arm.time)
        arm.step(50)
        moved.append(np.max(np.abs(arm.state()[0] - q0)))
        assert np.allclose(arm.applied, ff)                 # what it reports is the motors' force
    assert moved[0] < 1e-9 < 1e-4 < moved[1]


def test_identified_offset_and_armature_round_trip(tmp_path, capsys):
    """A truth with offsets and rotor inertias; ledyn_identify --friction viscous coulomb offset
    armature writes them as ledyn: attributes; load_model reads them near the truth, Pinocchio
    loads the file."""
    pinocchio = pytest.importorskip("pinocchio")
    text = description("ur_description/urdf/ur5_robot.urdf")
    truth_text = simulate.perturbed(text, 0.3, seed=3, offset=(-1.0, 1.0), armature=(0.05, 0.3))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        truth = load_model(truth_text, tip="tool0")
    assert all(j.armature > 0 for j in truth.joints)
    traj = random_trajectory(truth, seed=1)
    t_ns, q, qd, tau, _ = simulate.measured(truth, traj, 20.0, 500.0, 0.1, seed=1)
    bag = simulate.write_joint_states(tmp_path / "train", t_ns, truth.joint_names, q, qd, tau)
    (tmp_path / "nominal.urdf").write_text(text)
    out = tmp_path / "identified.urdf"
    rc = cli.main([str(bag), "--model", str(tmp_path / "nominal.urdf"), "--tip-link", "tool0", "--out", str(out),
                   "--friction", "viscous", "coulomb", "offset", "armature"])
    printed = capsys.readouterr().out
    assert rc == 0, printed
    assert "offset N·m, armature kg·m²" in printed
    written = out.read_text()
    assert written.count(f'xmlns:ledyn="{LEDYN_NS}"') == 1 and written.count("ledyn:armature=") == 6
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ident = load_model(written, tip="tool0")
    # a rotor inertia is identifiable alone where it is a base parameter by itself; the UR5's
    # first two are not (they combine with link inertias about the same axes: base.py's
    # combinations), and only their sums with those inertias are in the data
    reg = Regressor(truth, friction=("viscous", "coulomb", "offset", "armature"))
    bp = base_parameters(reg)
    alone = {nm for k in range(bp.rank) for (_, nm) in [bp.combination(k)[0]] if len(bp.combination(k)) == 1}
    assert alone >= {f"{j}.ia" for j in truth.joint_names[2:]} and f"{truth.joint_names[0]}.ia" not in alone
    for j, t in zip(ident.joints, truth.joints):
        assert j.torque_offset == pytest.approx(t.torque_offset, abs=0.05)
        assert j.damping == pytest.approx(t.damping, abs=0.05) and j.friction == pytest.approx(t.friction, abs=0.05)
        if f"{j.name}.ia" in alone:
            assert j.armature == pytest.approx(t.armature, abs=0.02)
    # and the torque it predicts on other motion is the truth's, armature and offset included
    q2, qd2, qdd2 = random_trajectory(truth, seed=7).at(np.arange(0.0, 10.0, 0.01))
    T = inverse_dynamics(truth, q2, qd2, qdd2) + truth.friction_torque(qd2, qdd=qdd2)
    P = inverse_dynamics(ident, q2, qd2, qdd2) + ident.friction_torque(qd2, qdd=qdd2)
    assert np.all(np.sqrt(np.mean((P - T) ** 2, axis=0)) < 0.01 * np.sqrt(np.mean(T ** 2, axis=0)))
    assert pinocchio.buildModelFromXML(written).nv == 6
