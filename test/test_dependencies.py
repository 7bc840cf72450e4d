"""Every third-party import of ledyn_ros/ is a declared runtime dependency: a ROS package in
package.xml, a Python distribution in setup.py's RUNTIME_DEPENDENCIES (install_requires) with its
rosdep key in package.xml where rosdep has one, and pinned in requirements.lock; nothing is
declared that nothing imports."""
from __future__ import annotations

import ast
import importlib.metadata as md
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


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
    return re.sub(r"[-_.]+", "-", dist).lower()


def problems(imports: dict[str, set[str]], table: dict[str, str | None], exec_depends: set[str],
             distributions: dict[str, list[str]]) -> list[str]:
    """What is undeclared or declared in vain, given the imports, setup.py's table (distribution ->
    rosdep key or None), package.xml's exec_depends and {module: distributions providing it}."""
    out, used = [], set()
    wanted = {normalize(d): d for d in table}
    for module, files in sorted(imports.items()):
        dists = [normalize(d) for d in distributions.get(module, [])]
        where = ", ".join(sorted(files))
        if not dists:
            out.append(f"{module} (imported by {where}) is installed by no distribution")
        elif any(d.startswith("ros-") for d in dists):              # a ROS package: package.xml's
            used.add(module)
            if module not in exec_depends:
                out.append(f"ROS package {module} (imported by {where}) is no <exec_depend> of package.xml")
        else:
            mine = [wanted[d] for d in dists if d in wanted]
            if not mine:
                out.append(f"{module} (imported by {where}, distribution {dists[0]}) is not in setup.py "
                           f"RUNTIME_DEPENDENCIES")
                continue
            key = table[mine[0]]
            used.add(mine[0])
            if key is not None:
                used.add(key)
                if key not in exec_depends:
                    out.append(f"{mine[0]}: its rosdep key {key} is no <exec_depend> of package.xml")
    out += [f"setup.py RUNTIME_DEPENDENCIES: {d} is imported by nothing" for d in table if d not in used]
    out += [f"package.xml: <exec_depend>{k}</exec_depend> is imported by nothing" for k in sorted(exec_depends - used)]
    return out


def setup_table(name: str = "RUNTIME_DEPENDENCIES") -> dict:
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == name for t in node.targets):
            return ast.literal_eval(node.value)
    raise AssertionError(f"setup.py defines no {name}")


def exec_depends() -> set[str]:
    root = ET.parse(ROOT / "package.xml").getroot()
    return {e.text.strip() for e in root.iter() if e.tag in ("exec_depend", "depend")}


def test_every_third_party_import_is_declared():
    sources = {str(p.relative_to(ROOT)): p.read_text() for p in sorted((ROOT / "ledyn_ros").rglob("*.py"))}
    imports = third_party_imports(sources)
    assert {"numpy", "rclpy", "mujoco", "rerun", "yourdfpy"} <= set(imports)      # the scan sees lazy imports
    found = problems(imports, setup_table(), exec_depends(), md.packages_distributions())
    assert not found, "\n".join(found)


def test_plugin_distributions_are_what_their_library_loads():
    """s3fs and gcsfs are never imported by ledyn_ros: fsspec imports them for s3:// and gs://. Each
    is declared only if the library it serves is a runtime dependency and that library's registry
    names a module of exactly that distribution under the key given."""
    plugins = setup_table("PLUGIN_DEPENDENCIES")
    runtime = {normalize(d) for d in setup_table()}
    providers = md.packages_distributions()
    assert plugins
    for dist, where in plugins.items():
        library, key = where.split(":")
        assert normalize(library) in runtime, f"{dist}: {library} is no runtime dependency"
        if library == "fsspec":
            from fsspec.registry import known_implementations
            target = known_implementations[key]["class"]
        else:
            raise AssertionError(f"{dist}: no check for plugins of {library}")
        module = target.split(".")[0]
        assert normalize(dist) in {normalize(d) for d in providers.get(module, [])}, (dist, target)


def test_declared_distributions_are_pinned_and_in_the_install_metadata():
    table = {**setup_table(), **dict.fromkeys(setup_table("PLUGIN_DEPENDENCIES"))}
    lock = {normalize(line.split("==")[0]) for line in (ROOT / "requirements.lock").read_text().splitlines()
            if "==" in line and not line.startswith("#")}
    assert not [d for d in table if normalize(d) not in lock], "not pinned in requirements.lock"
    # the installed package's metadata (built from setup.py) requires each of them
    required = {normalize(re.split(r"[ ;<>=!~\[]", r, maxsplit=1)[0]) for r in md.requires("ledyn_ros") or []}
    assert {normalize(d) for d in table} <= required, sorted(required)
    assert all(key is None or key.startswith("python3-") for key in table.values())


def test_the_check_reports_what_it_must():
    imports = third_party_imports({"a.py": "import os\nimport numpy\ndef f():\n    import lxml.etree\n"
                                           "from rclpy.node import Node\nfrom . import sibling\n",
                                   "b.py": "import ledyn_ros.dynamics\nimport mystery\n"})
    assert imports == {"numpy": {"a.py"}, "lxml": {"a.py"}, "rclpy": {"a.py"}, "mystery": {"b.py"}}
    dists = {"numpy": ["numpy"], "lxml": ["lxml"], "rclpy": ["ros-rclpy", "rclpy"]}
    found = problems(imports, {"numpy": "python3-numpy", "tqdm": None}, {"python3-numpy", "std_msgs"}, dists)
    assert found == ["lxml (imported by a.py, distribution lxml) is not in setup.py RUNTIME_DEPENDENCIES",
                     "mystery (imported by b.py) is installed by no distribution",
                     "ROS package rclpy (imported by a.py) is no <exec_depend> of package.xml",
                     "setup.py RUNTIME_DEPENDENCIES: tqdm is imported by nothing",
                     "package.xml: <exec_depend>std_msgs</exec_depend> is imported by nothing"], found
    assert problems({"numpy": {"a.py"}}, {"numpy": "python3-numpy"}, {"python3-numpy"}, dists) == []
