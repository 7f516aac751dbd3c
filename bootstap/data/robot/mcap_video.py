"""Compressed-video packets from MCAP (`foxglove.CompressedVideo`) -> RGB frames, with PyAV.

Each message holds one Annex B access unit (h264/h265) and there are no B-frames, so decode
order is presentation order (docs/mcap.md §2.5). A packet can only be decoded after the
keyframe that starts its group of pictures; readers therefore locate keyframes with
`is_keyframe` and always decode from one, in message order, with one decoder per stream.

Damage: a packet that fails to decode, or a frame FFmpeg flags corrupt, taints every frame after it
until the next keyframe that decodes clean; tainted frames are dropped (`PacketDecoder.dropped`),
because frames predicted from damaged data come out unflagged but wrong (measured: one corrupt
H.264 packet at message 13 of a 10-frame GOP gave frames 14-19 unflagged and different from the
intact decode; the rule drops exactly 13-19). The same rule as `video_scan` for files.
"""

from __future__ import annotations

import av
import numpy as np

from bootstap.data.media.av_io import to_rgb

CODECS = {"h264": "h264", "avc": "h264", "h265": "hevc", "hevc": "hevc"}


def codec_name(fmt: str) -> str | None:
    """PyAV decoder name for a CompressedVideo `format` string, None when unsupported."""
    return CODECS.get((fmt or "").strip().lower())


def _nal_types(data: bytes, hevc: bool) -> list[int]:
    """NAL unit types of an Annex B buffer (start codes 00 00 01 / 00 00 00 01)."""
    out, i, n = [], 0, len(data)
    while True:
        i = data.find(b"\x00\x00\x01", i)
        if i < 0 or i + 3 >= n:
            return out
        b = data[i + 3]
        out.append((b >> 1) & 0x3F if hevc else b & 0x1F)
        i += 3


def is_keyframe(data: bytes, fmt: str) -> bool:
    """True when the access unit can start decoding: an h264 IDR (type 5) or an h265 IRAP (16–23)."""
    codec = codec_name(fmt)
    if codec is None:
        return False
    types = _nal_types(bytes(data), hevc=codec == "hevc")
    if codec == "hevc":
        return any(16 <= t <= 23 for t in types)
    return 5 in types


def no_keyframe_reason(index) -> str | None:
    """Why a video topic with messages gives no frame at all (None when it gives some or is not video):
    nothing before a keyframe can be decoded, and this one has none (`mcap_reader.StreamIndex`)."""
    if index is None or index.info.kind != "video" or len(index) or not len(index.log_ns):
        return None
    return (f"no frame decodes (no keyframe in its {len(index.log_ns)} messages: "
            "a video recording must start on, or contain, an IDR frame)")


def leading_loss(index) -> str | None:
    """For a video topic that starts inside a group of pictures: what its messages before the first keyframe
    cost ('N frame(s) before the first keyframe cannot be decoded (dropped)'); None otherwise."""
    if index is None or index.info.kind != "video" or not index.keyframe.any():
        return None
    lead = int(np.argmax(index.keyframe))
    return f"{lead} frame(s) before the first keyframe cannot be decoded (dropped)" if lead else None


class PacketDecoder:
    """Stateful decoder for one stream; feed packets in order, get (tag, RGB frame) pairs back."""

    def __init__(self, fmt: str) -> None:
        codec = codec_name(fmt)
        if codec is None:
            raise ValueError(f"unsupported video format {fmt!r}")
        self.ctx = av.CodecContext.create(codec, "r")
        self.ctx.thread_type = "NONE"  # frame threading would delay output by several packets
        self.errors = 0
        self.tainted = False
        self.dropped: list[int] = []  # tags of frames that decoded from damaged data

    def _frames(self, packet: av.Packet | None) -> list[tuple[int, np.ndarray]]:
        try:
            frames = self.ctx.decode(packet)
        except (av.error.InvalidDataError, av.error.EOFError, ValueError):
            self.errors += 1
            self.tainted = True
            return []
        out = []
        for f in frames:
            tag = int(f.pts) if f.pts is not None else -1
            if f.is_corrupt:
                self.tainted = True
            elif f.key_frame:
                self.tainted = False
            if self.tainted:
                self.dropped.append(tag)
            else:
                out.append((tag, to_rgb(f)))
        return out

    def decode(self, data: bytes, tag: int) -> list[tuple[int, np.ndarray]]:
        """Feed one access unit labelled `tag`; returns the frames that came out, by their tag."""
        pkt = av.Packet(bytes(data))
        pkt.pts = pkt.dts = tag
        return self._frames(pkt)

    def flush(self) -> list[tuple[int, np.ndarray]]:
        return self._frames(None)
