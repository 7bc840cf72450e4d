"""Run inside scripts/netns-run by test_netns_run.py (no tests here): the inverse dynamics node as a
child process, answered over ROS by this process, then every socket of both listed from /proc.

    python test/loopback_probe.py [--in-process]

Prints one JSON object: who ran it (uid, effective capabilities, the interfaces it sees), the
environment netns-run set, whether the node's answer matched the core, the sockets (protocol,
local address, port) of the node and of this process, the kernel's ephemeral port range, and the
packets every interface but ``lo`` sent and received during the run (from /proc/net/dev). ``--in-process``: no node, a
publisher and a subscription of this process only (a quick control for the socket listing).
"""
from __future__ import annotations

import json
import os
import re
import socket
import struct
import subprocess
import sys

ENV_KEYS = ("LEDYN_NETNS_MODE", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID",
            "FASTRTPS_DEFAULT_PROFILES_FILE", "RMW_IMPLEMENTATION")


def _address(hex_addr: str, proto: str) -> tuple[str, int]:
    ip, port = hex_addr.split(":")
    raw = bytes.fromhex(ip)
    if proto.endswith("6"):
        words = struct.unpack("<4I", raw)                 # four host-order 32-bit words
        text = socket.inet_ntop(socket.AF_INET6, struct.pack(">4I", *words))
    else:
        text = socket.inet_ntop(socket.AF_INET, struct.pack(">I", struct.unpack("<I", raw)[0]))
    return text, int(port, 16)


def sockets_of(pid) -> list[list]:
    """[proto, local address, port] of every UDP/TCP socket process ``pid`` holds (from /proc)."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            m = re.fullmatch(r"socket:\[(\d+)\]", os.readlink(f"/proc/{pid}/fd/{fd}"))
        except OSError:
            continue
        if m:
            inodes.add(m.group(1))
    out = []
    for proto in ("udp", "udp6", "tcp", "tcp6"):
        with open(f"/proc/{pid}/net/{proto}") as f:
            next(f)
            for line in f:
                fields = line.split()
                if fields[9] in inodes:
                    out.append([proto, *_address(fields[1], proto)])
    return out


def interface_packets() -> dict:
    """{interface: [received, sent]} packets of every interface but lo (this network namespace's)."""
    out = {}
    with open("/proc/net/dev") as f:
        for line in list(f)[2:]:
            name, fields = line.split(":", 1)
            fields = fields.split()
            if name.strip() != "lo":
                out[name.strip()] = [int(fields[1]), int(fields[9])]
    return out


def identity() -> dict:
    status = open("/proc/self/status").read()
    cap_eff = int(re.search(r"^CapEff:\s*([0-9a-f]+)", status, re.M).group(1), 16)
    links = subprocess.run(["ip", "-o", "-4", "addr"], capture_output=True, text=True).stdout
    return {"uid": os.getuid(), "cap_eff": cap_eff,
            "ipv4": sorted(f"{ln.split()[1]} {ln.split()[3]}" for ln in links.splitlines()),
            "env": {k: os.environ.get(k) for k in ENV_KEYS},
            "ephemeral_ports": [int(p) for p in open("/proc/sys/net/ipv4/ip_local_port_range").read().split()]}


def in_process() -> dict:
    import time

    import rclpy
    from std_msgs.msg import String
    rclpy.init()
    node = rclpy.create_node("loopback_probe")
    got = []
    node.create_subscription(String, "loopback_probe", lambda m: got.append(m.data), 10)
    pub = node.create_publisher(String, "loopback_probe", 10)
    end = time.monotonic() + 30
    while not got and time.monotonic() < end:
        pub.publish(String(data="probe"))
        rclpy.spin_once(node, timeout_sec=0.1)
    result = {"answered": got[:1] == ["probe"], "own_sockets": sockets_of("self")}
    node.destroy_node()
    rclpy.shutdown()
    return result


def with_node() -> dict:
    import numpy as np
    from node_support import TOL, expected, live_node
    from ledyn_ros.dynamics import load_model
    model = load_model("puma560")
    names = model.joint_names
    q, qd = np.full(6, 0.4), np.full(6, 0.5)
    with live_node(names, 1_000_000_000) as (proc, client, stamps):
        t0 = stamps.next()
        client.publish_js(names, q - 0.005, qd - 0.005, t0)     # two states: q̈ by differencing
        client.wait_outputs(t0)
        t1 = stamps.next()
        client.publish_js(names, q, qd, t1)
        outs = client.wait_outputs(t1)
        qdd = (np.full(6, 0.005) / 0.01)
        exp = expected(model, q, qd, qdd)
        answered = bool(np.allclose(np.asarray(outs["total"].effort), exp["total"], rtol=0, atol=TOL))
        return {"answered": answered, "node_pid": proc.proc.pid, "node_sockets": sockets_of(proc.proc.pid),
                "own_sockets": sockets_of("self")}


if __name__ == "__main__":
    result = identity()
    before = interface_packets()
    result.update(in_process() if "--in-process" in sys.argv[1:] else with_node())
    after = interface_packets()
    result["interface_packets"] = {k: [a - b for a, b in zip(after[k], before.get(k, [0, 0]))] for k in after}
    print(json.dumps(result))
