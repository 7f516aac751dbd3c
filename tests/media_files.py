"""Writers for the synthetic MCAP/mp4 inputs used by the data tests (no tests here).

Every writer uses the official libraries (mcap, mcap_ros2, mcap_ros1, mcap_protobuf, PyAV).
Frames come from `pattern(h, w, i)`: R is a horizontal ramp, G a vertical ramp and B encodes the
frame index (`B = 10 * i % 250 + 2`), so a decoded frame tells which source frame it was.
"""

from __future__ import annotations

import base64
import json
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

NS = 1_000_000_000
T0 = 1_700_000_000 * NS  # a 2023 Unix time

SEP = "=" * 80 + "\n"
ROS2_HEADER = (SEP + "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
               + SEP + "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n")
ROS2_IMAGE = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
              "uint32 step\nuint8[] data\n" + ROS2_HEADER)
ROS2_COMPRESSED = "std_msgs/Header header\nstring format\nuint8[] data\n" + ROS2_HEADER
ROS1_HEADER = SEP + "MSG: std_msgs/Header\nuint32 seq\ntime stamp\nstring frame_id\n"
ROS1_IMAGE = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
              "uint32 step\nuint8[] data\n" + ROS1_HEADER)
ROS1_COMPRESSED = "std_msgs/Header header\nstring format\nuint8[] data\n" + ROS1_HEADER


def frame_id_of(b_value: float) -> int:
    """Inverse of the B channel code (valid for i < 25)."""
    return int(round((b_value - 2) / 10))


def pattern(h: int, w: int, i: int = 0) -> np.ndarray:
    """RGB uint8 [h, w, 3]: R = x ramp, G = y ramp, B = frame code."""
    x = np.linspace(0, 255, w, dtype=np.float32)[None, :].repeat(h, 0)
    y = np.linspace(0, 255, h, dtype=np.float32)[:, None].repeat(w, 1)
    b = np.full((h, w), (10 * i) % 250 + 2, np.float32)
    return np.stack([x, y, b], -1).round().astype(np.uint8)


def jpeg(rgb: np.ndarray, quality: int = 95) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return buf.tobytes()


def png(img: np.ndarray) -> bytes:
    """PNG of an RGB (converted to BGR for OpenCV) or single-channel image."""
    src = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img
    ok, buf = cv2.imencode(".png", src)
    assert ok
    return buf.tobytes()


def ros2_writer(f, **kw):
    from mcap_ros2.writer import Writer

    return Writer(f, **kw)


def ros2_time(t: int) -> dict:
    return {"sec": t // NS, "nanosec": t % NS}


def write_ros2(path: Path, topics: dict, *, compression=CompressionType.ZSTD, chunk_size=1024 * 1024) -> Path:
    """topics: {topic: list of (kind, fields, stamp_ns, log_ns)}; kind 'raw'/'compressed'; written interleaved by log time."""
    rows = [(log, topic, kind, fields, stamp) for topic, msgs in topics.items() for kind, fields, stamp, log in msgs]
    rows.sort(key=lambda r: r[0])
    with open(path, "wb") as f:
        w = ros2_writer(f, compression=compression, chunk_size=chunk_size)
        s_raw = w.register_msgdef("sensor_msgs/msg/Image", ROS2_IMAGE)
        s_cmp = w.register_msgdef("sensor_msgs/msg/CompressedImage", ROS2_COMPRESSED)
        for seq, (log, topic, kind, fields, stamp) in enumerate(rows):
            msg = {"header": {"stamp": ros2_time(stamp), "frame_id": fields.pop("frame_id", "cam")}, **fields}
            w.write_message(topic, s_raw if kind == "raw" else s_cmp, msg, log_time=log, publish_time=log, sequence=seq)
        w.finish()
    return path


def raw_fields(img: np.ndarray, encoding: str, *, pad: int = 0, bigendian: bool = False) -> dict:
    """sensor_msgs/Image fields for an already-encoded pixel array [h, w(, c)] (uint8/uint16)."""
    h, w = img.shape[:2]
    if img.dtype == np.uint16:
        img = img.astype(">u2" if bigendian else "<u2")
    rows = np.ascontiguousarray(img).view(np.uint8).reshape(h, -1)
    if pad:
        rows = np.concatenate([rows, np.full((h, pad), 0xAB, np.uint8)], axis=1)
    return {"height": h, "width": w, "encoding": encoding, "is_bigendian": int(bigendian),
            "step": rows.shape[1], "data": rows.tobytes()}


def ros2_rgb_stream(n: int, h: int = 24, w: int = 32, *, dt_ns: int = NS // 30, stamp_offset: int = 0,
                    encoding: str = "rgb8", t0: int = T0) -> list:
    out = []
    for i in range(n):
        img = pattern(h, w, i)
        if encoding == "bgr8":
            img = img[:, :, ::-1]
        out.append(("raw", raw_fields(img, encoding), t0 + i * dt_ns + stamp_offset, t0 + i * dt_ns + 3_000_000))
    return out


def ros1_types():
    from mcap_ros1._vendor.genpy import dynamic

    img = dynamic.generate_dynamic("sensor_msgs/Image", ROS1_IMAGE)["sensor_msgs/Image"]
    cmp_ = dynamic.generate_dynamic("sensor_msgs/CompressedImage", ROS1_COMPRESSED)["sensor_msgs/CompressedImage"]
    return img, cmp_


def write_ros1(path: Path, n: int, h: int = 24, w: int = 32) -> Path:
    """'/cam/image_raw' (bgr8 raw) and '/cam/compressed' (jpeg) in ROS 1 encoding."""
    from mcap_ros1._vendor.genpy import Time
    from mcap_ros1.writer import Writer

    Img, Cmp = ros1_types()
    with open(path, "wb") as f:
        wr = Writer(f)
        for i in range(n):
            t = T0 + i * NS // 10
            rgb = pattern(h, w, i)
            m = Img()
            m.header.seq, m.header.stamp, m.header.frame_id = i, Time(t // NS, t % NS), "cam"
            m.height, m.width, m.encoding, m.is_bigendian, m.step = h, w, "bgr8", 0, w * 3
            m.data = rgb[:, :, ::-1].tobytes()
            wr.write_message("/cam/image_raw", m, log_time=t + 1000, publish_time=t + 1000)
            c = Cmp()
            c.header.stamp, c.header.frame_id = Time(t // NS, t % NS), "cam"
            c.format, c.data = "bgr8; jpeg compressed bgr8", jpeg(rgb)
            wr.write_message("/cam/compressed", c, log_time=t + 2000, publish_time=t + 2000)
        wr.finish()
    return path


def write_foxglove_pb(path: Path, n: int, h: int = 24, w: int = 32, *, video_frames: list | None = None) -> Path:
    """'/fox/jpeg' (CompressedImage), '/fox/raw' (RawImage rgb8) and optionally '/fox/video' (CompressedVideo h264)."""
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from mcap_protobuf.writer import Writer

    packets = h264_packets(video_frames) if video_frames is not None else []
    with open(path, "wb") as f:
        wr = Writer(f)
        for i in range(max(n, len(packets))):
            t = T0 + i * NS // 10
            if i < n:
                rgb = pattern(h, w, i)
                c = CompressedImage(frame_id="cam", format="jpeg", data=jpeg(rgb))
                c.timestamp.FromNanoseconds(t)
                wr.write_message("/fox/jpeg", c, log_time=t + 1000, publish_time=t + 1000)
                r = RawImage(frame_id="cam", width=w, height=h, encoding="rgb8", step=w * 3, data=rgb.tobytes())
                r.timestamp.FromNanoseconds(t)
                wr.write_message("/fox/raw", r, log_time=t + 2000, publish_time=t + 2000)
            if i < len(packets):
                v = CompressedVideo(frame_id="cam", format="h264", data=packets[i])
                v.timestamp.FromNanoseconds(t)
                wr.write_message("/fox/video", v, log_time=t + 3000, publish_time=t + 3000)
        wr.finish()
    return path


def h264_packets(frames: list, gop: int = 10) -> list[bytes]:
    """One Annex B access unit per frame, no B-frames (docs/mcap.md §5.5)."""
    h, w = frames[0].shape[:2]
    ctx = av.CodecContext.create("libx264", "w")
    ctx.width, ctx.height, ctx.pix_fmt = w, h, "yuv420p"
    ctx.time_base = Fraction(1, 10)
    ctx.framerate = Fraction(10, 1)
    ctx.options = {"bf": "0", "g": str(gop), "tune": "zerolatency", "preset": "ultrafast", "crf": "18"}
    out = []
    for i, rgb in enumerate(frames):
        fr = av.VideoFrame.from_ndarray(rgb, format="rgb24")
        fr.pts = i
        out += [bytes(p) for p in ctx.encode(fr)]
    out += [bytes(p) for p in ctx.encode(None)]
    assert len(out) == len(frames), (len(out), len(frames))
    return out


JSON_SCHEMA = {"type": "object", "properties": {"timestamp": {"type": "object"}, "frame_id": {"type": "string"},
                                                "format": {"type": "string"}, "data": {"type": "string", "contentEncoding": "base64"}}}


def write_json(path: Path, n: int, h: int = 24, w: int = 32, **writer_kw) -> Path:
    """'/json/png' (foxglove.CompressedImage, png) and '/json/raw' (foxglove.RawImage, bgr8) as JSON."""
    with open(path, "wb") as f:
        wr = McapWriter(f, compression=writer_kw.pop("compression", CompressionType.ZSTD), **writer_kw)
        wr.start(profile="", library="bootstap-tests")
        s1 = wr.register_schema("foxglove.CompressedImage", "jsonschema", json.dumps(JSON_SCHEMA).encode())
        s2 = wr.register_schema("foxglove.RawImage", "jsonschema", json.dumps(JSON_SCHEMA).encode())
        c1 = wr.register_channel("/json/png", "json", s1)
        c2 = wr.register_channel("/json/raw", "json", s2)
        for i in range(n):
            t = T0 + i * NS // 10
            rgb = pattern(h, w, i)
            ts = {"sec": t // NS, "nsec": t % NS}
            d1 = {"timestamp": ts, "frame_id": "cam", "format": "png", "data": base64.b64encode(png(rgb)).decode()}
            wr.add_message(c1, log_time=t + 1000, publish_time=t + 1000, data=json.dumps(d1).encode(), sequence=i)
            d2 = {"timestamp": ts, "frame_id": "cam", "width": w, "height": h, "encoding": "bgr8", "step": w * 3,
                  "data": base64.b64encode(rgb[:, :, ::-1].tobytes()).decode()}
            wr.add_message(c2, log_time=t + 2000, publish_time=t + 2000, data=json.dumps(d2).encode(), sequence=i)
        wr.finish()
    return path


def write_no_summary(path: Path, n: int, h: int = 24, w: int = 32) -> Path:
    return write_json(path, n, h, w, index_types=IndexType.NONE, repeat_channels=False, repeat_schemas=False,
                      use_statistics=False, use_summary_offsets=False)


def write_mp4(path: Path, frames: list, fps: int = 10) -> Path:
    h, w = frames[0].shape[:2]
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=fps)
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        s.options = {"crf": "12", "preset": "ultrafast"}
        for rgb in frames:
            for p in s.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")):
                c.mux(p)
        for p in s.encode(None):
            c.mux(p)
    return path


def truncate(src: Path, dst: Path, fraction: float) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[: int(len(data) * fraction)])
    return dst


def mono16_raw(h: int = 24, w: int = 32) -> dict:
    """sensor_msgs/Image fields of a 16UC1 depth image (millimetres)."""
    return raw_fields(np.full((h, w), 1500, np.uint16), "16UC1")
