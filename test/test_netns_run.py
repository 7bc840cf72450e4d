"""scripts/netns-run, which every ROS process of the project starts through: only loopback, ROS
discovery on localhost, a domain of its own, and a private /dev/shm that no other run sees."""
import os
import subprocess
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "netns-run"


def run_inside(cmd: str, **env_extra) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("LEDYN_IN_NETNS", "ROS_DOMAIN_ID")}
    env.update(env_extra)
    return subprocess.run([str(SCRIPT), "bash", "-c", cmd], capture_output=True, text=True, env=env, timeout=60)


def test_only_loopback_and_ros_kept_local():
    out = run_inside("ip -o link; echo RANGE=$ROS_AUTOMATIC_DISCOVERY_RANGE DOMAIN=$ROS_DOMAIN_ID; "
                     "ip -o addr show lo")
    assert out.returncode == 0, out.stderr
    links = [line.split(":")[1].strip() for line in out.stdout.splitlines() if ": " in line and "link/" in line]
    assert links == ["lo"], out.stdout
    assert "state UP" in out.stdout or "LOWER_UP" in out.stdout
    assert "RANGE=LOCALHOST" in out.stdout
    domain = int(out.stdout.split("DOMAIN=")[1].split()[0])
    assert 1 <= domain <= 100
    assert "127.0.0.1" in out.stdout


def test_domain_id_given_is_kept():
    out = run_inside("echo $ROS_DOMAIN_ID", ROS_DOMAIN_ID="42")
    assert out.stdout.strip() == "42", out


def test_private_dev_shm_that_vanishes_with_the_run():
    name = f"ledyn_probe_{uuid.uuid4().hex}"
    out = run_inside(f"grep ' /dev/shm ' /proc/mounts; touch /dev/shm/{name} && ls /dev/shm")
    assert out.returncode == 0, out.stderr
    mounts = [line for line in out.stdout.splitlines() if " /dev/shm " in line]
    assert mounts[-1].startswith("ledyn_shm /dev/shm tmpfs"), out.stdout   # the last one mounted wins
    assert name in out.stdout                         # the run's processes share it ...
    assert not (Path("/dev/shm") / name).exists()     # ... nobody outside sees it, and it is gone


def test_no_command_is_a_usage_error():
    out = subprocess.run([str(SCRIPT)], capture_output=True, text=True, timeout=30)
    assert out.returncode == 2 and "usage" in out.stderr
