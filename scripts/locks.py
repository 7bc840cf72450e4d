#!/usr/bin/env python3
"""The two locks, checked against (or written from) setup.py and package.xml.

    .venv-test/bin/python scripts/locks.py            # check: exit 1 naming what is missing or extra
    .venv-test/bin/python scripts/locks.py --write    # rewrite both locks (versions: the old locks')

``requirements/runtime.lock``: the closure of ``INSTALL_REQUIRES``, the extras ``make demo``
installs (``DEMO_EXTRAS``), the ROS wheels (``ROS_WHEELS``: rclpy, the message packages, an RMW) and
pyproject.toml's build requirements (make installs the package without build isolation).
``requirements/test.lock``: the same with every extra (``test`` included). Nothing else may be in a
lock, and each of package.xml's ROS packages must be provided by a wheel of it.

The closure is computed from the installed distributions' metadata (``Requires-Dist`` with its
markers and extras), so run this with an interpreter that has every locked package installed: the
test venv (``make venv-test``). Versions are taken from the installed distributions and must equal
the pins (``--write`` keeps a pin that is already in a lock, so a rewrite never upgrades anything).
"""
from __future__ import annotations

import argparse
import ast
import importlib.metadata as md
import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

from packaging.markers import default_environment
from packaging.requirements import Requirement

ROOT = Path(__file__).resolve().parents[1]
LOCKS = {"runtime": ROOT / "requirements" / "runtime.lock", "test": ROOT / "requirements" / "test.lock"}
HEADERS = {
    "runtime": ("# make demo's venv (.venv): setup.py's INSTALL_REQUIRES, its extras {extras} and ROS_WHEELS,\n"
                "# closed over their dependencies. Written by scripts/locks.py --write, checked by scripts/locks.py\n"
                "# (test/test_dependencies.py runs it); the pins are those of a working install.\n"),
    "test": ("# make test's venv (.venv-test): setup.py's INSTALL_REQUIRES, every extra (test included) and\n"
             "# ROS_WHEELS, closed over their dependencies. Written by scripts/locks.py --write, checked by\n"
             "# scripts/locks.py (test/test_dependencies.py runs it); the pins are those of a working install.\n"),
}


def normalize(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def setup_value(name: str):
    """A module-level literal of setup.py (read by parsing it: setup.py itself calls setup())."""
    for node in ast.parse((ROOT / "setup.py").read_text()).body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == name for t in node.targets):
            return ast.literal_eval(node.value)
    raise SystemExit(f"setup.py defines no {name}")


def roots(requirements) -> dict[str, set[str]]:
    """{distribution: extras wanted} of requirement strings (``name``, ``name[extra]``)."""
    out: dict[str, set[str]] = {}
    for text in requirements:
        req = Requirement(text)
        out.setdefault(normalize(req.name), set()).update(req.extras)
    return out


def build_requires() -> list[str]:
    """pyproject.toml's build-system requirements (make installs the package without build isolation)."""
    import tomllib
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]["requires"]


def ros_modules() -> set[str]:
    """The ROS packages package.xml names as exec_depends (not the python3-* rosdep keys)."""
    root = ET.parse(ROOT / "package.xml").getroot()
    return {e.text.strip() for e in root.iter() if e.tag in ("exec_depend", "depend")
            and not e.text.strip().startswith("python3-")}


def unprovided(versions: dict[str, str]) -> list[str]:
    """package.xml's ROS packages that no distribution of ``versions`` provides."""
    providers = md.packages_distributions()
    return sorted(m for m in ros_modules() if not {normalize(d) for d in providers.get(m, [])} & set(versions))


def closure(wanted: dict[str, set[str]]) -> dict[str, str]:
    """{distribution: installed version} of ``wanted`` ({name: extras wanted}) and all they require."""
    env = default_environment()
    todo = [(n, set(e)) for n, e in wanted.items()]
    seen: dict[str, set[str]] = {}
    versions: dict[str, str] = {}
    while todo:
        name, extras = todo.pop()
        if name in seen and extras <= seen[name]:
            continue
        seen.setdefault(name, set()).update(extras)
        try:
            dist = md.distribution(name)
        except md.PackageNotFoundError:
            raise SystemExit(f"{name} is not installed here: run this with the test venv's python") from None
        versions[name] = dist.version
        for text in dist.requires or []:
            req = Requirement(text)
            wanted = [""] + sorted(seen[name])
            if req.marker is not None and not any(req.marker.evaluate({**env, "extra": e}) for e in wanted):
                continue
            todo.append((normalize(req.name), set(req.extras)))
    return versions


def wanted() -> dict[str, dict[str, str]]:
    """{lock: {distribution: version}} as setup.py and package.xml define them."""
    extras = setup_value("EXTRAS")
    base = [*setup_value("INSTALL_REQUIRES"), *setup_value("ROS_WHEELS"), *build_requires()]
    demo = [r for e in setup_value("DEMO_EXTRAS") for r in extras[e]]
    every = [r for e in extras for r in extras[e]]
    return {"runtime": closure(roots(base + demo)), "test": closure(roots(base + every))}


def read_lock(path: Path) -> dict[str, str]:
    pins = {}
    for line in path.read_text().splitlines() if path.exists() else []:
        line = line.split("#")[0].strip()
        if line:
            name, _, version = line.partition("==")
            pins[normalize(name)] = version.strip()
    return pins


def spelled(name: str) -> str:
    """The distribution's own spelling of its name (as pip freeze writes it)."""
    return md.distribution(name).metadata["Name"]


def check() -> list[str]:
    out = []
    for lock, want in wanted().items():
        path = LOCKS[lock]
        out += [f"{path.relative_to(ROOT)}: package.xml's {m} is provided by none of its ROS wheels (setup.py "
                "ROS_WHEELS)" for m in unprovided(want)]
        have = read_lock(path)
        rel = path.relative_to(ROOT)
        out += [f"{rel}: {d}=={v} is missing (required through setup.py/package.xml)"
                for d, v in sorted(want.items()) if d not in have]
        out += [f"{rel}: {d}=={v} is required by nothing setup.py or package.xml names"
                for d, v in sorted(have.items()) if d not in want]
        out += [f"{rel}: {d}=={have[d]} but {v} is installed here" for d, v in sorted(want.items())
                if d in have and have[d] != v]
    return out


def write() -> None:
    extras = ", ".join(setup_value("DEMO_EXTRAS"))
    for lock, want in wanted().items():
        path = LOCKS[lock]
        old = read_lock(path)
        path.parent.mkdir(exist_ok=True)
        lines = sorted(f"{spelled(d)}=={old.get(d, v)}" for d, v in want.items())
        path.write_text(HEADERS[lock].format(extras=extras) + "\n".join(sorted(lines, key=str.lower)) + "\n")
        print(f"{path.relative_to(ROOT)}: {len(lines)} packages")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="rewrite both locks instead of checking them")
    a = ap.parse_args(argv)
    if a.write:
        write()
        return 0
    problems = check()
    for p in problems:
        print(p, file=sys.stderr)
    if not problems:
        sizes = ", ".join(f"{k} {len(read_lock(p))} packages" for k, p in LOCKS.items())
        print(f"locks: {sizes}, as setup.py and package.xml say")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
