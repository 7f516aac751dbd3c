"""Writers for ROS 1 and ROS 2 test bags, with rosbags' own writers (no tests here).

`write_bag(path, topics, ros=1|2, storage='sqlite3'|'mcap')` takes the same topic table as
`media_files.write_ros2` ({topic: [(kind, fields, stamp_ns, log_ns), ...]}), so one table can be
written both as an MCAP file and as a bag and the two read back side by side. Kinds: 'raw'
(sensor_msgs/Image fields), 'compressed' (format, data), 'video' (foxglove_msgs/msg/CompressedVideo,
ROS 2 only: format, data) and 'string' (std_msgs/String data: a topic without images).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

NS = 1_000_000_000

FOXGLOVE_VIDEO = "builtin_interfaces/Time timestamp\nstring frame_id\nuint8[] data\nstring format\n"
TYPES = {"raw": "sensor_msgs/msg/Image", "compressed": "sensor_msgs/msg/CompressedImage",
         "video": "foxglove_msgs/msg/CompressedVideo", "string": "std_msgs/msg/String"}


def typestore(ros: int):
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    if ros == 2:
        store.register(get_types_from_msg(FOXGLOVE_VIDEO, TYPES["video"]))
    return store


def _message(store, ros: int, kind: str, fields: dict, stamp: int, seq: int):
    t = store.types
    time = t["builtin_interfaces/msg/Time"](sec=stamp // NS, nanosec=stamp % NS)
    if kind == "string":
        return t[TYPES[kind]](data=fields["data"])
    data = np.frombuffer(bytes(fields["data"]), np.uint8)
    if kind == "video":
        return t[TYPES[kind]](timestamp=time, frame_id="cam", data=data, format=fields["format"])
    hdr = dict(stamp=time, frame_id=fields.get("frame_id", "cam"))
    if ros == 1:
        hdr["seq"] = seq
    header = t["std_msgs/msg/Header"](**hdr)
    if kind == "compressed":
        return t[TYPES[kind]](header=header, format=fields["format"], data=data)
    return t[TYPES[kind]](header=header, height=fields["height"], width=fields["width"], encoding=fields["encoding"],
                          is_bigendian=fields["is_bigendian"], step=fields["step"], data=data)


def write_bag(path: Path, topics: dict, *, ros: int = 2, storage: str = "sqlite3", compression: str | None = None) -> Path:
    """A ROS 1 .bag (``ros=1``) or a ROS 2 bag folder (sqlite3 or mcap storage), messages by log time.
    ``compression``: ROS 1 'bz2' / 'lz4' chunks; ROS 2 'message' / 'file' (zstd)."""
    store = typestore(ros)
    rows = [(log, topic, kind, fields, stamp) for topic, msgs in topics.items() for kind, fields, stamp, log in msgs]
    rows.sort(key=lambda r: r[0])
    if ros == 1:
        from rosbags.rosbag1 import Writer

        writer = Writer(path)
        if compression:
            writer.set_compression(Writer.CompressionFormat[compression.upper()])
    else:
        from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer

        writer = Writer(path, version=9, storage_plugin={"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage])
        if compression:
            writer.set_compression(CompressionMode[compression.upper()], CompressionFormat.ZSTD)
    with writer as w:
        conns = {}
        for seq, (log, topic, kind, fields, stamp) in enumerate(rows):
            if topic not in conns:  # at its first message, as a recorder (and the MCAP writers) do
                conns[topic] = w.add_connection(topic, TYPES[kind], typestore=store)
            msg = _message(store, ros, kind, fields, stamp, seq)
            raw = store.serialize_ros1(msg, TYPES[kind]) if ros == 1 else store.serialize_cdr(msg, TYPES[kind])
            w.write(conns[topic], log, raw)
    return path


def strings(n: int, t0: int, dt: int = NS // 10) -> list:
    """A topic of std_msgs/String messages (no images)."""
    return [("string", {"data": f"hello {i}"}, 0, t0 + i * dt + 500) for i in range(n)]
