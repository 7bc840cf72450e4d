"""The per-sample table as Parquet (``ledyn_tables --parquet DIR``): one row per sample and joint.

    DIR/bag=<bag name>/part-<first owned chunk:08d>.parquet

partitioned by bag, Hive style (DuckDB ``read_parquet('DIR/*/*.parquet')``, ``pyarrow.dataset``,
Polars and pandas give the ``bag`` column from the folder name). Each task of the analysis — a whole
bag, or a range of a large MCAP bag's chunks — writes its own part, so the parts of a bag written by
different Dask workers never collide. A part is written under a hidden temporary name
(``.part-…parquet.<random>.tmp``, which readers skip) and renamed when complete: a worker killed
mid-task leaves no half file that a reader sees, and the task's retry writes the part whole.
DIR may also be a URL of object storage (``s3://bucket/prefix``, ``gs://…``, with the bags'
``--storage-options``), which workers on other machines reach: each part is written to a local
temporary file and uploaded whole when complete (an object appears only when its upload does).

**Long format** (a row per sample *and joint*) rather than wide (a row per sample, columns q1…qn):
bags of arms with different joint counts (6 for PUMA, 7 for a Panda, 48 for a TIAGo tree) share one
schema, so one query spans a fleet; "by joint" is a ``GROUP BY joint``; the per-sample columns that
repeat n times (bag, arm, source, stamp, load, speed) cost almost nothing after Parquet's dictionary
and run-length encoding.

Columns (``SCHEMA``, defined here once):

=============  ===================  ==========================================================
arm            dictionary string    the model: the node's (recorded) or ``--model`` (recomputed, states)
source         dictionary string    ``recorded`` (the node's outputs in the bag), ``recomputed``
                                    (``--model`` on the recorded states), ``states`` (``--model``
                                    on the bag's JointState topics alone, q̈ estimated non-causally)
stamp          int64                the sample's stamp, ns (the state's header stamp)
time           timestamp[ns, UTC]   the same instant as a timestamp
joint          dictionary string    the joint's name
joint_index    int32                1 … n, as the tables' joints 1 … n
q, qd, qdd     float64              the state (null where the bag has none for this sample)
inertial       float64              D(q)q̈ (report eq. 1-2), N or N·m
coriolis       float64              C(q, q̇), the Coriolis/centripetal part
gravity        float64              G(q)
total          float64              inertial + coriolis + gravity
error_pct      float64              the report's |(f2 - f1)/f2|·100 with f2 = total, f1 = f2 - coriolis
load_kg        float64              the payload mass in effect
speed          float64              max_i |q̇_i|: the speed the tables bin by (floor(speed/bin width))
effort         float64              measured effort (source ``states``, where recorded; else null)
=============  ===================  ==========================================================

NaN (an unknown value) is stored as null. Memory is bounded: rows are buffered up to
``ROW_GROUP_ROWS`` and written as one row group, never the whole bag.
"""
from __future__ import annotations

import os
import shutil
import tempfile
import uuid
from pathlib import Path
from urllib.parse import quote

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

SOURCES = ("recorded", "recomputed", "states")
ROW_GROUP_ROWS = 2**17         # rows (sample × joint) per row group: ~17 MB of columns at most
COMPRESSION = "zstd"
_STR = pa.dictionary(pa.int32(), pa.string())
FLOATS = ("q", "qd", "qdd", "inertial", "coriolis", "gravity", "total", "error_pct", "load_kg", "speed",
          "effort")
# Parquet encodings: a dictionary where values repeat (names, the load, the joint index); the
# floats of each joint byte-stream-split (their bytes grouped by significance) before zstd. Against
# pyarrow's default (a dictionary tried on every column) this is 28 % smaller and ~5x less CPU on
# bench_parquet's bag (74.4 -> 53.8 bytes per row)
DICTIONARY = ["arm", "source", "joint", "joint_index", "load_kg"]
BYTE_STREAM_SPLIT = ["q", "qd", "qdd", "inertial", "coriolis", "gravity", "total", "error_pct", "effort"]

SCHEMA = pa.schema([
    pa.field("arm", _STR, nullable=False),
    pa.field("source", _STR, nullable=False),
    pa.field("stamp", pa.int64(), nullable=False),
    pa.field("time", pa.timestamp("ns", tz="UTC"), nullable=False),
    pa.field("joint", _STR, nullable=False),
    pa.field("joint_index", pa.int32(), nullable=False),
    *(pa.field(name, pa.float64()) for name in FLOATS),
])


class ParquetError(Exception):
    """A --parquet folder or a bag name that cannot be written; the message says which and why."""


def partition_name(bag_name: str) -> str:
    """The Hive folder of a bag: ``bag=<name>``, characters other than letters, digits and ``._-``
    percent-encoded (as pyarrow decodes them)."""
    if not bag_name:
        raise ParquetError("a bag without a name has no Parquet partition")
    return "bag=" + quote(bag_name, safe="._-")


def part_name(start: int) -> str:
    return f"part-{int(start):08d}.parquet"


def target(root, storage_options: dict | None = None):
    """Where ``--parquet`` writes: (None, local Path) for a path or file:// URL, else (fsspec
    filesystem, path without the protocol) for s3://, gs://, ... (``storage_options`` as for the
    bags). Raises ParquetError for a protocol or options the filesystem refuses."""
    text = str(root)
    if "://" not in text:
        return None, Path(text)
    from ..bags.locations import _filesystem, _is_local
    from ..bags.reader import BagError
    try:
        fs = _filesystem(text, dict(storage_options or {}))
    except BagError as exc:
        raise ParquetError(f"--parquet {exc}") from None
    path = fs._strip_protocol(text).rstrip("/")
    return (None, Path(path)) if _is_local(fs) else (fs, path)


def _prepare_remote(fs, root: str, url: str, parts, force: bool) -> str:
    from ..bags.locations import _bucket, _bucket_exists, describe
    if _bucket_exists(fs, root) is False:
        raise ParquetError(f"--parquet {url}: no such bucket {_bucket(root)!r}")
    try:
        entries = fs.ls(root, detail=False) if fs.exists(root) else []
        if entries and not force:
            raise ParquetError(f"--parquet {url}: exists and is not empty; nothing written (--force replaces "
                               f"the partitions of the bags analysed)")
        for part in parts if entries else ():
            if fs.exists(f"{root}/{part}"):
                fs.rm(f"{root}/{part}", recursive=True)
    except ParquetError:
        raise
    except Exception as exc:  # noqa: BLE001 - any storage error: named, nothing run
        raise ParquetError(f"--parquet {url}: {describe(exc)}") from None
    return url


def prepare(root, bag_names, force: bool = False, storage_options: dict | None = None):
    """Check ``--parquet DIR`` before anything runs: refuse a folder (or prefix) that is not empty
    (unless ``force``) and two bags of one name (their partitions would collide). With ``force``
    the partitions of these bags are emptied first, so no part of an earlier run is counted twice.
    Returns DIR (a Path, or the URL); raises ParquetError."""
    fs, root_path = target(root, storage_options)
    seen: dict[str, str] = {}
    for name in bag_names:
        part = partition_name(name)
        if part in seen:
            raise ParquetError(f"--parquet {root}: two bags named {name!r} ({seen[part]!r} and {name!r}): their "
                               f"partitions {part} would collide; rename or analyse them separately")
        seen[part] = name
    if fs is not None:
        return _prepare_remote(fs, root_path, str(root), list(seen), force)
    root = root_path
    if root.exists() and not root.is_dir():
        raise ParquetError(f"--parquet {root}: exists and is not a folder")
    if root.is_dir() and any(root.iterdir()):
        if not force:
            raise ParquetError(f"--parquet {root}: exists and is not an empty folder; nothing written (--force "
                               f"replaces the partitions of the bags analysed)")
        for part in seen:
            if (root / part).is_dir():
                shutil.rmtree(root / part)
    root.mkdir(parents=True, exist_ok=True)
    return root


def _strings(values: list[str], indices: np.ndarray) -> pa.DictionaryArray:
    return pa.DictionaryArray.from_arrays(pa.array(indices, pa.int32()), pa.array(values, pa.string()))


def _floats(a: np.ndarray) -> pa.Array:
    a = np.ascontiguousarray(a, dtype=np.float64).reshape(-1)
    nan = np.isnan(a)
    return pa.array(a, pa.float64(), mask=nan if nan.any() else None)


class PartWriter:
    """The rows of one task: ``DIR/bag=<bag>/part-<start>.parquet``. Call it as the analyses'
    ``rows=`` hook (once per processed block, owned samples only), then ``close()`` (the file
    appears, complete) or ``abort()`` (nothing appears). A task with no rows writes no file.

    DIR may be a URL (s3://bucket/prefix, gs://..., with ``storage_options``): the part is then
    written to a local temporary file and uploaded whole by ``close()`` — an object store shows
    an object only once its upload completes, so a killed worker leaves nothing there either."""

    def __init__(self, root, bag: str, start: int = 0, metadata: dict | None = None,
                 storage_options: dict | None = None):
        self.fs, base = target(root, storage_options)
        name = part_name(start)
        if self.fs is None:
            self.folder = base / partition_name(bag)
            self.path = self.folder / name
            self.tmp = self.folder / f".{name}.{uuid.uuid4().hex}.tmp"
        else:
            self.folder = Path(tempfile.gettempdir())
            self.path = f"{base}/{partition_name(bag)}/{name}"
            self.tmp = self.folder / f".ledyn_{uuid.uuid4().hex}_{name}.tmp"
        self.metadata = {"ledyn_ros.bag": bag, "ledyn_ros.part_start": str(int(start)), **(metadata or {})}
        self.rows = 0
        self.samples = 0
        self._writer: pq.ParquetWriter | None = None
        self._pending: list[pa.RecordBatch] = []
        self._pending_rows = 0

    def __call__(self, source, stamps, q, qd, qdd, inertial, coriolis, gravity, total, err, loads, *,
                 joints, arm, effort=None) -> None:
        if source not in SOURCES:
            raise ValueError(f"source {source!r}: one of {SOURCES}")
        stamps = np.asarray(stamps, dtype=np.int64).reshape(-1)
        N = len(stamps)
        if N == 0:
            return
        n = len(joints)
        qd = np.asarray(qd, dtype=float)
        with np.errstate(invalid="ignore"):
            speed = np.max(np.abs(qd), axis=1)
        ts = np.repeat(stamps, n)
        per_joint = {"q": q, "qd": qd, "qdd": qdd, "inertial": inertial, "coriolis": coriolis,
                     "gravity": gravity, "total": total, "error_pct": err,
                     "effort": np.full((N, n), np.nan) if effort is None else effort}
        cols = {
            "arm": _strings([str(arm or "unknown")], np.zeros(N * n, np.int32)),
            "source": _strings([source], np.zeros(N * n, np.int32)),
            "stamp": pa.array(ts, pa.int64()),
            "time": pa.array(ts, pa.timestamp("ns", tz="UTC")),
            "joint": _strings([str(j) for j in joints], np.tile(np.arange(n, dtype=np.int32), N)),
            "joint_index": pa.array(np.tile(np.arange(1, n + 1, dtype=np.int32), N), pa.int32()),
            "load_kg": _floats(np.repeat(np.asarray(loads, float), n)),
            "speed": _floats(np.repeat(speed, n)),
        }
        for name, a in per_joint.items():
            a = np.asarray(a, dtype=float)
            if a.shape != (N, n):
                raise ValueError(f"{name}: shape {a.shape}, expected {(N, n)}")
            cols[name] = _floats(a)
        self._pending.append(pa.RecordBatch.from_arrays([cols[f.name] for f in SCHEMA], schema=SCHEMA))
        self._pending_rows += N * n
        self.rows += N * n
        self.samples += N
        if self._pending_rows >= ROW_GROUP_ROWS:
            self._flush()

    def _flush(self) -> None:
        if not self._pending:
            return
        if self._writer is None:
            self.folder.mkdir(parents=True, exist_ok=True)
            schema = SCHEMA.with_metadata({k: str(v) for k, v in self.metadata.items()})
            self._writer = pq.ParquetWriter(self.tmp, schema, compression=COMPRESSION, use_dictionary=DICTIONARY,
                                            use_byte_stream_split=BYTE_STREAM_SPLIT)
        table = pa.Table.from_batches(self._pending, schema=self._writer.schema)
        self._pending, self._pending_rows = [], 0
        self._writer.write_table(table, row_group_size=ROW_GROUP_ROWS)

    def close(self):
        """Write what is buffered, close, and rename (or upload) the part into place; its path or URL
        (None: no rows)."""
        try:
            self._flush()
            if self._writer is None:
                return None
            self._writer.close()
            self._writer = None
            if self.fs is None:
                os.replace(self.tmp, self.path)
                return self.path
            self.fs.put_file(str(self.tmp), self.path)
            self.tmp.unlink()
            return self.fs.unstrip_protocol(self.path)
        except BaseException:
            self.abort()
            raise

    def abort(self) -> None:
        """Drop the part: the temporary file goes, nothing is renamed into place."""
        self._pending, self._pending_rows = [], 0
        if self._writer is not None:
            try:
                self._writer.close()
            except Exception:  # noqa: BLE001 - the file is removed anyway
                pass
            self._writer = None
        self.tmp.unlink(missing_ok=True)
