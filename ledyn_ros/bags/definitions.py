"""Message types as rosbag2 stores them: type names, ``.msg`` definitions, type hashes.

    type_name_of("sensor_msgs/JointState")              # "sensor_msgs/msg/JointState"
    message_definition("sensor_msgs/msg/JointState")    # the schema text a bag stores
    type_hash("sensor_msgs/msg/JointState")             # "RIHS01_..." or "" when not installed

What ``ros2 bag record`` writes on Jazzy: one schema per type, named ``pkg/msg/Type``, encoding
``ros2msg``, data = the type's ``.msg`` text followed by every nested type's text after a line of
80 ``=`` and ``MSG: pkg/Type``. The texts are read from the installed packages' ``share``
folders (no rclpy needed); a type given as an rclpy class is named from its module.
"""
from __future__ import annotations

import json
import re
import sys
from functools import lru_cache
from pathlib import Path

PROFILE = "ros2"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
ROSBAG2_VERSION = 8           # what rosbag2 on Jazzy writes
ROS_DISTRO = "jazzy"
SEPARATOR = "=" * 80

_BUILTIN_TYPES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
    "uint32", "int64", "uint64", "string", "wstring",
}


class RecordingError(Exception):
    """A message definition that cannot be found or a type that cannot be recorded."""


# ----------------------------------------------------------------------------------------------
# Message types and their definitions
# ----------------------------------------------------------------------------------------------

def type_name_of(msg_type) -> str:
    """``pkg/msg/Type`` of an rclpy message class (or instance), or of a string given in any of
    the forms ``pkg/msg/Type``, ``pkg/Type``."""
    if isinstance(msg_type, str):
        parts = msg_type.strip().split("/")
        if len(parts) == 2:
            parts = [parts[0], "msg", parts[1]]
        if len(parts) != 3 or not all(parts):
            raise RecordingError(f"not a message type name: {msg_type!r}")
        return "/".join(parts)
    cls = msg_type if isinstance(msg_type, type) else type(msg_type)
    module = getattr(cls, "__module__", "") or ""
    pieces = module.split(".")
    if len(pieces) < 2 or pieces[1] not in ("msg", "srv", "action"):
        raise RecordingError(f"{cls!r} is not a generated ROS 2 message class")
    return f"{pieces[0]}/{pieces[1]}/{cls.__name__}"


def _share_dirs(pkg: str) -> list[Path]:
    """Candidate ``share/<pkg>`` folders: the ament index, then the installed Python module's
    prefix (a pip/venv install has ``<prefix>/lib/pythonX/site-packages/<pkg>`` and
    ``<prefix>/share/<pkg>``), then ``sys.prefix``."""
    found: list[Path] = []
    try:
        from ament_index_python.packages import get_package_share_directory
        found.append(Path(get_package_share_directory(pkg)))
    except (ImportError, OSError, LookupError, ValueError):   # no ament_index_python, no AMENT_PREFIX_PATH
        # (OSError), not indexed (PackageNotFoundError, a KeyError), a bad name (ValueError): ordinary cases
        pass
    try:
        import importlib.util
        spec = importlib.util.find_spec(pkg)
        origins = list(spec.submodule_search_locations or []) if spec else []
        if spec and spec.origin:
            origins.append(spec.origin)
        for origin in origins:
            for parent in Path(origin).resolve().parents:
                candidate = parent / "share" / pkg
                if candidate.is_dir():
                    found.append(candidate)
                    break
    except (ImportError, ValueError):
        pass
    found.append(Path(sys.prefix) / "share" / pkg)
    out: list[Path] = []
    for p in found:
        if p not in out:
            out.append(p)
    return out


@lru_cache(maxsize=None)
def _msg_file(type_name: str) -> Path:
    pkg, sub, name = type_name.split("/")
    for share in _share_dirs(pkg):
        path = share / sub / f"{name}.msg"
        if path.is_file():
            return path
    raise RecordingError(f"no {sub}/{name}.msg found for {type_name} (looked in "
                         f"{', '.join(str(p) for p in _share_dirs(pkg))})")


def _nested_types(text: str, own_pkg: str) -> list[str]:
    """``pkg/msg/Type`` of every non-builtin field type in a ``.msg`` text, in order."""
    out: list[str] = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.split(None, 2)
        field_type = tokens[0]
        if len(tokens) >= 2 and ("=" in tokens[1] or (len(tokens) == 3 and tokens[2].startswith("="))):
            continue          # a constant (NAME=value): always a builtin type
        base = re.sub(r"\[.*\]$", "", field_type)         # T[], T[3], T[<=3]
        base = re.sub(r"<=\d+$", "", base)                 # string<=10
        if base in _BUILTIN_TYPES:
            continue
        if "/" in base:
            pkg, name = base.split("/")[0], base.split("/")[-1]
        else:
            pkg, name = own_pkg, base
        tn = f"{pkg}/msg/{name}"
        if tn not in out:
            out.append(tn)
    return out


@lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """The full concatenated definition rosbag2 stores: the type's own ``.msg`` text, then for every
    type it depends on (depth first, each once) a line of 80 ``=``, ``MSG: pkg/Type`` and its text."""
    type_name = type_name_of(type_name)
    root_text = _msg_file(type_name).read_text(encoding="utf-8").rstrip("\n")
    parts = [root_text]
    seen = {type_name}
    stack = list(reversed(_nested_types(root_text, type_name.split("/")[0])))
    while stack:
        dep = stack.pop()
        if dep in seen:
            continue
        seen.add(dep)
        text = _msg_file(dep).read_text(encoding="utf-8").rstrip("\n")
        pkg, _, name = dep.split("/")
        parts.append(f"{SEPARATOR}\nMSG: {pkg}/{name}\n{text}")
        stack.extend(reversed(_nested_types(text, pkg)))
    return "\n".join(parts) + "\n"


@lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """REP-2011 hash ``RIHS01_...`` from the generated ``<Type>.json``, or "" when not installed."""
    pkg, sub, name = type_name_of(type_name).split("/")
    for share in _share_dirs(pkg):
        path = share / sub / f"{name}.json"
        if path.is_file():
            try:
                doc = json.loads(path.read_text(encoding="utf-8"))
                for entry in doc.get("type_hashes", []):
                    if entry.get("type_name") == f"{pkg}/{sub}/{name}":
                        return str(entry.get("hash_string", ""))
            except (OSError, ValueError):
                return ""
    return ""
