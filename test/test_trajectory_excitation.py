"""Issue 24, item 6: trajectory_publisher's excitation mode. ``sim.trajectory.ExcitationTrajectory``
takes the YAML ``python -m ledyn_ros.identify.excitation`` writes (joints matched by name) or
refuses it naming what is wrong; the publisher's points are ``FourierTrajectory.at`` bit for bit."""
import time
import uuid

import numpy as np
import pytest
import rclpy
import yaml
from rclpy.executors import SingleThreadedExecutor
from trajectory_msgs.msg import JointTrajectory

from ledyn_ros.dynamics import load_model
from ledyn_ros.experiments.supervisor import command
from ledyn_ros.identify.excitation import model_limits, random_trajectory
from ledyn_ros.ros import qos
from ledyn_ros.sim.trajectory import ExcitationError, ExcitationTrajectory
from node_support import NodeProcess

pytestmark = pytest.mark.timeout(300)
PUMA = load_model("puma560")
STANFORD = load_model("stanford")        # a prismatic joint, finite limits


def excitation(model, seed=3):
    """A seeded Fourier trajectory within the model's limits, and its file's content."""
    traj = random_trajectory(model, 4.0, 3, model_limits(model, velocity=1.0, acceleration=3.0), seed=seed, use=0.5)
    return traj, {"joint_names": list(model.joint_names), **traj.to_dict()}


def test_the_file_is_the_fourier_series_in_model_order(tmp_path):
    traj, data = excitation(STANFORD)
    order = [3, 0, 5, 1, 4, 2]                                   # the file in another joint order
    shuffled = {"joint_names": [data["joint_names"][i] for i in order], "period": data["period"],
                **{k: [data[k][i] for i in order] for k in ("q0", "a", "b")}}
    path = tmp_path / "exc.yaml"
    path.write_text(yaml.safe_dump(shuffled))
    ex = ExcitationTrajectory.from_file(STANFORD, str(path))
    t = np.linspace(0.0, 9.0, 37)
    batch = traj.at(t)
    for k, tk in enumerate(t):
        for got, one, w in zip(ex.sample(tk), traj.at([tk]), batch):
            assert got.tolist() == one[0].tolist()               # bit for bit, model order: .at([t])
            np.testing.assert_allclose(got, w[k], rtol=1e-13, atol=1e-13)
    assert ex.peak_velocity().shape == (6,) and np.all(ex.peak_velocity() > 0)


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.pop("a"), "missing a"),
    (lambda d: d.update(joint_names=d["joint_names"][:5]), "do not match the model"),
    (lambda d: d["joint_names"].__setitem__(0, "elbow"), "not in the model: ['elbow']"),
    (lambda d: d.update(q0=d["q0"][:5]), "q0 must have 6 numbers"),
    (lambda d: d["a"][1].__setitem__(0, float("nan")), "must be finite"),
    (lambda d: d.update(period=0.0), "period must be a positive"),
    (lambda d: d.update(a="x"), "coefficients"),
    (lambda d: d["q0"].__setitem__(2, 5.0), "leaves the joint limits of joint_3"),
])
def test_a_file_that_does_not_fit_is_refused_saying_why(tmp_path, edit, message):
    _, data = excitation(STANFORD)
    edit(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ExcitationError) as err:
        ExcitationTrajectory.from_file(STANFORD, str(path))
    assert message in str(err.value) and str(path) in str(err.value)


def test_unreadable_files_are_refused(tmp_path):
    with pytest.raises(ExcitationError, match="cannot read"):
        ExcitationTrajectory.from_file(PUMA, str(tmp_path / "none.yaml"))
    (tmp_path / "garbage.yaml").write_text("a: [1, 2\n")
    with pytest.raises(ExcitationError, match="cannot read"):
        ExcitationTrajectory.from_file(PUMA, str(tmp_path / "garbage.yaml"))
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(ExcitationError, match="expected a mapping"):
        ExcitationTrajectory.from_file(PUMA, str(tmp_path / "list.yaml"))


def test_the_publisher_publishes_the_excitation_on_the_sim_clock(tmp_path):
    """On a /clock this test publishes (10 ms ticks), each point is FourierTrajectory.at(t), t the
    point's stamp less the first point's (the first tick the publisher heard), bit for bit."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock
    traj, data = excitation(PUMA)
    path = tmp_path / "exc.yaml"
    path.write_text(yaml.safe_dump(data))
    if not rclpy.ok():
        rclpy.init()
    ns = "/x" + uuid.uuid4().hex[:10]
    proc = NodeProcess("-p", "model:=puma560", "-p", f"excitation_file:={path}", "-p", "rate:=50.0",
                       "-p", "use_sim_time:=true", "-r", f"/clock:={ns}/clock", ns=ns,
                       cmd=command("trajectory_publisher"))
    node = rclpy.create_node("exc_test_" + uuid.uuid4().hex[:6], namespace=ns)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    got = []
    sub = node.create_subscription(JointTrajectory, f"{ns}/reference", got.append, qos.REFERENCE)
    clock = node.create_publisher(Clock, f"{ns}/clock", 10)

    def spin_until(cond, timeout=60.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)
            if cond():
                return True
        return False

    try:
        assert spin_until(lambda: sub.get_publisher_count() >= 1 and clock.get_subscription_count() >= 1), proc.log()
        ticks, t_ns = [], 1000 * 10**9
        while len(got) < 30 and len(ticks) < 3000:
            clock.publish(Clock(clock=rclpy.time.Time(nanoseconds=t_ns).to_msg()))
            ticks.append(t_ns)
            t_ns += 10_000_000
            spin_until(lambda: False, 0.01)
        assert len(got) >= 30, proc.log()
        stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got]
        assert set(stamps) <= set(ticks) and all(b > a for a, b in zip(stamps, stamps[1:]))

        def matches(t0):
            for m, s in zip(got, stamps):
                q, qd, qdd = traj.at(np.array([(s - t0) * 1e-9]))
                p = m.points[0]
                if (list(p.positions), list(p.velocities), list(p.accelerations)) != (
                        q[0].tolist(), qd[0].tolist(), qdd[0].tolist()):
                    return False
            return True
        assert list(got[0].joint_names) == PUMA.joint_names and len(got[0].points) == 1
        t0s = [t for t in ticks if t <= stamps[0] and matches(t)]
        assert len(t0s) == 1, t0s                     # one start time explains every point exactly
        assert not matches(t0s[0] - 10_000_000)
        cli = node.create_client(SetParameters, f"{ns}/trajectory_publisher/set_parameters")
        assert cli.wait_for_service(timeout_sec=30.0)
        fut = cli.call_async(SetParameters.Request(parameters=[
            Parameter("speed_scale", Parameter.Type.DOUBLE, 2.0).to_parameter_msg()]))
        assert spin_until(fut.done, 30.0)
        res = fut.result().results[0]
        assert not res.successful and "excitation_file" in res.reason
    finally:
        node.destroy_node()
        rc, _ = proc.stop()
    assert rc == 0, proc.log()


def test_a_bad_excitation_file_stops_the_publisher_with_its_reason(tmp_path):
    _, data = excitation(load_model("planar2"))      # two joints, not puma560's six
    path = tmp_path / "planar2.yaml"
    path.write_text(yaml.safe_dump(data))
    proc = NodeProcess("-p", "model:=puma560", "-p", f"excitation_file:={path}", ns="/x" + uuid.uuid4().hex[:10],
                       cmd=command("trajectory_publisher"))
    try:
        proc.proc.wait(timeout=60)
        assert proc.proc.returncode != 0
        log = proc.log()
        assert "excitation_file" in log and "do not match the model" in log and "Traceback" not in log, log
    finally:
        proc.close()
