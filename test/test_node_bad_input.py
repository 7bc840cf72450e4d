"""Bad input, over real rclpy: each case is rejected (nothing published from it), counted by reason in
diagnostics, warned about (throttled), and the next good message is answered normally. Also the
run-time parameter checks.
"""
import time

import numpy as np
import pytest

from rclpy.serialization import serialize_message

from ledyn_ros.dynamics import load_model
from node_support import (REFERENCE_COMMAND, check_outputs, live_node, stamp_origin)

pytestmark = pytest.mark.timeout(300)

MODEL = load_model("puma560")
NAMES = MODEL.joint_names
GOOD_INERTIA = np.diag([2e-3, 3e-3, 4e-3])


@pytest.fixture(scope="module")
def live():
    with live_node(NAMES, stamp_origin()) as running:
        yield running


def rejected(client, reason) -> int:
    values = client.wait_diag(lambda v: True)
    return int(values[f"rejected.{reason}"])


def check_rejected_then_answered(live, rng, reason, publish_bad, model=MODEL, times=1):
    """``publish_bad(t_ns)`` is rejected for ``reason``; a good state right after is answered."""
    proc, client, stamps = live
    before = rejected(client, reason)
    bad_stamps = []
    for _ in range(times):
        tb = stamps.fresh()
        publish_bad(tb)
        bad_stamps.append(tb)
    q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
    tg = stamps.fresh()
    client.publish_js(NAMES, q, qd, tg)
    check_outputs(client.wait_outputs(tg), model, q, qd, np.zeros(6), NAMES)
    assert not any(client.answered(tb) for tb in bad_stamps), f"{reason}: a rejected message was answered"
    client.wait_diag(lambda v: int(v[f"rejected.{reason}"]) == before + times)
    assert f"({reason})" in proc.log(), proc.log()
    assert proc.alive()


def test_a_part_never_completed_is_stale_and_warned_once_per_period(live, rng):
    """Once every model joint has been named, a message with a joint the model lacks in place of one
    it needs is a part (joint_states in several messages): never answered on its own. The next part
    2 s on gives its state up (stale_joint, warned), the good state after gives up the second."""
    proc, client, stamps = live
    names = list(NAMES)
    names[2] = "elbow"
    check_rejected_then_answered(live, rng, "stale_joint",
                                 lambda t: client.publish_js(names, np.zeros(6), np.zeros(6), t), times=2)
    assert proc.log().count("(stale_joint)") == 1       # throttled: the second one is only counted


def test_positions_only_are_answered_with_the_velocity_estimated(live, rng):
    """joint_states without velocities (joint_state_publisher, position-controlled drivers): the
    first is taken, not answered; then q̇ from positions, the same floats as the ROS-free Session."""
    from ledyn_ros.pipeline.session import Config, Sample, Session
    proc, client, stamps = live
    before = int(client.wait_diag(lambda v: True)["velocity_estimated"])
    ref = Session(Config())
    ref.set_model(MODEL)
    base, q0, w = stamps.fresh(), rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
    ts = [base + k * 5_000_000 for k in range(4)]
    stamps.t = ts[-1]
    for k, t in enumerate(ts):
        q = q0 + w * np.sin(k * 0.05)
        expect = ref.joint_state(t, NAMES, q, [], t)
        client.publish_js(NAMES, q, np.zeros(0), t)
        if k == 0:
            assert expect is None
            continue
        assert isinstance(expect, Sample)
        ref.commit(expect)
        out = client.wait_outputs(t)
        assert list(out["total"].effort) == list(expect.total)              # bit for bit
    assert not client.answered(ts[0])
    client.wait_diag(lambda v: int(v["velocity_estimated"]) == before + 3)
    assert "q̇ estimated from positions" in proc.log()


@pytest.mark.parametrize("reason, make", [
    ("missing_joint", lambda: ([], np.zeros(0), np.zeros(0))),        # no names (5 of 6 are a part now)
    ("duplicate_joint", lambda: (NAMES + NAMES[:1], np.zeros(7), np.zeros(7))),
    ("length_mismatch", lambda: (NAMES, np.zeros(5), np.zeros(6))),
    ("length_mismatch", lambda: (NAMES, np.zeros(6), np.zeros(7))),
    ("empty_position", lambda: (NAMES, np.zeros(0), np.zeros(6))),
    ("non_finite", lambda: (NAMES, np.array([0, 0, np.nan, 0, 0, 0.0]), np.zeros(6))),
    ("non_finite", lambda: (NAMES, np.zeros(6), np.array([0, 0, 0, 0, 0, np.inf]))),
])
def test_bad_joint_states(live, rng, reason, make):
    proc, client, stamps = live
    names, q, qd = make()
    check_rejected_then_answered(live, rng, reason, lambda t: client.publish_js(names, q, qd, t))


def test_bytes_that_are_no_joint_state_are_rejected_as_malformed(live, rng):
    """joint_states is read from raw CDR (ledyn_ros/ros/cdr.py): a publisher that sends broken
    bytes -- cut short, an unknown encapsulation, a name count past the end -- is rejected."""
    proc, client, stamps = live
    sent = []

    def publish_bad(t):
        raw = bytes(serialize_message(client.js_msg(NAMES, np.zeros(6), np.zeros(6), t)))
        variants = [raw[:40], b"\x00\x07\x00\x00" + raw[4:], raw[:16] + b"\xff\xff\xff\x7f" + raw[20:]]
        data = variants[len(sent)]
        sent.append(data)
        client.pub_js.publish(data)
    check_rejected_then_answered(live, rng, "malformed", publish_bad, times=3)


def test_rejected_sample_does_not_enter_the_acceleration_estimate(live, rng):
    proc, client, stamps = live
    q1, qd1 = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
    t1 = stamps.fresh()
    client.publish_js(NAMES, q1, qd1, t1)
    client.wait_outputs(t1)
    client.publish_js(NAMES, q1, np.full(6, np.nan), stamps.next(5_000_000))
    q2, qd2 = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
    t2 = stamps.next(5_000_000)
    client.publish_js(NAMES, q2, qd2, t2)
    check_outputs(client.wait_outputs(t2), MODEL, q2, qd2, (qd2 - qd1) / ((t2 - t1) * 1e-9), NAMES)


@pytest.mark.parametrize("reason, offset_ns", [("stamp_backwards", -1_000_000), ("stamp_repeated", 0)])
def test_stamp_backwards_or_repeated(live, rng, reason, offset_ns):
    proc, client, stamps = live
    q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
    t1 = stamps.fresh()
    client.publish_js(NAMES, q, qd, t1)
    check_outputs(client.wait_outputs(t1), MODEL, q, qd, np.zeros(6), NAMES)
    before = rejected(client, reason)
    n_total = len(client.got["total"])
    client.publish_js(NAMES, q + 0.1, qd, t1 + offset_ns)
    t2 = stamps.next()
    client.publish_js(NAMES, q, qd, t2)
    client.wait_outputs(t2)
    assert len(client.got["total"]) == n_total + 1          # only the good one
    client.wait_diag(lambda v: int(v[f"rejected.{reason}"]) == before + 1)


def good_payload_model(client, mass=1.2, com=(0.0, 0.01, 0.05)):
    client.publish_payload(mass, com, GOOD_INERTIA, "link_6")
    client.wait_diag(lambda v: float(v["payload_mass_kg"]) == mass)
    return MODEL.with_payload(mass, com=com, inertia=GOOD_INERTIA)


@pytest.mark.parametrize("reason, mass, com, inertia, frame", [
    ("payload_mass", -1.0, (0, 0, 0), np.zeros((3, 3)), "link_6"),
    ("payload_non_finite", 1.0, (0, np.nan, 0), np.zeros((3, 3)), "link_6"),
    ("payload_non_finite", np.inf, (0, 0, 0), np.zeros((3, 3)), "link_6"),
    ("payload_inertia", 1.0, (0, 0, 0), np.diag([1e-3, 1e-3, 1.0]), "link_6"),      # I_a + I_b < I_c
    ("payload_inertia", 1.0, (0, 0, 0), np.diag([-1e-3, 1e-3, 1e-3]), "link_6"),    # not PSD
    ("payload_frame", 1.0, (0, 0, 0), np.zeros((3, 3)), "base_link"),
    ("payload_frame", 1.0, (0, 0, 0), np.zeros((3, 3)), ""),
])
def test_bad_payload_keeps_the_last_good_one(live, rng, reason, mass, com, inertia, frame):
    proc, client, stamps = live
    loaded = good_payload_model(client)
    check_rejected_then_answered(live, rng, reason,
                                 lambda t: client.publish_payload(mass, com, inertia, frame), model=loaded)
    assert float(client.diag_values()["payload_mass_kg"]) == 1.2
    client.publish_payload(0.0)
    client.wait_diag(lambda v: float(v["payload_mass_kg"]) == 0.0)


def test_bad_reference_messages(live, rng):
    proc, client, stamps = live
    assert all(r.successful for r in client.set_parameters(state_source="reference"))
    z = np.zeros(6)
    cases = [("no_points", lambda t: client.publish_ref(NAMES, z, z, z, t, points=False)),
             ("empty_acceleration", lambda t: client.publish_ref(NAMES, z, z, [], t)),
             ("empty_velocity", lambda t: client.publish_ref(NAMES, z, [], z, t)),
             ("length_mismatch", lambda t: client.publish_ref(NAMES, z, z, np.zeros(4), t)),
             ("non_finite", lambda t: client.publish_ref(NAMES, z, z, np.full(6, np.nan), t)),
             ("missing_joint", lambda t: client.publish_ref(NAMES[1:], z[1:], z[1:], z[1:], t)),
             # stamp + time_from_start past what a ROS time (int32 seconds) can hold
             ("stamp_range", lambda t: client.publish_ref(NAMES, z, z, z, (2**31 - 1) * 1_000_000_000,
                                                          from_start_ns=5_000_000_000))]
    try:
        for reason, publish_bad in cases:
            before = rejected(client, reason)
            tb = stamps.fresh()
            publish_bad(tb)
            q, qd, qdd = (rng.uniform(-1, 1, 6) for _ in range(3))
            tg = stamps.next()
            client.publish_ref(NAMES, q, qd, qdd, tg)
            check_outputs(client.wait_outputs(tg), MODEL, q, qd, qdd, NAMES, terms=REFERENCE_COMMAND)
            assert not client.answered(tb), reason
            client.wait_diag(lambda v, r=reason, b=before: int(v[f"rejected.{r}"]) == b + 1)
        # backwards in the reference stream
        before = rejected(client, "stamp_backwards")
        client.publish_ref(NAMES, z, z, z, tg - 1)
        tg2 = stamps.next()
        client.publish_ref(NAMES, z, z, z, tg2)
        client.wait_outputs(tg2)
        assert not client.answered(tg - 1)
        client.wait_diag(lambda v: int(v["rejected.stamp_backwards"]) == before + 1)
        # while the reference drives, joint_states are not answered (and not rejected)
        tj = stamps.next()
        client.publish_js(NAMES, z, z, tj)
        client.spin_for(0.3)
        assert not client.answered(tj)
    finally:
        assert all(r.successful for r in client.set_parameters(state_source="joint_states"))


@pytest.mark.parametrize("values, words", [
    ({"state_source": "sideways"}, "state_source"),
    ({"acceleration_cutoff_hz": -1.0}, "range"),
    ({"command_terms": ["inertial", "bogus"]}, "bogus"),
    ({"command_terms": [""]}, "command_terms"),
    ({"payload_model": "cloud"}, "payload_model"),
    ({"model": "stanford"}, "read-only"),
    ({"record": True}, "read-only"),
])
def test_bad_run_time_parameters_are_refused_with_a_reason(live, rng, values, words):
    proc, client, stamps = live
    (result,) = client.set_parameters(**values)
    assert not result.successful
    assert words in result.reason, result.reason
    # nothing changed: the default command (joint_states: coriolis + gravity) still
    q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
    t = stamps.fresh()
    client.publish_js(NAMES, q, qd, t)
    check_outputs(client.wait_outputs(t), MODEL, q, qd, np.zeros(6), NAMES)


def test_run_time_parameters_take_effect(live, rng):
    proc, client, stamps = live
    try:
        assert all(r.successful for r in client.set_parameters(command_terms=["gravity", "inertial"],
                                                               acceleration_cutoff_hz=20.0))
        tau = 1.0 / (2 * np.pi * 20.0)
        t_prev, qd_prev, y = None, None, None
        for k in range(4):
            q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
            t = stamps.fresh() if k == 0 else stamps.next(2_000_000)
            client.publish_js(NAMES, q, qd, t)
            if t_prev is None:
                qdd = np.zeros(6)
            else:
                dt = (t - t_prev) * 1e-9
                raw = (qd - qd_prev) / dt
                y = raw if y is None else y + dt / (dt + tau) * (raw - y)
                qdd = y
            check_outputs(client.wait_outputs(t), MODEL, q, qd, qdd, NAMES, terms=("gravity", "inertial"))
            t_prev, qd_prev = t, qd
        assert all(r.successful for r in client.set_parameters(payload_model="paper"))
        client.publish_payload(2.0, (0.1, 0.0, 0.0), GOOD_INERTIA, "link_6")     # eq. 18: mass only
        client.wait_diag(lambda v: float(v["payload_mass_kg"]) == 2.0 and v["payload_model"] == "paper")
        q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
        t = stamps.fresh()
        client.publish_js(NAMES, q, qd, t)
        check_outputs(client.wait_outputs(t), MODEL.with_payload(2.0, payload_model="paper"), q, qd, np.zeros(6),
                      NAMES, terms=("gravity", "inertial"))
    finally:
        assert all(r.successful for r in client.set_parameters(
            command_terms=[], acceleration_cutoff_hz=0.0,
            payload_model="rigid_body"))
        client.publish_payload(0.0)
        client.wait_diag(lambda v: float(v["payload_mass_kg"]) == 0.0)


def test_no_crash_and_no_traceback(live):
    proc, client, stamps = live
    assert proc.alive()
    assert "Traceback" not in proc.log(), proc.log()
    values = client.wait_diag(lambda v: True)
    assert int(values["rejected_total"]) >= 20
