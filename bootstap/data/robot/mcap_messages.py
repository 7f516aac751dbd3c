"""Camera messages in MCAP: which schemas are cameras, and how to read one decoded message.

A decoded message can be a ROS 2 dynamic object (mcap_ros2), a genpy object (mcap_ros1), a
protobuf message (mcap_protobuf) or a dict (JSON channels, which have no decoder factory).
`CameraMessage` flattens all of them into the handful of fields a frame reader needs.
"""

from __future__ import annotations

import base64
import dataclasses
import json
from typing import Any, Callable

from mcap.records import Channel, Schema

from bootstap.data.media.image_decode import DepthImage, UnsupportedImage, decode_compressed, decode_raw, is_depth_encoding

# schema name -> kind ('raw' pixels, 'compressed' still image, 'video' packet)
CAMERA_SCHEMAS: dict[str, str] = {}
for _pkg in ("sensor_msgs/msg/", "sensor_msgs/"):
    CAMERA_SCHEMAS[_pkg + "Image"] = "raw"
    CAMERA_SCHEMAS[_pkg + "CompressedImage"] = "compressed"
for _pkg in ("foxglove.", "foxglove_msgs/msg/", "foxglove_msgs/"):
    CAMERA_SCHEMAS[_pkg + "RawImage"] = "raw"
    CAMERA_SCHEMAS[_pkg + "CompressedImage"] = "compressed"
    CAMERA_SCHEMAS[_pkg + "CompressedVideo"] = "video"

# message encodings we can decode, with the schema encodings each accepts
_ENCODINGS = {"cdr": {"ros2msg"}, "ros1": {"ros1msg"}, "protobuf": {"protobuf"}, "json": {"jsonschema", ""}}


def camera_kind(schema: Schema | None) -> str | None:
    return CAMERA_SCHEMAS.get(schema.name) if schema is not None else None


def unsupported_reason(schema: Schema | None, channel: Channel) -> str | None:
    """Why a camera channel cannot be read here (None when it can)."""
    enc = channel.message_encoding
    if enc not in _ENCODINGS:
        return f"unsupported message encoding {enc!r}"
    if schema is None or schema.encoding not in _ENCODINGS[enc]:
        return f"unsupported schema encoding {getattr(schema, 'encoding', None)!r} for {enc!r} messages"
    return None


def make_decoder(schema: Schema | None, channel: Channel, factories: list[Any]) -> Callable[[bytes], Any]:
    """bytes -> decoded message for one channel; `factories` must be fresh for each file."""
    if channel.message_encoding == "json":
        return lambda data: json.loads(bytes(data))
    for fac in factories:
        dec = fac.decoder_for(channel.message_encoding, schema)
        if dec is not None:
            return dec
    raise UnsupportedImage(f"no decoder for {channel.message_encoding!r}/{getattr(schema, 'encoding', None)!r}")


def _get(obj: Any, name: str, default: Any = None) -> Any:
    if obj is None:
        return default
    if isinstance(obj, dict):
        return obj.get(name, default)
    if hasattr(obj, "HasField") and hasattr(obj, "DESCRIPTOR"):  # protobuf: absent fields, missing fields
        fields = obj.DESCRIPTOR.fields_by_name
        if name not in fields:
            return default
        try:
            if not obj.HasField(name):  # unset sub-message (e.g. no timestamp)
                return default
        except ValueError:  # scalars/repeated fields without presence
            pass
    return getattr(obj, name, default)


def _time_ns(t: Any) -> int:
    """ns from a ROS 2 Time (sec/nanosec), genpy Time (secs/nsecs), protobuf Timestamp or JSON {sec, nsec}."""
    if t is None:
        return 0
    if hasattr(t, "ToNanoseconds"):
        return int(t.ToNanoseconds())
    sec = _get(t, "sec", None)
    if sec is None:
        sec = _get(t, "secs", None)
    if sec is None:
        sec = _get(t, "seconds", 0)
    nsec = _get(t, "nanosec", None)
    for alt in ("nsec", "nsecs", "nanos"):
        if nsec is None:
            nsec = _get(t, alt, None)
    return int(sec or 0) * 1_000_000_000 + int(nsec or 0)


def _bytes(data: Any) -> bytes:
    if isinstance(data, str):  # JSON: base64 text
        return base64.b64decode(data)
    if isinstance(data, (list, tuple)):
        return bytes(data)
    return bytes(data) if data is not None else b""


@dataclasses.dataclass
class CameraMessage:
    """The fields of one camera message that matter for frames."""

    kind: str  # 'raw' | 'compressed' | 'video'
    stamp_ns: int  # capture stamp (header.stamp / timestamp); 0 when absent
    frame_id: str
    data: bytes
    fmt: str = ""  # compressed/video: format string
    encoding: str = ""  # raw: pixel encoding
    width: int = 0
    height: int = 0
    step: int = 0
    is_bigendian: bool = False

    @classmethod
    def from_decoded(cls, kind: str, msg: Any) -> "CameraMessage":
        header = _get(msg, "header")
        stamp = _get(header, "stamp") if header is not None else _get(msg, "timestamp")
        frame_id = _get(header, "frame_id") if header is not None else _get(msg, "frame_id")
        out = cls(kind=kind, stamp_ns=_time_ns(stamp), frame_id=str(frame_id or ""), data=_bytes(_get(msg, "data")))
        if kind == "raw":
            out.encoding = str(_get(msg, "encoding", ""))
            out.width, out.height = int(_get(msg, "width", 0)), int(_get(msg, "height", 0))
            out.step = int(_get(msg, "step", 0))
            out.is_bigendian = bool(_get(msg, "is_bigendian", False))
        else:
            out.fmt = str(_get(msg, "format", ""))
        return out

    def depth_reason(self, topic: str) -> str | None:
        """Why this stream is depth rather than a camera picture (None when it is a picture)."""
        if self.kind == "raw" and is_depth_encoding(self.encoding):
            return f"depth image (encoding {self.encoding})"
        if self.kind == "compressed" and "compresseddepth" in self.fmt.lower():
            return f"depth image (format {self.fmt!r})"
        if "depth" in topic.lower() or "depth" in self.frame_id.lower():
            return "depth image (topic/frame name)"
        return None

    def to_rgb(self) -> Any:
        """RGB uint8 [H,W,3] for raw/compressed kinds (video packets need a `PacketDecoder`)."""
        if self.kind == "raw":
            return decode_raw(self.width, self.height, self.encoding, self.step, self.data, self.is_bigendian)
        if self.kind == "compressed":
            return decode_compressed(self.data, self.fmt)
        raise UnsupportedImage("video packets need a stateful decoder")


def camera_message(schema_name: str, msg: Any) -> CameraMessage:
    """The decode of one image message both readers share: its schema (type) name and its decoded
    fields (an mcap_ros1/ros2/protobuf/JSON message, or a rosbags message from a bag)."""
    kind = CAMERA_SCHEMAS.get(schema_name)
    if kind is None:
        raise UnsupportedImage(f"{schema_name} is not a camera message type")
    return CameraMessage.from_decoded(kind, msg)


__all__ = ["CAMERA_SCHEMAS", "CameraMessage", "camera_message", "DepthImage", "UnsupportedImage", "camera_kind", "make_decoder", "unsupported_reason"]
