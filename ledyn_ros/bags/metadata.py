"""``metadata.yaml`` of a rosbag2 MCAP bag (what ``ros2 bag info`` reads), written by the recorder
and by ``ledyn_bag_repair``."""
from __future__ import annotations

from typing import Iterable, NamedTuple

import yaml

from .definitions import ROS_DISTRO, ROSBAG2_VERSION


class TopicInfo(NamedTuple):
    name: str
    type_name: str
    qos_yaml: str               # offered_qos_profiles, as rosbag2 stores them (YAML text)
    type_hash: str              # RIHS01_... or ""
    count: int


def bagfile_information(topics: Iterable[TopicInfo], start_ns: int | None, end_ns: int | None,
                        mcap_name: str, custom: dict[str, dict[str, str]] | None = None) -> dict:
    """The ``rosbag2_bagfile_information`` of a one-file bag."""
    topics = list(topics)
    start = start_ns or 0
    duration = max(0, (end_ns or 0) - start)
    total = sum(t.count for t in topics)
    return {
        "version": ROSBAG2_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": total,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.type_name, "serialization_format": "cdr",
                                "offered_qos_profiles": t.qos_yaml, "type_description_hash": t.type_hash},
             "message_count": t.count}
            for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [mcap_name],
        "files": [{"path": mcap_name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration}, "message_count": total}],
        "custom_data": {f"{name}.{k}": v for name, data in (custom or {}).items() for k, v in data.items()},
        "ros_distro": ROS_DISTRO,
    }


def metadata_yaml(info: dict, inner: bool) -> str:
    """The YAML text: the information itself (``inner``, as the MCAP's ``rosbag2`` metadata record
    holds it) or under ``rosbag2_bagfile_information`` (the metadata.yaml file)."""
    doc = info if inner else {"rosbag2_bagfile_information": info}
    return yaml.safe_dump(doc, default_flow_style=False, sort_keys=False)
