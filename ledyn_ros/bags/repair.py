"""Repair a bag left unfinished (a recorder killed before it wrote the summary): the equivalent of
``ros2 bag reindex``, without ROS.

    python -m ledyn_ros.bags.repair BAG        # a bag folder or an .mcap file

Reads ``BAG`` with :class:`~ledyn_ros.bags.reader.BagStream` (whole chunks up to the damage; broken
chunks skipped) and writes what it read as a new, complete MCAP -- the same schemas, channels,
metadata records and messages with their times, then chunk indexes, summary and footer -- in a new
folder beside it, ``<bag>_repaired``, with the ``metadata.yaml`` that rosbag2 readers need. The
original is never changed and nothing is overwritten: an existing ``<bag>_repaired`` is refused.
Exit status 0 (repaired), 1 (nothing could be read), 2 (bad argument, or the target exists).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from mcap.writer import CompressionType, Writer

from .definitions import PROFILE
from .metadata import TopicInfo, bagfile_information, metadata_yaml
from .reader import BagError, BagStream, resolve_mcap

CHUNK_SIZE = 1024 * 1024


def repaired_path(bag) -> Path:
    """The folder the repaired copy of ``bag`` goes to: ``<bag folder>_repaired`` (for an .mcap
    file: ``<file stem>_repaired`` beside it)."""
    p = Path(bag)
    return p.with_name(p.name + "_repaired") if p.is_dir() else p.with_name(p.stem + "_repaired")


def repair(bag) -> tuple[Path, BagStream]:
    """Write the repaired copy of ``bag``; returns (its folder, the stream read, with its report).
    Raises BagError (not a bag, nothing readable, the target exists) naming the file."""
    src = resolve_mcap(bag)
    stream = BagStream(src)
    out = repaired_path(bag)
    try:
        out.mkdir(exist_ok=False)
    except FileExistsError:
        raise BagError(f"{out} already exists; not overwritten") from None
    except OSError as exc:
        raise BagError(f"cannot create {out}: {exc.strerror or exc}") from None
    mcap_path = out / f"{out.name}_0.mcap"
    schemas: dict[int, int] = {}       # source id -> id in the copy
    channels: dict[int, int] = {}
    counts: dict[int, int] = {}
    start = end = None
    with open(mcap_path, "xb") as f:
        writer = Writer(f, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        writer.start(profile=stream.profile or PROFILE, library="ledyn_ros bag repair (mcap-python)")

        def channel_of(cid: int) -> int:
            if cid not in channels:
                ch = stream.channels[cid]
                sid = 0
                if ch.schema_id in stream.schemas:
                    if ch.schema_id not in schemas:
                        sc = stream.schemas[ch.schema_id]
                        schemas[ch.schema_id] = writer.register_schema(sc.name, sc.encoding, sc.data)
                    sid = schemas[ch.schema_id]
                channels[cid] = writer.register_channel(ch.topic, ch.message_encoding, sid, dict(ch.metadata))
                counts[cid] = 0
            return channels[cid]

        for m in stream.messages():
            writer.add_message(channel_of(m.channel_id), log_time=m.log_time, data=m.data,
                               publish_time=m.publish_time)
            counts[m.channel_id] += 1
            start = m.log_time if start is None else min(start, m.log_time)
            end = m.log_time if end is None else max(end, m.log_time)
        for cid in list(stream.channels):           # topics without a message stay listed
            channel_of(cid)
        topics = []
        for cid, n in counts.items():
            ch = stream.channels[cid]
            sc = stream.schemas.get(ch.schema_id)
            topics.append(TopicInfo(ch.topic, sc.name if sc else "", ch.metadata.get("offered_qos_profiles", ""),
                                    ch.metadata.get("topic_type_hash", ""), n))
        custom = {k: v for k, v in stream.metadata.items() if k != "rosbag2"}
        for name, data in custom.items():
            writer.add_metadata(name, data)
        info = bagfile_information(topics, start, end, mcap_path.name, custom)
        writer.add_metadata("rosbag2", {"serialized_metadata": metadata_yaml(info, inner=True)})
        writer.finish()
        f.flush()
        os.fsync(f.fileno())
    (out / "metadata.yaml").write_text(metadata_yaml(info, inner=False), encoding="utf-8")
    if stream.report.messages == 0:
        raise BagError(f"{stream.report.summary()}: nothing could be read (an empty copy is in {out})")
    return out, stream


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="ledyn_bag_repair", description=__doc__.split("\n")[0])
    ap.add_argument("bag", metavar="BAG", help="rosbag2 MCAP folder or .mcap file")
    args = ap.parse_args(argv)
    if not Path(args.bag).exists():
        print(f"ledyn_bag_repair: {args.bag}: no such file or folder", file=sys.stderr)
        return 2
    try:
        out, stream = repair(args.bag)
    except BagError as exc:
        print(f"ledyn_bag_repair: {exc}", file=sys.stderr)
        return 2 if "already exists" in str(exc) or "cannot create" in str(exc) else 1
    rep = stream.report
    print(f"ledyn_bag_repair: read {rep.summary()}")
    print(f"ledyn_bag_repair: wrote {out} ({rep.messages} messages, {len(stream.channels)} topics, "
          "with summary, index and metadata.yaml)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
