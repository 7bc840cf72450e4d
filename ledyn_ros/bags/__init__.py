"""The bag format, shared by the ROS layer (recording, replay) and the offline analysis; no rclpy.

- ``reader``: ``BagStream``, one streaming pass over a rosbag2 MCAP bag, damaged parts skipped and
  counted (``ReadReport``), messages decoded with rosbags from the schemas stored in the bag.
- ``sources``: ``open_bag``, the same stream over rosbag2 SQLite3 and ROS 1 bags (rosbags' readers).
  Each stream also gives its messages as ``RawBatch``es (``batches()``: an MCAP chunk's at once).
- ``joint_states``: ``sensor_msgs/JointState`` CDR decoded in bulk, messages of one layout at once
  with numpy, bit for bit what rosbags decodes (the rest left to it).
- ``locations``: ``expand_bags``, which paths and URLs are bags (folders, globs, ``file://``,
  ``s3://``, ``gs://`` through fsspec), each a picklable ``BagRef``; ``parse_storage_options``.
- ``storage``: ``storage_of``, which storage a bag is in (MCAP, SQLite3, ROS 1), by one rule for
  local paths and object storage.
- ``topics``: the node's input and output topics and what kind each topic is.
- ``definitions``: message type names, ``.msg`` definitions and type hashes as rosbag2 stores them.
- ``stamps``: ``builtin_interfaces/Time`` <-> integer nanoseconds.
- ``metadata``: the ``metadata.yaml`` of a one-file bag.
- ``repair``: a complete copy of a bag a killed recorder left without summary (``python -m
  ledyn_ros.bags.repair BAG``).
"""
from .reader import BagError, BagStream, RawMessage, ReadReport, resolve_mcap
from .stamps import NS_PER_S, sec_nanosec, stamp_ns, to_ns
from .topics import INPUT_KINDS, OUTPUT_KINDS, topic_kind

__all__ = ["BagError", "BagStream", "RawMessage", "ReadReport", "resolve_mcap",
           "NS_PER_S", "sec_nanosec", "stamp_ns", "to_ns", "INPUT_KINDS", "OUTPUT_KINDS", "topic_kind"]
