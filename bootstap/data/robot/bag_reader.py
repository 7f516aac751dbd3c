"""ROS 1 `.bag` files and ROS 2 bags (a folder with metadata.yaml, or a bare `.db3`) read with `rosbags`.

`BagFile` presents a bag the way `mcap_reader.McapFile` presents an MCAP file, so the stream
discovery, indexing, frame reading (`mcap_reader.discover / build_indexes / read_frames`), the
clip source, `inspect`, `ingest` and `track --topic` run unchanged on both:

* one *channel* per topic (ROS 1 connections of one topic from several publishers are merged),
  whose schema is the topic's message type under its native name (`sensor_msgs/Image` in ROS 1,
  `sensor_msgs/msg/Image` in ROS 2), with message encoding `ros1` or `cdr`;
* `messages(topics, start_ns, end_ns)` yields (schema, channel, message) in log-time order, time
  windows seek (bag index, SQL, MCAP chunk index); bags store one receive time per message, so a
  message's `publish_time` is its `log_time`;
* `decode` deserializes with the bag's own message definitions (ROS 2 bags written without them
  fall back to the ROS 2 Humble types) and hands the fields to `mcap_messages.camera_message`, the
  decode of one image message the MCAP reader shares.

A ROS 2 sqlite3 bag that was not closed (no metadata.yaml, a -wal/-journal beside a .db3, a write lock
held by another process: `bag_salvage.unfinished`) is read from its .db3 files directly
(`bag_salvage.SalvagedBag`: every committed message, the input's files unchanged), and `damage` says so.
A bag that rosbags cannot open (empty, truncated, a damaged index or database, missing storage
files) raises ValueError with one line saying why; rosbags has no salvage mode for these.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any, Iterator

from bootstap.data.robot.mcap_messages import CameraMessage, camera_kind, camera_message


@dataclasses.dataclass(frozen=True)
class BagSchema:
    id: int
    name: str  # native type name, e.g. 'sensor_msgs/Image' (ROS 1) or 'sensor_msgs/msg/Image' (ROS 2)
    encoding: str  # 'ros1msg' | 'ros2msg'
    msgtype: str  # rosbags' name (always 'pkg/msg/Name')


@dataclasses.dataclass(frozen=True)
class BagChannel:
    id: int
    topic: str
    schema_id: int
    message_encoding: str  # 'ros1' | 'cdr'


@dataclasses.dataclass(frozen=True)
class BagMessage:
    log_time: int
    publish_time: int
    data: bytes


@dataclasses.dataclass
class BagStatistics:
    channel_message_counts: dict[int, int]


@dataclasses.dataclass
class BagSummary:
    """The parts of an MCAP summary the readers use: schemas, channels, message counts."""

    schemas: dict[int, BagSchema]
    channels: dict[int, BagChannel]
    statistics: BagStatistics


def storage_of(path: str) -> str:
    """'rosbag1', 'sqlite3' or 'mcap' (the storage plugin of a ROS 2 bag folder or file)."""
    p = Path(path)
    if p.is_dir():
        names = [n.lower() for n in os.listdir(p)]
        return "sqlite3" if any(".db3" in n for n in names) else "mcap"
    return {".bag": "rosbag1", ".db3": "sqlite3"}.get(p.suffix.lower(), "mcap")


def _typestore(ros1: bool) -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)


class BagFile:
    """One open bag; `mode` is always 'indexed' (bags are read through their index)."""

    mode = "indexed"

    def __init__(self, path: str | Path) -> None:
        from rosbags.highlevel import AnyReader

        self.path = str(path)
        self.storage = storage_of(self.path)
        self.ros1 = self.storage == "rosbag1"
        self.damage: str | None = None
        self._open = False
        unfinished = None
        if self.storage == "sqlite3":
            from bootstap.data.robot.bag_salvage import unfinished as unfinished_why

            unfinished = unfinished_why(self.path)
        try:
            if unfinished:
                from bootstap.data.robot.bag_salvage import SalvagedBag

                self._reader = SalvagedBag(self.path, _typestore(False))
                self.damage = f"unfinished ROS 2 bag: {unfinished}; read from its .db3 directly"
            else:
                self._reader = AnyReader([Path(self.path)], default_typestore=_typestore(self.ros1))
                self._reader.open()
            self._open = True
        except Exception as e:  # AnyReaderError, FileNotFoundError, sqlite3 errors
            what = "ROS 1 bag" if self.ros1 else f"ROS 2 bag ({self.storage})"
            raise ValueError(f"not a readable {what}: {e}"[:300]) from None
        self.summary = self._summarize()

    def _summarize(self) -> BagSummary:
        schemas: dict[str, BagSchema] = {}
        channels: dict[str, BagChannel] = {}
        counts: dict[int, int] = {}
        for con in sorted(self._reader.connections, key=lambda c: c.id):  # recording order, as MCAP channel ids
            sc = schemas.get(con.msgtype)
            if sc is None:
                name = con.msgtype.replace("/msg/", "/", 1) if self.ros1 else con.msgtype
                sc = schemas[con.msgtype] = BagSchema(len(schemas) + 1, name, "ros1msg" if self.ros1 else "ros2msg",
                                                      con.msgtype)
            ch = channels.get(con.topic)
            if ch is None:
                ch = channels[con.topic] = BagChannel(len(channels) + 1, con.topic, sc.id, "ros1" if self.ros1 else "cdr")
            counts[ch.id] = counts.get(ch.id, 0) + max(int(con.msgcount), 0)
        self._schemas = schemas
        self._channels = channels
        return BagSummary({s.id: s for s in schemas.values()}, {c.id: c for c in channels.values()}, BagStatistics(counts))

    @property
    def header(self) -> dict[str, Any]:
        """What `inspect` shows about the container."""
        out: dict[str, Any] = {"format": "ROS 1 bag" if self.ros1 else "ROS 2 bag", "storage": self.storage,
                               "messages": int(self._reader.message_count)}
        if not self.ros1:
            distro = getattr(getattr(self._reader.readers[0], "storage", None), "metadata", None)
            out["ros_distro"] = getattr(distro, "ros_distro", None)
        return out

    def close(self) -> None:
        if self._open:
            self._open = False
            self._reader.close()

    def __enter__(self) -> "BagFile":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def decode(self, schema: BagSchema, channel: BagChannel, data: bytes) -> CameraMessage:
        return camera_message(schema.name, self._reader.deserialize(data, schema.msgtype))

    def messages(self, topics: list[str] | None, start_ns: int | None = None, end_ns: int | None = None) -> Iterator[tuple]:
        """(schema, channel, message) in log-time order; damage found part-way raises (the callers note it)."""
        conns = [c for c in self._reader.connections if topics is None or c.topic in topics]
        if not conns:
            return
        for con, t, raw in self._reader.messages(conns, start=start_ns, stop=end_ns):
            yield self._schemas[con.msgtype], self._channels[con.topic], BagMessage(int(t), int(t), raw)

    def camera_channels(self) -> list[tuple[BagSchema, BagChannel]]:
        """(schema, channel) of every topic whose type is a camera message."""
        out = []
        for ch in sorted(self.summary.channels.values(), key=lambda c: c.id):
            sc = self.summary.schemas[ch.schema_id]
            if camera_kind(sc) is not None:
                out.append((sc, ch))
        return out


__all__ = ["BagFile", "BagSchema", "BagChannel", "BagMessage", "BagSummary", "storage_of"]
