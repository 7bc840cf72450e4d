"""Dependencies by use (setup.py's tables, package.xml, the two locks) against what the code imports.

- Every third-party import of ledyn_ros/ is declared: a ROS package in package.xml, a Python
  distribution in INSTALL_REQUIRES or an extra; an extra's distribution only in that extra's code
  (EXTRA_CODE); nothing declared that nothing imports.
- package.xml's exec_depends are INSTALL_REQUIRES' rosdep keys (and the ROS packages), its
  test_depends the test extra's; setup() gets exactly the tables (the metadata setuptools writes).
- Both locks are the closure of what setup.py and package.xml name (scripts/locks.py).
- With every extra made unimportable (stand-in packages that raise ImportError, first on the path):
  every module outside the extras' code imports, the core computes, the kernels stay Python
  (numba is the jit extra) and equal the compiled ones, ``ledyn_tables`` reads a bag, and the node
  starts and answers.
"""
from __future__ import annotations

import ast
import importlib.metadata as md
import inspect
import json
import os
import re
import runpy
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
NOT_IMPORTED = {"setuptools": "ament_python's install_requires (ROS's package template); nothing imports it"}


def third_party_imports(sources: dict[str, str]) -> dict[str, set[str]]:
    """{top-level module: files importing it} of every import (also those inside functions) that is
    neither the standard library nor ledyn_ros."""
    found: dict[str, set[str]] = {}
    for path, text in sources.items():
        for node in ast.walk(ast.parse(text, path)):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top != "ledyn_ros":
                    found.setdefault(top, set()).add(path)
    return found


def normalize(dist: str) -> str:
    """A distribution's canonical name, also of a requirement with extras (``moto[server]``)."""
    return re.sub(r"[-_.]+", "-", re.split(r"[\[ ;<>=!~]", dist, maxsplit=1)[0]).lower()


def in_code(path: str, places) -> bool:
    """Whether ``path`` (ledyn_ros/...) is one of ``places`` (paths under ledyn_ros/, folders end in /)."""
    rel = path.removeprefix("ledyn_ros/")
    return any(rel == p or (p.endswith("/") and rel.startswith(p)) for p in places)


def problems(imports: dict[str, set[str]], install: dict, extras: dict[str, dict], code: dict[str, tuple],
             ros_depends: set[str], distributions: dict[str, list[str]], plugins=(), not_imported=()) -> list[str]:
    """What is undeclared, declared in vain or imported outside its extra's code, given the imports,
    setup.py's tables, package.xml's ROS exec_depends and {module: distributions providing it}."""
    out, used = [], set()
    core = {normalize(d) for d in install}
    extra_of = {normalize(d): e for e, table in extras.items() for d in table}
    for module, files in sorted(imports.items()):
        dists = [normalize(d) for d in distributions.get(module, [])]
        where = ", ".join(sorted(files))
        if not dists:
            out.append(f"{module} (imported by {where}) is installed by no distribution")
        elif any(d.startswith("ros-") for d in dists):              # a ROS package: package.xml's
            used.add(module)
            if module not in ros_depends:
                out.append(f"ROS package {module} (imported by {where}) is no <exec_depend> of package.xml")
        elif any(d in core for d in dists):
            used.update(d for d in dists if d in core)
        else:
            mine = [d for d in dists if d in extra_of]
            if not mine:
                out.append(f"{module} (imported by {where}, distribution {dists[0]}) is neither in setup.py "
                           f"INSTALL_REQUIRES nor in an extra")
                continue
            used.add(mine[0])
            extra = extra_of[mine[0]]
            outside = sorted(f for f in files if not in_code(f, code.get(extra, ())))
            if outside:
                out.append(f"{module} (extra {extra}) is imported by {', '.join(outside)}, outside that extra's "
                           f"code (setup.py EXTRA_CODE)")
    declared = [*install, *(d for e, t in extras.items() if e != "test" for d in t)]
    skip = {normalize(d) for d in (*plugins, *not_imported)}
    out += [f"setup.py: {d} is imported by nothing" for d in declared
            if normalize(d) not in used and normalize(d) not in skip]
    out += [f"package.xml: <exec_depend>{k}</exec_depend> is imported by nothing" for k in sorted(ros_depends - used)]
    return out


def setup_value(name: str):
    for node in ast.parse((ROOT / "setup.py").read_text()).body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == name for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError(f"setup.py defines no {name}")


INSTALL = setup_value("INSTALL_REQUIRES")
EXTRAS = setup_value("EXTRAS")
CODE = setup_value("EXTRA_CODE")
PLUGINS = setup_value("PLUGIN_DEPENDENCIES")


def package_xml(*tags: str) -> set[str]:
    root = ET.parse(ROOT / "package.xml").getroot()
    return {e.text.strip() for e in root.iter() if e.tag in tags}


def package_sources() -> dict[str, str]:
    return {str(p.relative_to(ROOT)): p.read_text() for p in sorted((ROOT / "ledyn_ros").rglob("*.py"))}


def test_every_third_party_import_is_declared_and_extras_stay_in_their_code():
    imports = third_party_imports(package_sources())
    assert {"numpy", "rclpy", "mujoco", "rerun", "yourdfpy", "numba"} <= set(imports)   # lazy imports seen too
    ros = {d for d in package_xml("exec_depend", "depend") if not d.startswith("python3-")}
    # an extra whose code has not landed yet is declared ahead of it: identify (ledyn_ros/identify/,
    # written on another branch) and only that one; once its folder exists it is checked like the rest
    ahead = {e for e, places in CODE.items() if places and not any((ROOT / "ledyn_ros" / p).exists() for p in places)}
    assert ahead <= {"identify"}, ahead
    not_yet = [d for e in ahead for d in EXTRAS[e]]
    found = problems(imports, INSTALL, EXTRAS, CODE, ros, md.packages_distributions(), PLUGINS,
                     [*NOT_IMPORTED, *not_yet])
    assert not found, "\n".join(found)
    assert set(CODE) == set(EXTRAS)


def test_package_xml_is_in_step_with_setup_py():
    """exec_depend: INSTALL_REQUIRES' rosdep keys (the extras are optional: rosdep installs the node
    without them, their keys named in a comment); test_depend: the test extra's keys."""
    python_exec = {d for d in package_xml("exec_depend", "depend") if d.startswith("python3-")}
    assert python_exec == {k for k in INSTALL.values() if k}
    assert package_xml("test_depend") == {k for k in EXTRAS["test"].values() if k}
    text = (ROOT / "package.xml").read_text()
    optional = {k for e, t in EXTRAS.items() if e != "test" for k in t.values() if k}
    assert not optional & python_exec
    assert all(k in text for k in optional), "package.xml's comment names every optional rosdep key"
    assert all(k is None or k.startswith("python3-") for t in (INSTALL, *EXTRAS.values()) for k in t.values())


def test_setup_passes_the_tables_to_setuptools(tmp_path):
    """The metadata setuptools builds from setup.py (egg_info): install_requires and each extra."""
    out = subprocess.run([sys.executable, "setup.py", "-q", "egg_info", "--egg-base", str(tmp_path)], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    sections: dict[str, set[str]] = {"": set()}
    current = ""
    for line in (next(tmp_path.glob("*.egg-info")) / "requires.txt").read_text().splitlines():
        if line.startswith("["):
            current = line.strip("[]")
            sections[current] = set()
        elif line.strip():
            sections[current].add(line.strip())
    assert sections.pop("") == set(INSTALL)
    assert sections == {e: set(t) for e, t in EXTRAS.items()}


def test_plugin_distributions_are_what_their_library_loads():
    """s3fs and gcsfs are never imported by ledyn_ros: fsspec imports them for s3:// and gs://. Each is
    in the same extra as the library it serves, whose registry names a module of exactly it."""
    providers = md.packages_distributions()
    assert PLUGINS
    for dist, where in PLUGINS.items():
        library, key = where.split(":")
        extra = [e for e, t in EXTRAS.items() if dist in t]
        assert extra and library in EXTRAS[extra[0]], f"{dist}: {library} is not in its extra"
        assert library == "fsspec", f"{dist}: no check for plugins of {library}"
        from fsspec.registry import known_implementations
        module = known_implementations[key]["class"].split(".")[0]
        assert normalize(dist) in {normalize(d) for d in providers.get(module, [])}, (dist, module)


def test_the_locks_are_the_closure_of_setup_py_and_package_xml():
    locks = runpy.run_path(str(ROOT / "scripts" / "locks.py"), run_name="locks")
    found = locks["check"]()
    assert not found, "\n".join(found)
    runtime, test = (locks["read_lock"](locks["LOCKS"][k]) for k in ("runtime", "test"))
    test_only = {normalize(d) for d in EXTRAS["test"]} | {"coal", "colcon-core", "flask", "cfn-lint"}
    assert not test_only & set(runtime), "make demo's venv holds no test-only package"
    assert {"numba", "rerun-sdk", "mujoco", "matplotlib", "ros-rclpy"} <= set(runtime)
    assert set(runtime) < set(test)
    assert all(test[d] == v for d, v in runtime.items()), "one version of each package in both locks"


def test_make_demo_installs_the_runtime_lock_and_make_test_the_test_lock(tmp_path):
    """What the two make targets would run (make -n, in a copy of the Makefile's folder layout, so
    nothing is built): make demo's venv from the runtime lock, make test's from the test lock."""
    def dry(target, venv_var, venv):
        out = subprocess.run(["make", "-n", "-B", target, f"{venv_var}={venv}"], cwd=ROOT, capture_output=True,
                             text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        return out.stdout
    demo = dry("demo", "VENV", tmp_path / "demo")
    test = dry("test", "TVENV", tmp_path / "test")
    assert "-r requirements/runtime.lock" in demo and "test.lock" not in demo, demo
    assert "-r requirements/test.lock" in test and "runtime.lock" not in test, test
    assert re.search(r"-m ledyn_ros.experiments.demo", demo) and re.search(r"-m pytest .*\btest\s*$", test, re.M)


def test_the_check_reports_what_it_must():
    imports = third_party_imports({"a.py": "import os\nimport numpy\ndef f():\n    import lxml.etree\n"
                                           "from rclpy.node import Node\nfrom . import sibling\n",
                                   "b.py": "import ledyn_ros.dynamics\nimport mystery\n"})
    assert imports == {"numpy": {"a.py"}, "lxml": {"a.py"}, "rclpy": {"a.py"}, "mystery": {"b.py"}}
    dists = {"numpy": ["numpy"], "lxml": ["lxml"], "rclpy": ["ros-rclpy", "rclpy"], "mujoco": ["mujoco"]}
    found = problems(imports, {"numpy": "python3-numpy", "tqdm": None}, {"sim": {"mujoco": None}}, {"sim": ()},
                     {"std_msgs"}, dists)
    assert found == ["lxml (imported by a.py, distribution lxml) is neither in setup.py INSTALL_REQUIRES nor "
                     "in an extra",
                     "mystery (imported by b.py) is installed by no distribution",
                     "ROS package rclpy (imported by a.py) is no <exec_depend> of package.xml",
                     "setup.py: tqdm is imported by nothing",
                     "setup.py: mujoco is imported by nothing",
                     "package.xml: <exec_depend>std_msgs</exec_depend> is imported by nothing"], found
    sim = {"ledyn_ros/sim/arm.py": "import mujoco\n", "ledyn_ros/ros/node.py": "import mujoco\n"}
    assert problems(third_party_imports(sim), {}, {"sim": {"mujoco": None}}, {"sim": ("sim/",)}, set(), dists) == [
        "mujoco (extra sim) is imported by ledyn_ros/ros/node.py, outside that extra's code (setup.py EXTRA_CODE)"]
    assert in_code("ledyn_ros/sim/arm.py", ("sim/",)) and not in_code("ledyn_ros/simx.py", ("sim/",))


# ---- without the extras ---------------------------------------------------------------------------

def blocked_modules() -> list[str]:
    """The top-level modules of every extra's distributions that `pip install .` does not install
    (also those a distribution keeps in a prefix of its own, as Pinocchio's cmeel wheels do)."""
    locks = runpy.run_path(str(ROOT / "scripts" / "locks.py"), run_name="locks")
    core = set(locks["closure"](locks["roots"]([*INSTALL, *locks["build_requires"]()])))
    extra = {normalize(d) for t in EXTRAS.values() for d in t}
    providers: dict[str, set[str]] = {}
    for module, dists in md.packages_distributions().items():
        providers.setdefault(module, set()).update(normalize(d) for d in dists)
    for name in extra:
        for f in md.distribution(name).files or []:
            parts = f.parts
            if "site-packages" in parts[:-1] and parts.index("site-packages") < len(parts) - 2:
                providers.setdefault(parts[parts.index("site-packages") + 1], set()).add(name)
    return sorted(m for m, names in providers.items() if names & extra and not names & core
                  and m.isidentifier() and not m.startswith("_"))


@pytest.fixture(scope="module")
def no_extras(tmp_path_factory):
    """(PYTHONPATH value, blocked modules): a folder of stand-in packages, one per extra's module,
    each raising ImportError, first on the path; the rest of the path as this run has it."""
    d = tmp_path_factory.mktemp("no_extras")
    blocked = blocked_modules()
    assert {"numba", "rerun", "mujoco", "matplotlib", "dask", "distributed", "fsspec", "s3fs", "gcsfs",
            "pyarrow", "pinocchio", "moto", "pytest"} <= set(blocked), blocked
    for module in blocked:
        (d / module).mkdir()
        (d / module / "__init__.py").write_text(
            f"raise ImportError('{module} is made unimportable by test_dependencies (an extra)')\n")
    path = os.pathsep.join([str(d), *filter(None, [os.environ.get("PYTHONPATH")])])
    return path, blocked


def run_without_extras(no_extras, code: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    path, _ = no_extras
    env = dict(os.environ, PYTHONPATH=path, LEDYN_JIT="always")
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def test_everything_outside_the_extras_code_imports_without_them(no_extras):
    out = run_without_extras(no_extras, """
        import importlib, json, pkgutil, sys
        import ledyn_ros
        failed = {}
        for m in pkgutil.walk_packages(ledyn_ros.__path__, "ledyn_ros."):
            try:
                importlib.import_module(m.name)
            except ImportError as e:
                failed[m.name] = [sys.modules[m.name].__file__ if m.name in sys.modules else None, str(e)]
        print(json.dumps({"failed": failed, "loaded": sorted(sys.modules)}))
    """)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    for name, (_, why) in result["failed"].items():
        path = name.replace(".", "/") + ".py"
        assert in_code(path, [p for places in CODE.values() for p in places]), (name, why)
        assert "made unimportable by test_dependencies" in why, (name, why)
    # the extras' code does fail without them: the stand-ins are in force
    assert {"ledyn_ros.sim.arm", "ledyn_ros.viz.rerun_sink"} <= set(result["failed"])
    assert not {m.split(".")[0] for m in result["loaded"]} & set(no_extras[1])
    assert "ledyn_ros.ros.inverse_dynamics_node" in result["loaded"]
    assert "ledyn_ros.ros.trajectory_publisher" in result["loaded"]


MODELS = ("puma560", "stanford", "planar2")


def one_state_values(model_names=MODELS, seed=20261222, k=8):
    """[model][state] -> {"total", "inertial", "coriolis", "gravity": floats} of OneState."""
    from ledyn_ros.dynamics import OneState, load_model
    rng = np.random.default_rng(seed)
    out = {}
    for name in model_names:
        m = load_model(name)
        loaded = m.with_payload(1.0, payload_model="paper")
        arm = OneState(loaded)
        status = arm.compile()
        rows = []
        for _ in range(k):
            q, qd, qdd = (rng.uniform(-2, 2, m.n).tolist() for _ in range(3))
            s = arm.split(q, qd, qdd)
            rows.append({"total": list(arm.total(q, qd, qdd)), **{p: list(getattr(s, p)) for p in
                                                                  ("inertial", "coriolis", "gravity")}})
        out[name] = {"status": status, "compiled": arm.compiled, "rows": rows}
    return out


def test_without_numba_the_python_kernels_equal_the_compiled_ones(no_extras):
    """numba is the jit extra: without it OneState runs the Python kernel (status says why), equal to
    the machine code of the same kernel (here, compiled) to 1e-12 (the same operations in the same
    order: bit for bit, in practice)."""
    out = run_without_extras(no_extras, "import json\nimport numpy as np\nMODELS = " + repr(MODELS) + "\n"
                             + inspect.getsource(one_state_values) + "print(json.dumps(one_state_values()))\n")
    assert out.returncode == 0, out.stderr
    plain = json.loads(out.stdout)
    os.environ.setdefault("LEDYN_JIT", "auto")
    compiled = one_state_values()
    for name in MODELS:
        assert not plain[name]["compiled"] and plain[name]["status"] == "numba not installed", plain[name]["status"]
        assert compiled[name]["compiled"], compiled[name]["status"]
        for a, b in zip(plain[name]["rows"], compiled[name]["rows"]):
            for part in a:
                x, y = np.array(a[part]), np.array(b[part])
                assert np.all(np.isfinite(x))
                np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12, err_msg=f"{name} {part}")


def test_the_offline_tables_read_a_bag_without_the_extras(no_extras, tmp_path):
    """``ledyn_tables`` (no --out figures, no workers) on a node bag: install_requires alone."""
    from ledyn_ros.dynamics import load_model, split_torques
    from ledyn_ros.ros.recording import BagRecorder
    from synthetic_run import record_split_run
    m = load_model("puma560")
    t = np.arange(400) / 200.0
    q = 0.4 * np.sin(np.outer(t, np.arange(1, 7)) * 0.7)
    qd = np.gradient(q, t, axis=0)
    qdd = np.gradient(qd, t, axis=0)
    rec = BagRecorder(tmp_path, prefix="run")
    record_split_run(rec, m.joint_names, 1_700_000_000_000_000_000 + (t * 1e9).astype(np.int64), q, qd, qdd,
                     split_torques(m, q, qd, qdd), loads=np.where(t < 1.0, 0.0, 1.0))
    rec.close()
    bag = rec.path
    code = "import sys\nfrom ledyn_ros.analysis.cli import main\nsys.exit(main([sys.argv[1], '--format', 'csv']))\n"
    out = run_without_extras(no_extras, code, str(bag))
    assert out.returncode == 0, out.stdout + out.stderr
    full = subprocess.run([sys.executable, "-c", code, str(bag)], cwd=ROOT, capture_output=True, text=True,
                          timeout=300)
    assert full.returncode == 0, full.stderr
    assert out.stdout == full.stdout and "load_kg" in out.stdout     # the same tables as with every extra


def test_the_node_starts_and_answers_without_the_extras(no_extras):
    """The inverse_dynamics node with every extra unimportable (numba too: Python kernels): it starts,
    and its answers to joint_states equal the core's split."""
    from node_support import (Client, NodeProcess, Stamps, check_outputs, init_rclpy, shutdown_rclpy,
                              stamp_origin, unique_ns)

    from ledyn_ros.dynamics import load_model
    if os.environ.get("LEDYN_IN_NETNS") != "1":
        pytest.fail("starts rclpy: run inside scripts/netns-run (make test does)")
    model = load_model("puma560")
    names = model.joint_names
    init_rclpy()
    ns = unique_ns()
    proc = NodeProcess("-p", "model:=puma560", "-p", "diagnostics_period:=0.2", ns=ns,
                       env={"PYTHONPATH": no_extras[0]})
    client = Client(ns)
    try:
        client.wait_connected(proc)
        stamps = Stamps(stamp_origin())
        client.warm_up(lambda t: client.publish_js(names, np.zeros(6), np.zeros(6), t), stamps)
        q, qd = np.linspace(-1, 1, 6), np.linspace(0.5, -0.5, 6)
        client.publish_js(names, q, qd, stamps.fresh())
        t1 = stamps.fresh()
        client.publish_js(names, q, qd, t1)            # the same velocity again: q̈ = 0
        check_outputs(client.wait_outputs(t1), model, q, qd, np.zeros(6), names)
        kernels = client.wait_diag(lambda v: "kernels" in v).get("kernels", "")
        assert "numba not installed" in kernels, kernels       # it did run without numba
        assert proc.alive()
    finally:
        client.close()
        proc.close()
        shutdown_rclpy()
