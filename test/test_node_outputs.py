"""The node as its own process, over real rclpy and Fast DDS: every output equals the core's split.

joint_states drive it (acceleration differenced over stamps), joint order shuffled, extra joints,
payload changes in both accepted frames, a zero stamp.
"""
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus

from ledyn_ros.bags.stamps import stamp_ns
from ledyn_ros.dynamics import load_model
from node_support import (check_outputs, live_node, stamp_origin)

pytestmark = pytest.mark.timeout(240)

MODEL = load_model("puma560")
NAMES = MODEL.joint_names


@pytest.fixture(scope="module")
def live():
    # stamps an hour behind the clock, so that a zero stamp (receive time) is never "backwards"
    with live_node(NAMES, time.time_ns() - 3600 * 1_000_000_000) as running:
        yield running


def state(rng, n=6):
    return rng.uniform(-1.5, 1.5, n), rng.uniform(-2.0, 2.0, n)


def test_first_sample_has_zero_acceleration_then_velocities_are_differenced(live, rng):
    proc, client, stamps = live
    q0, qd0 = state(rng)
    t0 = stamps.fresh()
    client.publish_js(NAMES, q0, qd0, t0)
    check_outputs(client.wait_outputs(t0), MODEL, q0, qd0, np.zeros(6), NAMES)

    prev_qd, prev_t = qd0, t0
    for dt_ns in (10_000_000, 1_000_000, 3_500_000):
        q, qd = state(rng)
        t = stamps.next(dt_ns)
        client.publish_js(NAMES, q, qd, t)
        qdd = (qd - prev_qd) / ((t - prev_t) * 1e-9)
        check_outputs(client.wait_outputs(t), MODEL, q, qd, qdd, NAMES)
        prev_qd, prev_t = qd, t
    assert proc.alive()


def test_shuffled_order_and_extra_joints(live, rng):
    proc, client, stamps = live
    order = rng.permutation(6)
    names = [NAMES[i] for i in order] + ["gripper_finger"]
    q, qd = state(rng)
    t = stamps.fresh()
    client.publish_js(names, np.append(q[order], 0.3), np.append(qd[order], -7.0), t)
    outs = client.wait_outputs(t)
    check_outputs(outs, MODEL, q, qd, np.zeros(6), NAMES)      # outputs in model order
    # NaN in an ignored extra joint does not matter either
    q2, qd2 = state(rng)
    t2 = stamps.next()
    client.publish_js(names, np.append(q2[order], np.nan), np.append(qd2[order], np.inf), t2)
    check_outputs(client.wait_outputs(t2), MODEL, q2, qd2, (qd2 - qd) / 0.01, NAMES)


def test_a_burst_of_samples_is_answered_in_full(rng):
    """40 states sent back to back (a sender catching up after a stall): the joint_states reader
    keeps joint_states_depth = 50, so none is dropped while the node works through them. (A node
    of its own: the burst overflows a test client's output readers, which keep 10 per topic.)"""
    with live_node(NAMES, stamp_origin()) as (proc, client, stamps):
        before = client.wait_diag(lambda v: True)
        n = 40
        for _ in range(n):
            q, qd = state(rng)
            client.publish_js(NAMES, q, qd, stamps.next(1_000_000))
        # counted by the node itself
        after = client.wait_diag(lambda v: int(v["computed_total"]) >= int(before["computed_total"]) + n)
        assert int(after["received.joint_states"]) - int(before["received.joint_states"]) == n
        assert int(after["computed_total"]) - int(before["computed_total"]) == n
        assert int(after["rejected_total"]) == int(before["rejected_total"])
        assert proc.alive()


def test_payload_changes_take_effect_on_the_next_sample(live, rng):
    proc, client, stamps = live
    inertia = np.array([[2e-3, 1e-4, 0.0], [1e-4, 3e-3, 0.0], [0.0, 0.0, 4e-3]])
    cases = [(1.5, (0.01, -0.02, 0.08), inertia, "link_6"),
             (0.7, (0.0, 0.0, 0.03), np.eye(3) * 1e-4, "link_6_frame"),
             (0.0, (0.0, 0.0, 0.0), np.zeros((3, 3)), "link_6")]
    for mass, com, I, frame in cases:
        client.publish_payload(mass, com, I, frame)
        client.wait_diag(lambda v, m=mass: float(v["payload_mass_kg"]) == m)
        loaded = MODEL.with_payload(mass, com=com, inertia=I, payload_model="rigid_body")
        q, qd = state(rng)
        t = stamps.fresh()
        client.publish_js(NAMES, q, qd, t)
        check_outputs(client.wait_outputs(t), loaded, q, qd, np.zeros(6), NAMES)
        if mass > 0:
            values = client.diag_values()
            assert values["payload_frame"] == frame
            np.testing.assert_allclose([float(x) for x in values["payload_com_m"].split()], com)


def test_zero_stamp_uses_receive_time(live, rng):
    proc, client, stamps = live
    before = time.time_ns()
    q, qd = state(rng)
    n_total = len(client.got["total"])
    client.publish_js(NAMES, q, qd, 0)
    assert client.spin_until(lambda: len(client.got["total"]) > n_total)
    msg = client.got["total"][-1]
    t = stamp_ns(msg.header.stamp)
    assert before <= t <= time.time_ns()
    # an hour after the last stamp: a new estimate, zero acceleration
    check_outputs(client.wait_outputs(t), MODEL, q, qd, np.zeros(6), NAMES)
    stamps.t = time.time_ns() + 1_000_000_000       # later tests stay ahead of the receive time


def test_diagnostics_report_rate_timing_and_payload(live, rng):
    proc, client, stamps = live
    values = client.wait_diag(lambda v: int(v["computed_total"]) > 0)
    assert values["model"] == "puma560"
    assert values["state_source"] == "joint_states"
    assert values["joint_names"] == ",".join(NAMES)
    assert float(values["compute_time_mean_us"] if values["compute_time_mean_us"] != "n/a" else 0) >= 0
    for key in ("input_rate_hz", "output_rate_hz", "rejected_total", "rejected.non_finite",
                "payload_mass_kg", "recorder", "rerun", "acceleration_not_estimated"):
        assert key in values, key
    assert int(values["acceleration_not_estimated"]) >= 1
    # the node runs the machine-code kernels (test_jit.py holds them against the CPython ones)
    assert values["kernels"].startswith("compiled by numba"), values["kernels"]
    # a burst of inputs shows as a non-zero input rate and a computation time (in a diagnostics
    # message that may arrive while the burst is still being sent)
    since = len(client.diagnostics)
    for _ in range(20):
        q, qd = state(rng)
        client.publish_js(NAMES, q, qd, stamps.next(1_000_000))
        client.spin_for(0.005)
    values = client.wait_diag(lambda v: float(v["input_rate_hz"]) > 0 and v["compute_time_mean_us"] != "n/a",
                              since=since)
    assert float(values["compute_time_max_us"]) >= float(values["compute_time_mean_us"]) > 0
    assert values["_level"] == DiagnosticStatus.OK and proc.alive()
