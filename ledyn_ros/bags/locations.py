"""Where bags are: local paths, folders, globs, ``file://``, ``s3://``, ``gs://`` (anything fsspec reads).

    opts = parse_storage_options(["endpoint_url=http://127.0.0.1:5000", "anon=true"])
    refs = expand_bags(["bags/", "s3://fleet/2026/*.mcap", "file:///x/run1"], opts)
    ref.url, ref.name, ref.storage, ref.size     # what and where each bag is
    with ref.open() as f: ...                    # the bag's data file, seekable (MCAP read in place)
    with ref.local_path() as p: ...              # a local path (remote SQLite3 / ROS 1: a temp copy)

Which paths are bags (the same rule locally and in object storage, where a "folder" is a key prefix):

- a **file** named on the command line (or matched by a glob) is one bag, whatever its name;
- a **folder** is one bag (rosbag2) when it holds ``metadata.yaml`` or a data file named after it
  (``<folder>.mcap``, ``<folder>_0.db3``, ... as rosbag2 and rosbags name them) directly;
- any other folder (or prefix) stands for every bag under it, at any depth: each sub-folder that is a
  bag by the rule above (nothing below it is looked at), and each ``.mcap``, ``.db3`` or ``.bag`` file
  that is in no such bag folder;
- a glob (``*``, ``?``, ``[``) stands for what it matches: each folder as above, each ``.mcap``,
  ``.db3`` or ``.bag`` file (other files it matches, such as ``metadata.yaml``, are left out);
- a folder, prefix or glob with no bag in it is an error (``BagError`` naming it), and so are a
  missing file, bucket or key, or access denied.

The result is sorted by URL, without repeats. A ``BagRef`` holds the URL and the storage options,
never an open handle, so it pickles (for a Dask worker). Remote MCAP is read in place through a
seekable fsspec file (``BLOCK_SIZE`` read-ahead, a ``BUFFER_SIZE`` ``io.BufferedReader`` in front:
memory per open bag is a few blocks plus the largest record read, whatever the bag's size); a
remote SQLite3 or ROS 1 bag is copied to a temporary folder first (``local_path``), as those
readers need a real file, and the copy is removed afterwards.
"""
from __future__ import annotations

import contextlib
import glob as _glob
import io
import os
import posixpath
import re
import shutil
import stat
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

from .reader import BagError, rosbag2_info
from .storage import HEAD_BYTES, storage_of, storage_of_folder, storage_of_head, suffix_storage

BLOCK_SIZE = 4 * 2**20          # fsspec read-ahead of a remote bag's data file
BUFFER_SIZE = 2**20             # and the io.BufferedReader in front of it
SUMMARY_BLOCK = 2**20           # blocks of a remote file when only its summary is read (planning) ...
SUMMARY_BUFFER = 64 * 2**10     # ... and the buffer in front: its reads from the head stay in block 0
GLOB_CHARS = re.compile(r"[*?\[]")
ERROR_TEXT_LIMIT = 300
# The `except Exception` below are broad on purpose: the filesystem is whichever fsspec implementation
# the URL names (s3fs, gcsfs, ... loaded by name), and their errors share no base class (OSError,
# botocore's ClientError, aiohttp's ClientError, google-auth's errors, TypeError for an option it does
# not take). Each becomes one BagError naming the bag, through describe().


# ----------------------------------------------------------------------------------------------
# --storage-options
# ----------------------------------------------------------------------------------------------

def parse_value(text: str):
    """``true``/``false`` -> bool, ``none``/``null`` -> None, an int, a float, else the text."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("none", "null"):
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse_storage_options(items: Iterable[str]) -> dict:
    """``["key=value", ...]`` -> the keyword arguments of the fsspec filesystem (s3fs, gcsfs, ...).
    A dotted key nests (``client_kwargs.region_name=eu-west-1``). Raises ValueError naming the bad
    item."""
    out: dict = {}
    for item in items:
        key, sep, value = str(item).partition("=")
        key = key.strip()
        if not sep or not key or any(not part for part in key.split(".")):
            raise ValueError(f"{item!r}: expected key=value (e.g. endpoint_url=http://127.0.0.1:9000)")
        *parents, leaf = key.split(".")
        node = out
        for part in parents:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ValueError(f"{item!r}: {part} is already set to a value, not a group of options")
        if leaf in node:
            raise ValueError(f"{item!r}: {key} given twice")
        node[leaf] = parse_value(value)
    return out


# ----------------------------------------------------------------------------------------------
# BagRef
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class BagRef:
    """One bag: where it is (``url``), its short ``name``, ``storage``, ``size`` (bytes of its
    files), its data file (``data_url``, ``data_size``: the .mcap, .db3 or .bag the reader opens) and
    its ``files`` (every file of a bag folder, copied by ``local_path``)."""
    url: str
    name: str
    storage: str
    size: int
    data_url: str
    data_size: int
    files: tuple[str, ...] = ()
    options: dict = field(default_factory=dict, compare=False, hash=False, repr=False)

    def __str__(self) -> str:
        return self.url

    @property
    def is_local(self) -> bool:
        return "://" not in self.url

    @property
    def is_folder(self) -> bool:
        return self.data_url != self.url

    def filesystem(self):
        """The fsspec filesystem of a remote bag (fsspec caches it per options)."""
        return _filesystem(self.url, self.options)

    def open(self, summary_only: bool = False):
        """The data file, opened for binary reading, seekable; the caller closes it. Raises BagError.
        A remote file reads ahead ``BLOCK_SIZE`` bytes a request behind a ``BUFFER_SIZE`` buffer, for
        streaming through its chunks; ``summary_only``: for the few records around the summary,
        blocks of ``SUMMARY_BLOCK`` kept by position (the file's head, its summary and footer, its
        metadata: each block fetched once, however often the readers go back to it)."""
        if not self.data_url:
            raise BagError(f"{self.url}: a folder without an .mcap or .db3 file is not a rosbag2 bag")
        if self.is_local:
            return open(self.data_url, "rb")
        try:
            raw = (self.filesystem().open(self.data_url, "rb", block_size=SUMMARY_BLOCK, cache_type="blockcache")
                   if summary_only else
                   self.filesystem().open(self.data_url, "rb", block_size=BLOCK_SIZE, cache_type="readahead"))
        except Exception as exc:  # noqa: BLE001 - any fsspec implementation's error (see GLOB_CHARS' note)
            raise BagError(f"{self.data_url}: cannot open: {describe(exc)}") from None
        # the many small reads of a record reader are served from C, not through fsspec's Python
        # read path (measured: half the client's CPU of a stream over the fsspec file alone)
        return io.BufferedReader(raw, buffer_size=SUMMARY_BUFFER if summary_only else BUFFER_SIZE)

    @contextlib.contextmanager
    def local_path(self) -> Iterator[Path]:
        """A local path of the bag (its folder or file): itself when local, else a copy in a
        temporary folder, removed on exit."""
        if self.is_local:
            yield Path(self.url)
            return
        tmp = tempfile.mkdtemp(prefix="ledyn_bag_")
        try:
            yield self.copy_to(Path(tmp))
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    def copy_to(self, folder: Path) -> Path:
        """Copy a remote bag into ``folder`` (as ``folder/<name>`` or ``folder/<name>/<file>...``);
        the local path of the copy. Raises BagError."""
        fs = self.filesystem()
        base = posixpath.basename(self.url.rstrip("/")) or "bag"
        try:
            if not self.is_folder:
                dst = folder / base
                fs.get_file(self.data_url, str(dst))
                return dst
            dst = folder / base
            dst.mkdir(parents=True, exist_ok=True)
            for f in self.files:
                fs.get_file(f, str(dst / posixpath.basename(f)))
            return dst
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - any fsspec implementation's error (see GLOB_CHARS' note)
            raise BagError(f"{self.url}: cannot copy it to {folder}: {describe(exc)}") from None


def bag_name(bag) -> str:
    """The short name of a BagRef or a plain path."""
    return bag.name if isinstance(bag, BagRef) else Path(bag).name


# ----------------------------------------------------------------------------------------------
# expand_bags
# ----------------------------------------------------------------------------------------------

def expand_bags(items: Iterable, options: dict | None = None, errors: list | None = None) -> list[BagRef]:
    """The bags named by ``items`` (paths, folders, globs, URLs; see the module doc), sorted by URL,
    without repeats. A problem with one item raises ``BagError`` naming it; with an ``errors`` list,
    it is appended there (the BagError) and the other items are expanded all the same."""
    options = dict(options or {})
    found: dict[str, BagRef] = {}
    for item in items:
        try:
            for ref in _expand_one(str(item), options):
                found.setdefault(ref.url, ref)
        except BagError as exc:
            if errors is None:
                raise
            errors.append(exc)
    refs = [found[u] for u in sorted(found)]
    return _unique_names(refs)


def _expand_one(item: str, options: dict) -> list[BagRef]:
    url = item[len("file://"):] if item.startswith("file://") else item
    if "://" not in url:
        url = str(Path(url).expanduser().absolute())
        fs, options = _local_fs(), {}
    else:
        fs = _filesystem(url, options)
    path = fs._strip_protocol(url)
    shown = item
    if GLOB_CHARS.search(path):
        try:
            matches = fs.glob(path, detail=True)
        except Exception as exc:  # noqa: BLE001 - any fsspec implementation's error (see GLOB_CHARS' note)
            raise BagError(f"{shown}: {_missing_or(fs, path, exc)}") from None
        if not matches:
            raise BagError(f"{shown}: nothing matched{_bucket_note(fs, path)}")
        refs = []
        for m, info in sorted(matches.items()):
            if info.get("type") == "directory":
                refs += _expand_path(fs, m, options, strict=False)
            elif suffix_storage(m):     # a matched file: a bag by its name
                refs.append(_file_ref(fs, m, int(info.get("size") or 0), options))
        if not refs:
            raise BagError(f"{shown}: matched {len(matches)} path(s), no bag among them")
        return refs
    return _expand_path(fs, path, options, strict=True, shown=shown)


def _expand_path(fs, path: str, options: dict, strict: bool, shown: str | None = None) -> list[BagRef]:
    shown = shown or _url(fs, path)
    try:
        info = fs.info(path)
    except FileNotFoundError:
        if _is_local(fs):
            raise BagError(f"{shown}: no such file or folder") from None
        raise BagError(f"{shown}: {_missing(fs, path)}") from None
    except Exception as exc:  # noqa: BLE001 - any fsspec implementation's error (see GLOB_CHARS' note)
        raise BagError(f"{shown}: {_missing_or(fs, path, exc)}") from None
    if info.get("type") != "directory":
        return [_file_ref(fs, path, int(info.get("size") or 0), options)]
    try:
        listing = fs.find(path, detail=True)
    except Exception as exc:  # noqa: BLE001 - any fsspec implementation's error (see GLOB_CHARS' note)
        raise BagError(f"{shown}: cannot list it: {describe(exc)}") from None
    root = path.rstrip("/")
    files = {k.rstrip("/"): int(v.get("size") or 0) for k, v in listing.items()
             if v.get("type", "file") != "directory"}
    refs = _bags_in_tree(fs, root, files, options)
    if not refs and strict:
        raise BagError(f"{shown}: a folder without an .mcap or .db3 file, and no bag in it"
                       if _is_local(fs) else f"{shown}: no bag under this prefix")
    return refs


def _bags_in_tree(fs, root: str, files: dict[str, int], options: dict) -> list[BagRef]:
    """Apply the folder rule to ``files`` ({full path: size}, every file under ``root``)."""
    by_dir: dict[str, dict[str, int]] = {}
    for f, size in files.items():
        by_dir.setdefault(posixpath.dirname(f), {})[posixpath.basename(f)] = size
    bag_dirs = {d for d in by_dir if _is_bag_dir(d, by_dir[d])}
    if root in bag_dirs:
        return [_dir_ref(fs, root, by_dir[root], options)]

    def in_bag(path: str) -> bool:             # below a bag folder (its parents looked up: O(depth))
        while len(path) > len(root):
            path = posixpath.dirname(path)
            if path in bag_dirs:
                return True
        return False
    outer = sorted(d for d in bag_dirs if not in_bag(d))       # the outermost bag folders only
    refs = [_dir_ref(fs, d, by_dir[d], options) for d in outer]
    for f, size in sorted(files.items()):
        if suffix_storage(f) and not in_bag(f):
            refs.append(_file_ref(fs, f, size, options))
    return refs


def _is_bag_dir(d: str, entries: dict[str, int]) -> bool:
    if "metadata.yaml" in entries:
        return True
    base = posixpath.basename(d)
    return any(re.fullmatch(re.escape(base) + r"(_\d+)?\.(mcap|db3)", e) for e in entries)


def _dir_ref(fs, d: str, entries: dict[str, int], options: dict) -> BagRef:
    url = _url(fs, d)
    names = sorted(entries)
    try:
        storage = storage_of(d) if _is_local(fs) else storage_of_folder(
            names, lambda: _remote_identifier(fs, d, names), _url(fs, d))
    except BagError:
        storage = "mcap"            # no data file: open() says so, for this bag only
    suffix = ".mcap" if storage == "mcap" else ".db3"
    data = _data_file(fs, d, names, suffix)
    return BagRef(url=url, name=posixpath.basename(d), storage=storage, size=sum(entries.values()),
                  data_url=_url(fs, data) if data else "",
                  data_size=entries.get(posixpath.basename(data), 0) if data else 0,
                  files=tuple(_url(fs, posixpath.join(d, e)) for e in names), options=options)


def _remote_identifier(fs, d: str, names: list[str]) -> str:
    """metadata.yaml's ``storage_identifier`` of a remote bag folder, "" when it cannot be read."""
    if "metadata.yaml" not in names:
        return ""
    with contextlib.suppress(Exception):
        import yaml
        with fs.open(posixpath.join(d, "metadata.yaml"), "rb") as f:
            info = (yaml.safe_load(f.read(1 << 20)) or {}).get("rosbag2_bagfile_information", {})
        return str(info.get("storage_identifier", "")) if isinstance(info, dict) else ""
    return ""


def _data_file(fs, d: str, names: list[str], suffix: str) -> str | None:
    """The file the reader opens: the first of metadata.yaml's files present, else the first by name."""
    candidates = [n for n in names if n.lower().endswith(suffix)]
    if _is_local(fs):
        listed = [str(r) for r in rosbag2_info(Path(d)).get("relative_file_paths") or []]
        candidates = [n for n in listed if n in candidates] + candidates
    return posixpath.join(d, candidates[0]) if candidates else None


def _file_ref(fs, path: str, size: int, options: dict) -> BagRef:
    url = _url(fs, path)
    if _is_local(fs):
        storage = storage_of(path)
    else:
        storage = suffix_storage(path) or _remote_head_storage(fs, path)
    return BagRef(url=url, name=posixpath.basename(path), storage=storage, size=size, data_url=url,
                  data_size=size, files=(url,), options=options)


def _remote_head_storage(fs, path: str) -> str:
    try:
        with fs.open(path, "rb", block_size=64, cache_type="none") as f:
            head = f.read(HEAD_BYTES)
    except Exception as exc:  # noqa: BLE001 - any fsspec implementation's error (see GLOB_CHARS' note)
        raise BagError(f"{_url(fs, path)}: cannot read: {describe(exc)}") from None
    return storage_of_head(head)


def _unique_names(refs: list[BagRef]) -> list[BagRef]:
    """Names made unique by prefixing parent folder names ("robot1_bag_0") where two bags share one."""
    parts = [[p for p in r.url.split("://")[-1].split("/") if p] for r in refs]
    depth = [1] * len(refs)
    for _ in range(64):
        names = ["_".join(p[-k:]) for p, k in zip(parts, depth)]
        clash = {n for n in names if names.count(n) > 1}
        if not clash:
            break
        depth = [k + 1 if n in clash and k < len(p) else k for n, p, k in zip(names, parts, depth)]
    else:
        names = [f"{n}_{i}" for i, n in enumerate(names)]
    return [r if r.name == n else BagRef(r.url, n, r.storage, r.size, r.data_url, r.data_size, r.files, r.options)
            for r, n in zip(refs, names)]


# ----------------------------------------------------------------------------------------------
# fsspec
# ----------------------------------------------------------------------------------------------

def _local_fs():
    """fsspec's local filesystem, or without fsspec (it is the ``fleet`` extra) the few listing calls
    this module makes of it, from the standard library: local bags need no extra."""
    try:
        from fsspec.implementations.local import LocalFileSystem
    except ImportError:
        return _StdlibLocalFS()
    return LocalFileSystem()


class _StdlibLocalFS:
    """What ``_expand_one`` asks of a local filesystem (info, find, glob), by os and glob."""
    protocol = ("file", "local")

    @staticmethod
    def _strip_protocol(url: str) -> str:
        return os.path.normpath(url)

    @staticmethod
    def info(path: str) -> dict:
        st = os.stat(path)                      # FileNotFoundError for a missing path, as fsspec's
        return {"type": "directory" if stat.S_ISDIR(st.st_mode) else "file", "size": st.st_size}

    def find(self, path: str, detail: bool = True) -> dict:
        out = {}
        for folder, _, names in os.walk(path):
            for name in names:
                full = os.path.join(folder, name)
                with contextlib.suppress(OSError):      # gone while listed: not there
                    out[full] = self.info(full)
        return out

    def glob(self, pattern: str, detail: bool = True) -> dict:
        out = {}
        for match in _glob.glob(pattern, recursive=True):
            with contextlib.suppress(OSError):
                out[os.path.normpath(match)] = self.info(match)
        return out

    def exists(self, path: str) -> bool:
        return os.path.exists(path)


def _is_local(fs) -> bool:
    return "file" in (fs.protocol if isinstance(fs.protocol, tuple) else (fs.protocol,))


def _filesystem(url: str, options: dict):
    import fsspec
    protocol = url.split("://", 1)[0]
    try:
        return fsspec.filesystem(protocol, **options)
    except (ImportError, ValueError) as exc:
        raise BagError(f"{url}: no filesystem for {protocol}://: {describe(exc)}") from None
    except TypeError as exc:
        raise BagError(f"{url}: --storage-options not accepted by the {protocol}:// filesystem: "
                       f"{describe(exc)}") from None


def _url(fs, path: str) -> str:
    return path if _is_local(fs) else fs.unstrip_protocol(path)


def _bucket(path: str) -> str:
    return path.split("/", 1)[0]


def _bucket_exists(fs, path: str) -> bool | None:
    try:
        return bool(fs.exists(_bucket(path)))
    except Exception:  # noqa: BLE001 - any fsspec implementation's error: unknown, say nothing about the bucket
        return None


def _missing(fs, path: str) -> str:
    if _bucket_exists(fs, path) is False:
        return f"no such bucket {_bucket(path)!r}"
    return "no such key or prefix"


def _missing_or(fs, path: str, exc: Exception) -> str:
    if isinstance(exc, FileNotFoundError):
        return _missing(fs, path)
    return describe(exc)


def _bucket_note(fs, path: str) -> str:
    if not _is_local(fs) and _bucket_exists(fs, path) is False:
        return f" (no such bucket {_bucket(path)!r})"
    return ""


def describe(exc: BaseException) -> str:
    """A storage error in one line: what it means, then the library's words (cut)."""
    if isinstance(exc, TypeError) and "unexpected keyword argument" in str(exc):
        kind = "a --storage-options key this filesystem does not take"
    elif isinstance(exc, PermissionError) or getattr(exc, "code", None) in (401, 403) or \
            (type(exc) is OSError and str(exc).startswith("Forbidden")):       # gcsfs: 403 -> OSError
        kind = "access denied"
    elif isinstance(exc, FileNotFoundError):
        kind = "not found"
    else:
        kind = type(exc).__name__
    text = " ".join(str(exc).split())
    if len(text) > ERROR_TEXT_LIMIT:
        text = text[:ERROR_TEXT_LIMIT] + "..."
    return f"{kind}: {text}" if text else kind
