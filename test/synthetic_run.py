"""A computed run written as the node would have recorded it, without a running node.

    rec = BagRecorder(tmp_path, prefix="run")
    record_split_run(rec, model.joint_names, stamps_ns, q, qd, qdd, split_torques(model, q, qd, qdd))
    rec.close()

Test support (tests import it as ``synthetic_run``; benchmarks put test/ on sys.path): a bag of the
node's topics (``ledyn_ros.bags.topics``) with known contents, written through the product's own
writer, ``ledyn_ros.ros.recording.BagRecorder``.
"""
from __future__ import annotations

from ledyn_ros.bags import topics
from ledyn_ros.dynamics.metric import coriolis_error_pct
from ledyn_ros.ros.recording import BagRecorder


def record_split_run(rec: BagRecorder, joint_names, stamps_ns, q, qd, qdd, split, loads=None,
                     state_source: str = "reference", namespace: str = topics.NODE_NAMESPACE,
                     error_pct=None, effort_command: bool = True, log_delay_ns: int = 0,
                     state_order=None) -> int:
    """Record a computed run the way the node does: for each sample its input
    state (``reference`` JointTrajectory or ``joint_states`` JointState), a ``payload`` message
    whenever the load (kg) changes, and the outputs ``<ns>/{inertial,coriolis,gravity,total,
    coriolis_error}`` (JointState, efforts, stamped with the state's stamp) and
    ``<ns>/effort_command``. ``split``: a TorqueSplit of (N, n) arrays. Returns the messages written.

    For tests, benchmarks and demos without a running node; log time = stamp + ``log_delay_ns``.
    ``state_order``: a permutation of the joints for the input messages (a real arm's
    ``joint_states`` need not be in model order; the outputs always are).
    """
    from geometry_msgs.msg import InertiaStamped
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    from trajectory_msgs.msg import JointTrajectory

    from ledyn_ros.ros import qos as node_qos
    from ledyn_ros.ros.conversions import payload_msg, reference_msg, state_msg, time_msg
    names = list(joint_names)
    perm = list(range(len(names))) if state_order is None else [int(k) for k in state_order]
    in_names = [names[k] for k in perm]
    N = len(stamps_ns)
    if error_pct is None:
        error_pct = coriolis_error_pct(split)
    reference = state_source == topics.REFERENCE
    in_topic = topics.REFERENCE if reference else topics.JOINT_STATES
    rec.add_topic(in_topic, JointTrajectory if reference else JointState,
                  node_qos.REFERENCE if reference else node_qos.JOINT_STATES)
    rec.add_topic(topics.PAYLOAD, InertiaStamped, node_qos.PAYLOAD)
    parts = dict(zip(topics.OUTPUT_KINDS, (split.inertial, split.coriolis, split.gravity, split.total,
                                           error_pct)))
    for k in parts:
        rec.add_topic(topics.output_topic(k, namespace), JointState, node_qos.OUTPUT)
    command_topic = topics.output_topic(topics.EFFORT_COMMAND, namespace)
    if effort_command:
        rec.add_topic(command_topic, Float64MultiArray, node_qos.OUTPUT)
    written = 0
    last_load = None
    for i in range(N):
        t = int(stamps_ns[i])
        stamp = time_msg(t)
        log = t + int(log_delay_ns)
        load = float(loads[i]) if loads is not None else 0.0
        if loads is not None and load != last_load:
            written += rec.write(topics.PAYLOAD, payload_msg(load, stamp_ns=t), log, t)
            last_load = load
        if reference:
            m = reference_msg(in_names, q[i][perm], qd[i][perm], qdd[i][perm], t)
        else:
            m = state_msg(stamp, in_names, position=q[i][perm], velocity=qd[i][perm])
        written += rec.write(in_topic, m, log, t)
        for k, arr in parts.items():
            written += rec.write(topics.output_topic(k, namespace), state_msg(stamp, names, effort=arr[i]),
                                 log + 1, t)
        if effort_command:
            written += rec.write(command_topic,
                                 Float64MultiArray(data=split.total[i].tolist()), log + 1, t)
    return written
