"""scripts/netns-run, which every ROS process of the project starts through, in its two modes.

Both: a domain of its own and Fast DDS held to 127.0.0.1 by config/fastdds_loopback.xml.
"namespace" (where one can be made): also only loopback in sight, and a private /dev/shm; the tests
of that are marked ``needs_netns`` and run in that mode only. "fallback" (no namespace possible):
one line says so. The fallback's loopback guarantee is tested by scripts/fallback-check: as user
nobody, with namespace creation made to fail, inside an outer namespace holding a stand-in LAN
interface, the node answers, every port of the domain is on 127.0.0.1, and no packet crosses the
LAN interface; the same checks see the other interfaces and the LAN traffic when ROS runs without
the profile (so they can fail).
"""
import json
import os
import subprocess
import sys
import uuid
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "netns-run"
FALLBACK_CHECK = ROOT / "scripts" / "fallback-check"
PROFILE = ROOT / "config" / "fastdds_loopback.xml"
PROBE = ROOT / "test" / "loopback_probe.py"
PYTHON = Path(sys.executable)          # the suite's venv (make test: .venv-test)
RUN_ENV = ("LEDYN_IN_NETNS", "LEDYN_NETNS_MODE", "ROS_DOMAIN_ID", "FASTRTPS_DEFAULT_PROFILES_FILE",
           "ROS_AUTOMATIC_DISCOVERY_RANGE")
FAILING_UNSHARE = "#!/bin/sh\necho 'unshare: stand-in of the test: no namespaces' >&2\nexit 1\n"


def fresh_env(**extra) -> dict:
    """The caller's environment without what an enclosing run set: netns-run starts afresh."""
    env = {k: v for k, v in os.environ.items() if k not in RUN_ENV}
    env.update(extra)
    return env


def run_inside(cmd: str, **env_extra) -> subprocess.CompletedProcess:
    return subprocess.run([str(SCRIPT), "bash", "-c", cmd], capture_output=True, text=True,
                          env=fresh_env(**env_extra), timeout=60)


@pytest.fixture
def failing_unshare(tmp_path) -> str:
    """A PATH whose 'unshare' always fails, as on a machine without usable namespaces."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "unshare").write_text(FAILING_UNSHARE)
    (bin_dir / "unshare").chmod(0o755)
    return f"{bin_dir}:{os.environ['PATH']}"


def env_of(stdout: str) -> dict:
    return dict(line.split("=", 1) for line in stdout.split() if "=" in line)


SHOW_ENV = ("echo MODE=$LEDYN_NETNS_MODE RANGE=$ROS_AUTOMATIC_DISCOVERY_RANGE DOMAIN=$ROS_DOMAIN_ID "
            "PROFILE=$FASTRTPS_DEFAULT_PROFILES_FILE RMW=$RMW_IMPLEMENTATION NET=$(readlink /proc/self/ns/net) "
            "LOCALHOST_ONLY=${ROS_LOCALHOST_ONLY:-unset}")


def test_every_run_gets_the_loopback_configuration():
    out = run_inside(SHOW_ENV, ROS_LOCALHOST_ONLY="1")
    assert out.returncode == 0, out.stderr
    env = env_of(out.stdout)
    assert env["MODE"] in ("namespace", "fallback")
    assert env["RANGE"] == "LOCALHOST"
    assert env["PROFILE"] == str(PROFILE)
    assert env["RMW"] == "rmw_fastrtps_cpp"
    assert 1 <= int(env["DOMAIN"]) <= 100
    assert env["LOCALHOST_ONLY"] == "unset"           # it would force rmw_fastrtps's own transport


def test_domain_id_given_is_kept():
    out = run_inside("echo $ROS_DOMAIN_ID", ROS_DOMAIN_ID="42")
    assert out.stdout.strip() == "42", out


def test_no_command_is_a_usage_error():
    out = subprocess.run([str(SCRIPT)], capture_output=True, text=True, timeout=30)
    assert out.returncode == 2 and "usage" in out.stderr


def test_fallback_when_no_namespace_can_be_made(failing_unshare):
    out = run_inside(SHOW_ENV + "; exit 7", PATH=failing_unshare)
    assert out.returncode == 7, out.stderr              # the command's own status comes through
    lines = out.stderr.splitlines()
    assert len(lines) == 1, out.stderr                  # one clear line, naming why and what holds
    assert lines[0].startswith("netns-run: fallback: no network namespace")
    assert "stand-in of the test" in lines[0]           # the failing unshare was reached
    assert str(PROFILE) in lines[0] and "127.0.0.1" in lines[0]
    env = env_of(out.stdout)
    assert env["MODE"] == "fallback" and env["RANGE"] == "LOCALHOST"
    assert env["PROFILE"] == str(PROFILE) and env["RMW"] == "rmw_fastrtps_cpp"
    assert env["NET"] == os.readlink("/proc/self/ns/net")     # no namespace of its own: ours
    assert f"ROS_DOMAIN_ID={env['DOMAIN']}" in lines[0]


def test_fallback_refuses_a_middleware_the_profile_does_not_hold(failing_unshare):
    out = run_inside("echo RAN", PATH=failing_unshare, RMW_IMPLEMENTATION="rmw_cyclonedds_cpp")
    assert out.returncode == 1 and "RAN" not in out.stdout
    assert "rmw_cyclonedds_cpp is not Fast DDS" in out.stderr and "refusing" in out.stderr


def test_the_profile_holds_fast_dds_to_loopback():
    ns = {"d": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ET.parse(PROFILE).getroot()
    transports = {t.findtext("d:transport_id", namespaces=ns): t
                  for t in root.iterfind("d:profiles/d:transport_descriptors/d:transport_descriptor", ns)}
    kinds = sorted(t.findtext("d:type", namespaces=ns) for t in transports.values())
    assert kinds == ["SHM", "UDPv4"]
    udp = next(t for t in transports.values() if t.findtext("d:type", namespaces=ns) == "UDPv4")
    assert [a.text for a in udp.iterfind("d:interfaceWhiteList/d:address", ns)] == ["127.0.0.1"]
    participants = root.findall("d:profiles/d:participant", ns)
    assert len(participants) == 1 and participants[0].get("is_default_profile") == "true"
    rtps = participants[0].find("d:rtps", ns)
    assert rtps.findtext("d:useBuiltinTransports", namespaces=ns) == "false"
    assert sorted(e.text for e in rtps.iterfind("d:userTransports/d:transport_id", ns)) == sorted(transports)
    builtin = rtps.find("d:builtin", ns)
    for kind in ("initialPeersList", "metatrafficUnicastLocatorList"):
        addrs = [a.text for a in builtin.iterfind(f"d:{kind}/d:locator/*/d:address", ns)]
        assert addrs == ["127.0.0.1"], (kind, addrs)
    assert builtin.find("d:metatrafficMulticastLocatorList", ns) is None


# ---- the namespace mode itself ------------------------------------------------------------------

@pytest.mark.needs_netns
def test_only_loopback_in_the_namespace():
    out = run_inside("ip -o link; echo MODE=$LEDYN_NETNS_MODE; ip -o addr show lo")
    assert out.returncode == 0, out.stderr
    assert "MODE=namespace" in out.stdout and "fallback" not in out.stderr
    links = [line.split(":")[1].strip() for line in out.stdout.splitlines() if ": " in line and "link/" in line]
    assert links == ["lo"], out.stdout
    assert "state UP" in out.stdout or "LOWER_UP" in out.stdout
    assert "127.0.0.1" in out.stdout


@pytest.mark.needs_netns
def test_private_dev_shm_that_vanishes_with_the_run():
    name = f"ledyn_probe_{uuid.uuid4().hex}"
    out = run_inside(f"grep ' /dev/shm ' /proc/mounts; touch /dev/shm/{name} && ls /dev/shm")
    assert out.returncode == 0, out.stderr
    mounts = [line for line in out.stdout.splitlines() if " /dev/shm " in line]
    assert mounts[-1].startswith("ledyn_shm /dev/shm tmpfs"), out.stdout   # the last one mounted wins
    assert name in out.stdout                         # the run's processes share it ...
    assert not (Path("/dev/shm") / name).exists()     # ... nobody outside sees it, and it is gone


# ---- the fallback's guarantee, checked where it is safe to -------------------------------------

def inet_sockets(sockets) -> list:
    return [s for s in sockets if s[0] in ("udp", "udp6", "tcp", "tcp6")]


@pytest.mark.needs_netns
def test_fallback_as_an_ordinary_user_keeps_the_node_on_loopback():
    """Needs the namespace mode and root: scripts/fallback-check makes an outer namespace (with a
    stand-in LAN interface, 192.0.2.1) and runs netns-run there as nobody, unshare failing."""
    if os.geteuid() != 0:
        pytest.fail("the namespace mode ran as non-root: fallback-check needs root; run make test as root")
    out = subprocess.run([str(FALLBACK_CHECK), str(SCRIPT), str(PYTHON), str(PROBE)], capture_output=True,
                         text=True, env=fresh_env(), timeout=240, cwd=ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stderr.count("netns-run: fallback: no network namespace") == 1, out.stderr
    assert "stand-in of scripts/fallback-check" in out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["uid"] != 0 and r["cap_eff"] == 0                       # an ordinary user
    assert "ledyn_lan0 192.0.2.1/24" in r["ipv4"]                    # another interface is there
    assert r["env"]["LEDYN_NETNS_MODE"] == "fallback"
    assert r["answered"], r                                          # pub/sub both ways, right values
    node, own = inet_sockets(r["node_sockets"]), inet_sockets(r["own_sockets"])
    assert node and own, r                                           # the listing found sockets
    # every port of the domain (where peers are told to send: discovery and data) is on loopback;
    # what binds beyond it is rmw_fastrtps's LOCALHOST send transport, on kernel-chosen ports
    domain = int(r["env"]["ROS_DOMAIN_ID"])
    rtps = range(7400 + 250 * domain, 7400 + 250 * (domain + 1))
    assert any(s[2] in rtps for s in node) and any(s[2] in rtps for s in own), r
    assert {s[1] for s in node + own if s[2] in rtps} == {"127.0.0.1"}, r
    low, high = r["ephemeral_ports"]
    assert all(low <= s[2] <= high for s in node + own if s[1] != "127.0.0.1"), r
    assert r["interface_packets"]["ledyn_lan0"] == [0, 0], r         # and nothing crossed the LAN


def probe_without_profile(discovery_range: str) -> dict:
    """The fallback check's probe (in-process pub/sub) with ROS as its defaults have it: no
    netns-run, no profile, the given discovery range. Needs root and the namespace mode."""
    if os.geteuid() != 0:
        pytest.fail("the namespace mode ran as non-root: fallback-check needs root; run make test as root")
    out = subprocess.run([str(FALLBACK_CHECK), "env", "LEDYN_IN_NETNS=1",
                          f"ROS_AUTOMATIC_DISCOVERY_RANGE={discovery_range}", str(PYTHON), str(PROBE), "--in-process"],
                         capture_output=True, text=True, env=fresh_env(), timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["answered"] and r["env"]["FASTRTPS_DEFAULT_PROFILES_FILE"] is None, r
    return r


@pytest.mark.needs_netns
def test_the_socket_check_sees_other_interfaces():
    """The same check, ROS with LOCALHOST discovery alone: its sockets bind 0.0.0.0 and the stand-in
    interface's address."""
    bound = {s[1] for s in inet_sockets(probe_without_profile("LOCALHOST")["own_sockets"])}
    assert bound - {"127.0.0.1"}                                     # e.g. 0.0.0.0, 192.0.2.1


@pytest.mark.needs_netns
def test_the_packet_count_sees_traffic_on_the_lan():
    """The packet count of the fallback check, with ROS discovering by multicast (SYSTEM_DEFAULT):
    packets go out on the stand-in LAN interface, so a count of zero means something."""
    r = probe_without_profile("SYSTEM_DEFAULT")
    assert r["interface_packets"]["ledyn_lan0"][1] > 0, r


def test_xdist_workers_get_domains_of_their_own():
    """make test's workers (pytest-xdist gw0, gw1, ...) each move the run's domain on by their index,
    staying in netns-run's 1..100, so two workers never share a ROS graph."""
    from conftest import worker_domain
    for base in (1, 37, 99, 100):
        domains = [int(worker_domain(str(base), f"gw{k}")) for k in range(4)]
        assert len(set(domains)) == 4 and all(1 <= d <= 100 for d in domains), (base, domains)
        assert domains[0] == base
    assert worker_domain("100", "gw1") == "1"
    with pytest.raises(ValueError, match="outside 1..100"):
        worker_domain("0", "gw0")
