"""Rerun for the tests: reading an .rrd back (``read_scalars``, ``read_entities``, ``has_blueprint``,
``blueprint_views``, through ``rerun.chunk.RrdReader`` and pyarrow), and real viewer processes: the
rerun executable of the rerun-sdk wheel, run as ``rerun --save FILE --port P`` (it receives over gRPC
as a viewer does and writes what it got; no window needed), and waiting for what it wrote.
Test code, not the package's: the package writes recordings, a user reads them in the viewer."""
from __future__ import annotations

import signal
import subprocess
import time

import numpy as np
import rerun as rr

from ledyn_ros.viz import rerun_sink
from ledyn_ros.viz.rerun_sink import TIMELINE


def read_scalars(path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every temporal scalar series in an .rrd: {entity path: (stamps_ns int64, values float)},
    sorted by stamp."""
    import pyarrow as pa
    import pyarrow.compute as pc

    out: dict[str, tuple[list, list]] = {}
    reader = rr.chunk.RrdReader(str(path))
    for chunk in reader.stream():
        if chunk.is_static or TIMELINE not in chunk.timeline_names:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        t = batch.column(TIMELINE).cast(pa.int64()).to_numpy(zero_copy_only=False)
        col = batch.column("Scalars:scalars")
        vals = pc.list_flatten(col).to_numpy(zero_copy_only=False).astype(float)
        if len(vals) != len(t):    # one scalar per row is what this sink writes
            raise ValueError(f"{chunk.entity_path}: {len(vals)} scalars for {len(t)} rows")
        ts, vs = out.setdefault(chunk.entity_path, ([], []))
        ts.append(t)
        vs.append(vals)
    result = {}
    for ent, (ts, vs) in out.items():
        t, v = np.concatenate(ts), np.concatenate(vs)
        order = np.argsort(t, kind="stable")
        result[ent] = (t[order], v[order])
    return result


def read_entities(path) -> dict[str, dict]:
    """{entity path: {"static": bool, "rows": int, "components": set}} of an .rrd's recording."""
    out: dict[str, dict] = {}
    for chunk in rr.chunk.RrdReader(str(path)).stream():
        e = out.setdefault(chunk.entity_path, {"static": False, "rows": 0, "components": set()})
        e["static"] |= chunk.is_static
        if not chunk.is_static:
            e["rows"] += chunk.num_rows
        e["components"] |= {n for n in chunk.to_record_batch().schema.names
                            if ":" in n and not n.startswith("rerun.")}
    return out


def has_blueprint(path) -> bool:
    """True when the .rrd carries a blueprint for its application."""
    return bool(rr.chunk.RrdReader(str(path)).blueprints())


def blueprint_views(path) -> set[tuple[str, str, str]]:
    """{(view class, origin, name)} of every view in the .rrd's blueprints (the sink sends its
    blueprint as the default and again when a joint-state prefix appears)."""
    reader = rr.chunk.RrdReader(str(path))
    views: dict[str, dict] = {}
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            if not chunk.entity_path.startswith("/view/"):
                continue
            batch = chunk.to_record_batch()
            v = views.setdefault(f"{store.recording_id}{chunk.entity_path}", {})
            for key, col in (("class", "ViewBlueprint:class_identifier"),
                             ("origin", "ViewBlueprint:space_origin"), ("name", "ViewBlueprint:display_name")):
                if col in batch.schema.names:
                    vals = [x for x in batch.column(col).to_pylist() if x]
                    if vals:
                        v[key] = vals[-1][0] if isinstance(vals[-1], list) else vals[-1]
    return {(v["class"], v.get("origin", ""), v.get("name", "")) for v in views.values() if v.get("class")}



def real_viewer():
    exe = rerun_sink.viewer_executable()
    assert exe, "rerun-sdk ships its viewer binary (rerun_cli/rerun)"
    return exe


def wait_listening(port, timeout_s=60.0):
    deadline = time.monotonic() + timeout_s
    while rerun_sink._listening(f"rerun+http://127.0.0.1:{port}/proxy", 0.2) is not None:
        assert time.monotonic() < deadline, f"nothing listens on {port}"
        time.sleep(0.1)


def wait_rows(path, entity, n, timeout_s=60.0):
    """Until ``path`` (written by a running viewer) holds ``n`` rows of ``entity``: a viewer
    stopped right after the sender's flush was acknowledged may not have written them yet."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if len(read_scalars(path).get(entity, ((),))[0]) >= n:
                return
        except (OSError, ValueError, RuntimeError):
            pass                                    # not a readable file yet
        assert time.monotonic() < deadline, f"{path} never got {n} rows of {entity}"
        time.sleep(0.2)


class SavingViewer:
    """``rerun --save FILE --port P``: the real viewer executable, receiving over gRPC like a
    viewer and writing what it got to a file (no window needed), stopped with SIGINT."""

    def __init__(self, path, port):
        self.path = path
        self.proc = subprocess.Popen([real_viewer(), "--save", str(path), "--port", str(port)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                     env=rerun_sink.viewer_env())
        wait_listening(port)

    def stop(self):
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
