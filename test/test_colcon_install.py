"""`colcon build` of the package in a fresh workspace: `ros2 run ledyn_ros inverse_dynamics` finds the
executable through ament_index (lib/ledyn_ros/inverse_dynamics in the package prefix), and it starts,
answers a message from its installed copy, and stops on SIGINT.
"""
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ledyn_ros.dynamics import load_model
from node_support import (ROOT, Client, NodeProcess, Stamps, check_outputs, init_rclpy, shutdown_rclpy,
                               stamp_origin, unique_ns)

pytestmark = pytest.mark.timeout(600)

VENV_BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    ws = tmp_path_factory.mktemp("colcon_ws")
    src = ws / "src" / "ledyn_ros"
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    names = [f for f in files.decode().split("\0") if f]
    assert "setup.py" in names and "package.xml" in names
    for name in names:
        if (ROOT / name).is_file():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, src / name)
    env = dict(os.environ, PATH=f"{VENV_BIN}{os.pathsep}{os.environ.get('PATH', '')}",
               COLCON_HOME=str(ws / ".colcon"))
    out = subprocess.run([sys.executable, "-m", "colcon", "build", "--base-paths", "src"], cwd=ws, env=env,
                         capture_output=True, text=True, timeout=540)
    assert out.returncode == 0, out.stdout + out.stderr
    return ws


def test_ament_index_finds_the_installed_executable_and_it_answers(workspace, monkeypatch, rng):
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    install = workspace / "install" / "ledyn_ros"
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(install))
    prefix = Path(get_package_prefix("ledyn_ros"))
    assert prefix == install
    exe = prefix / "lib" / "ledyn_ros" / "inverse_dynamics"
    assert exe.is_file() and os.access(exe, os.X_OK)
    share = Path(get_package_share_directory("ledyn_ros"))
    assert (share / "config" / "inverse_dynamics.yaml").is_file()
    assert (share / "config" / "stanford.yaml").is_file()
    assert (share / "config" / "fastdds_loopback.xml").is_file()     # the loopback profile for users
    assert (share / "launch" / "live.launch.py").is_file()

    # the installed copy of the package, not the source tree, is what runs
    site = next((install / "lib").glob("python3*/site-packages"))
    env = {"PYTHONPATH": f"{site}{os.pathsep}{os.environ.get('PYTHONPATH', '')}", "AMENT_PREFIX_PATH": str(install)}
    where = subprocess.run([sys.executable, "-c", "import ledyn_ros.ros.inverse_dynamics_node as m; print(m.__file__)"],
                           env=dict(os.environ, **env), cwd=workspace, capture_output=True, text=True, timeout=120)
    assert where.stdout.strip().startswith(str(site)), where.stdout + where.stderr

    init_rclpy()
    ns = unique_ns()
    # stanford is found in the installed share/ledyn_ros/config (cwd is not the source tree)
    proc = NodeProcess("-p", "model:=stanford", ns=ns, cmd=[str(exe)], env=env, cwd=workspace)
    client = Client(ns)
    try:
        client.wait_connected(proc)
        model = load_model("stanford")
        stamps = Stamps(stamp_origin())
        client.warm_up(lambda t: client.publish_js(model.joint_names, np.zeros(6), np.zeros(6), t), stamps)
        q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
        t = stamps.fresh()
        client.publish_js(model.joint_names, q, qd, t)
        check_outputs(client.wait_outputs(t), model, q, qd, np.zeros(6), model.joint_names)
        rc, _ = proc.stop(signal.SIGINT)
        assert rc == 0, proc.log()
    finally:
        client.close()
        proc.close()
        shutdown_rclpy()
