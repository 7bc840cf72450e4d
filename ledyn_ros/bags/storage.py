"""Which storage a bag is in: ``"mcap"``, ``"sqlite3"`` or ``"ros1"``, by one rule for a local path
(``storage_of``) and for a key in object storage (``locations``, which reads the same evidence
through fsspec):

- a **file** is told by its first bytes (``storage_of_head``): ROS 1 and SQLite3 have their magic,
  anything else is taken as MCAP (``reader.BagStream`` checks MCAP's magic and names what it found);
- a **folder** (a rosbag2 bag) is told by its data files (``storage_of_folder``): when they are all
  ``.mcap`` or all ``.db3``, that; otherwise metadata.yaml's ``storage_identifier``; otherwise MCAP
  if any ``.mcap`` is there; a folder with neither is no bag (``BagError``). metadata.yaml is read
  only when the names leave it open (one request fewer per remote bag).
"""
from __future__ import annotations

import posixpath
from pathlib import Path
from typing import Callable, Iterable

from .reader import BagError, rosbag2_info

DATA_SUFFIXES = {".mcap": "mcap", ".db3": "sqlite3", ".bag": "ros1"}
HEAD_MAGIC = {b"#ROSBAG V2.0": "ros1", b"SQLite format 3\x00": "sqlite3"}
HEAD_BYTES = 16                 # enough for every magic above


def suffix_storage(name: str) -> str | None:
    """The storage a data file's name says (``.mcap``, ``.db3``, ``.bag``), else None."""
    return DATA_SUFFIXES.get(posixpath.splitext(name)[1].lower())


def storage_of_head(head: bytes) -> str:
    """The storage of a bag file from its first ``HEAD_BYTES`` bytes."""
    return next((s for magic, s in HEAD_MAGIC.items() if head.startswith(magic)), "mcap")


def storage_of_folder(names: Iterable[str], identifier: Callable[[], str], where: str) -> str:
    """The storage of a rosbag2 folder holding the files ``names``; ``identifier()`` gives its
    metadata.yaml's ``storage_identifier`` ("" when there is none), asked only when needed."""
    kinds = {suffix_storage(n) for n in names} - {None, "ros1"}
    if len(kinds) == 1:
        return kinds.pop()
    ident = str(identifier() or "").lower()
    if ident in ("mcap", "sqlite3"):
        return ident
    if not kinds:
        raise BagError(f"{where}: a folder without an .mcap or .db3 file is not a rosbag2 bag")
    return "mcap"


def storage_of(path) -> str:
    """``storage_of_head`` / ``storage_of_folder`` for a local file or folder; raises BagError
    when it is missing, unreadable, or a folder that is no bag."""
    p = Path(path)
    if p.is_dir():
        try:
            names = [e.name for e in p.iterdir() if e.is_file()]
        except OSError as exc:
            raise BagError(f"{p}: cannot list it: {exc.strerror or exc}") from None
        return storage_of_folder(names, lambda: rosbag2_info(p).get("storage_identifier", ""), str(p))
    if not p.exists():
        raise BagError(f"{p}: no such file or folder")
    try:
        with open(p, "rb") as f:
            return storage_of_head(f.read(HEAD_BYTES))
    except OSError as exc:
        raise BagError(f"{p}: cannot read: {exc.strerror or exc}") from None
