"""Camera streams in MCAP files: discover them, index their timestamps, read frames by index.

Reading follows docs/mcap.md §4 and §8:

* A file whose summary has chunk indexes is read *indexed* (SeekingReader, log-time order, time
  windows seek by chunk). Anything else (no summary, a truncated/crashed recording, garbled
  footer) is read by a *scan* in file order (NonSeekingReader, ``log_time_order=False``) that
  stops at the first damaged record, so every complete chunk/message before the damage is used.
* Decoder factories are created fresh for every file (they cache by schema id).
* Each camera topic is one stream. Its messages are numbered by *ordinal* in the file's
  canonical order (log-time order when indexed, file order when scanned); frames are fetched
  by ordinal, and video topics are decoded from the keyframe at or before the first wanted one.
* Frame time (§3): the capture stamp (header.stamp / foxglove timestamp) when it is *sane*,
  else publish_time when it differs from log_time and is sane, else log_time (`frame_clock`).
  Frames are then sorted by that time with duplicate stamps dropped.
* Each message's frame size is indexed too, where known without decoding (`frame_sizes`: a size change
  mid-topic splits it into segments that clips do not span).
* Depth streams (16UC1/32FC1/compressedDepth encodings, or "depth" in the topic or frame id)
  and undecodable streams are reported with a reason instead of read.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import logging
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator

import numpy as np
from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory as PbDecoderFactory
from mcap_ros1.decoder import DecoderFactory as Ros1DecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from bootstap.data.core import remote
from bootstap.data.robot.mcap_messages import CameraMessage, camera_kind, camera_message, make_decoder, unsupported_reason
from bootstap.data.robot.frame_clock import choose_clock
from bootstap.data.robot.frame_sizes import message_size
from bootstap.data.robot.mcap_video import PacketDecoder, codec_name, is_keyframe
from bootstap.data.core.sampling import order_frames

log = logging.getLogger(__name__)


@dataclasses.dataclass
class StreamInfo:
    """One camera topic of one file."""

    path: str
    topic: str
    schema: str
    kind: str  # 'raw' | 'compressed' | 'video'
    message_encoding: str
    count: int | None = None  # message count from the summary statistics, when present
    encoding: str = ""  # raw pixel encoding or compressed/video format of the first message
    width: int = 0
    height: int = 0

    @property
    def name(self) -> str:
        return f"{self.path}:{self.topic}"


@dataclasses.dataclass
class StreamIndex:
    """Per-message times of one stream, in canonical order, plus the frame order to sample from."""

    info: StreamInfo
    log_ns: np.ndarray  # int64 [N]
    publish_ns: np.ndarray  # int64 [N]
    stamp_ns: np.ndarray  # int64 [N], 0 where absent
    keyframe: np.ndarray  # bool [N] (video: decodable start points; stills: all True)
    clock: str = "log_time"
    order: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, np.int64))  # ordinals sorted by time
    timestamps: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))  # float64 s, of `order`
    damage: str | None = None
    sizes: np.ndarray | None = None  # int [N, 2]: (width, height) per message, 0 where not known (`frame_sizes`)

    def finalize(self) -> "StreamIndex":
        times, self.clock = choose_clock(self.stamp_ns, self.publish_ns, self.log_ns)
        usable = np.arange(len(times))
        if self.info.kind == "video":  # nothing before the first keyframe can be decoded
            kf = np.flatnonzero(self.keyframe)
            usable = usable[kf[0]:] if len(kf) else usable[:0]
        sub = order_frames(times[usable])
        self.order = usable[sub].astype(np.int64)
        self.timestamps = times[self.order].astype(np.float64) / 1e9
        return self

    def __len__(self) -> int:
        return len(self.order)


def _factories() -> list[Any]:
    return [Ros2DecoderFactory(), Ros1DecoderFactory(), PbDecoderFactory()]


class McapFile:
    """One open MCAP file with fresh decoders; `mode` is 'indexed' or 'scan' (see module doc)."""

    def __init__(self, path: str | Path) -> None:
        self.path = str(path)
        self._f = remote.open_read(self.path)  # a local file, or an object read by range requests
        self.damage: str | None = None
        self._decoders: dict[int, Any] = {}
        self._factories = _factories()
        self.summary = None
        try:
            reader = make_reader(self._f)  # checks the magic only
        except Exception as e:
            self._f.close()
            raise ValueError(f"not an MCAP file ({type(e).__name__})") from None
        try:
            self.summary = reader.get_summary()
        except Exception as e:
            self.damage = f"unreadable summary ({type(e).__name__})"
        self.mode = "indexed" if self.summary is not None and self.summary.chunk_indexes else "scan"
        self._reader = reader

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> "McapFile":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def decode(self, schema: Any, channel: Any, data: bytes) -> CameraMessage:
        dec = self._decoders.get(channel.id)
        if dec is None:
            dec = self._decoders[channel.id] = make_decoder(schema, channel, self._factories)
        return camera_message(schema.name, dec(data))

    def messages(self, topics: list[str] | None, start_ns: int | None = None, end_ns: int | None = None) -> Iterator[tuple]:
        """(schema, channel, message) in canonical order. Indexed reads raise on damage; scans stop
        at the first damaged record and note it in `self.damage`."""
        if self.mode == "indexed":
            kw = {}
            if start_ns is not None:
                kw["starting_at"] = int(start_ns)
            if end_ns is not None:
                kw["ending_before"] = int(end_ns)
            yield from self._reader.iter_messages(topics=topics, log_time_order=True, **kw)
            return
        self._f.seek(0)
        try:
            yield from NonSeekingReader(self._f).iter_messages(topics=topics, log_time_order=False)
        except Exception as e:
            self.damage = f"stopped at damaged data ({type(e).__name__}: {e})"[:200]

    def camera_channels(self) -> list[tuple[Any, Any]]:
        """(schema, channel) of every camera channel in the summary (indexed mode only)."""
        s = self.summary
        out = []
        for cid in sorted(s.channels):
            ch = s.channels[cid]
            sc = s.schemas.get(ch.schema_id)
            if camera_kind(sc) is not None:
                out.append((sc, ch))
        return out


def match_topics(topic: str, patterns: Iterable[str] | None) -> bool:
    """Topic selection by exact name or glob; None selects everything."""
    if patterns is None:
        return True
    return any(topic == p or fnmatch.fnmatchcase(topic, p) for p in patterns)


def _info(mf: McapFile, schema: Any, channel: Any, first: CameraMessage | None) -> StreamInfo:
    stats = mf.summary.statistics if mf.summary is not None else None
    count = stats.channel_message_counts.get(channel.id) if stats is not None else None
    info = StreamInfo(mf.path, channel.topic, schema.name, camera_kind(schema), channel.message_encoding, count)
    if first is not None:
        info.encoding = first.encoding or first.fmt
        info.width, info.height = first.width, first.height
    return info


def _probe_reason(first: CameraMessage, topic: str) -> str | None:
    """Why the stream whose first message is `first` cannot be read as RGB (None when it can)."""
    why = first.depth_reason(topic)
    if why:
        return why
    if first.kind == "video":
        return None if codec_name(first.fmt) else f"unsupported video format {first.fmt!r}"
    try:
        first.to_rgb()
    except Exception as e:
        return f"undecodable first frame: {e}"
    return None


PROBE_MESSAGES = 8  # a topic is refused only when none of its first few frames decodes


def _probe(mf: McapFile, messages: Iterable[tuple[Any, Any, Any]], topic: str) -> tuple[CameraMessage | None, str | None]:
    """(a decodable early message, None) or (None, why the topic cannot be read): one corrupt first
    frame does not refuse a topic; a structural problem (depth, unsupported codec) does at once."""
    first, why = None, "no messages"
    for k, (sc, ch, msg) in enumerate(messages):
        if k >= PROBE_MESSAGES:
            break
        try:
            cm = mf.decode(sc, ch, msg.data)
        except Exception as e:
            why = f"undecodable message ({type(e).__name__}: {e})"[:200]
            continue
        first = first or cm
        why = _probe_reason(cm, topic)
        if why is None:
            return cm, None
        if not why.startswith("undecodable first frame"):
            break
    if why and why.startswith("undecodable first frame") and first is not None:
        why = why.replace("undecodable first frame", f"no decodable frame among the first {PROBE_MESSAGES}", 1)
    return None, why


def _accumulate(mf: McapFile, topics: set[str] | None) -> tuple[dict[str, dict], list[tuple[str, str]]]:
    """One pass over the file collecting per-topic times (and the first message) of camera topics."""
    acc: dict[str, dict] = {}
    bad: dict[str, str] = {}
    try:
        for schema, channel, msg in mf.messages(sorted(topics) if topics is not None else None):
            topic = channel.topic
            if topic in bad or camera_kind(schema) is None:
                continue
            a = acc.get(topic)
            if a is None:
                why = unsupported_reason(schema, channel)
                if why:
                    bad[topic] = why
                    continue
                a = acc[topic] = {"schema": schema, "channel": channel, "first": None, "log": [], "pub": [], "stamp": [], "key": [], "size": []}
            try:
                cm = mf.decode(schema, channel, msg.data)
            except Exception as e:  # one bad message: leave it out
                if a["first"] is None and not a["log"]:
                    bad[topic] = f"undecodable message ({type(e).__name__}: {e})"[:200]
                    del acc[topic]
                continue
            if a["first"] is None:
                a["first"] = cm
            a["log"].append(msg.log_time)
            a["pub"].append(msg.publish_time)
            a["stamp"].append(cm.stamp_ns)
            a["key"].append(is_keyframe(cm.data, cm.fmt) if cm.kind == "video" else True)
            a["size"].append(message_size(cm))
    except Exception as e:  # indexed read broke part-way: keep what came before
        mf.damage = f"stopped at damaged data ({type(e).__name__}: {e})"[:200]
    return acc, sorted(bad.items())


def _index_from(mf: McapFile, a: dict) -> StreamIndex:
    i64 = lambda k: np.asarray(a[k], dtype=np.int64)  # noqa: E731
    idx = StreamIndex(_info(mf, a["schema"], a["channel"], a["first"]), i64("log"), i64("pub"), i64("stamp"),
                      np.asarray(a["key"], dtype=bool), damage=mf.damage,
                      sizes=np.asarray(a["size"], dtype=np.int64).reshape(-1, 2))
    return idx.finalize()


def discover(mf: McapFile, topics: Iterable[str] | None = None) -> tuple[list[StreamInfo], list[tuple[str, str]], dict[str, StreamIndex]]:
    """Camera streams of a file: (usable streams, [(topic, skip reason)], indexes already built).

    Indexed files are probed from the summary plus each topic's first message; scanned files
    need a full pass, whose indexes are returned so they need not be built twice.
    """
    pats = None if topics is None else ([topics] if isinstance(topics, str) else list(topics))
    streams: list[StreamInfo] = []
    skipped: list[tuple[str, str]] = []
    built: dict[str, StreamIndex] = {}
    if mf.mode == "indexed":
        for schema, channel in mf.camera_channels():
            if not match_topics(channel.topic, pats) or any(s.topic == channel.topic for s in streams):
                continue
            why = unsupported_reason(schema, channel)
            first = None
            if why is None:
                try:
                    first, why = _probe(mf, mf.messages([channel.topic]), channel.topic)
                except Exception as e:
                    why = f"unreadable first message ({type(e).__name__}: {e})"[:200]
            if why:
                skipped.append((channel.topic, why))
            else:
                streams.append(_info(mf, schema, channel, first))
        return streams, skipped, built
    acc, bad = _accumulate(mf, None)
    skipped.extend((t, why) for t, why in bad if match_topics(t, pats))
    for topic in sorted(acc):
        if not match_topics(topic, pats):
            continue
        a = acc[topic]
        why = _probe_reason(a["first"], topic)
        if why:
            skipped.append((topic, why))
            continue
        idx = _index_from(mf, a)
        if len(idx) == 0:
            skipped.append((topic, "no decodable frames (no keyframe)"))
            continue
        streams.append(idx.info)
        built[topic] = idx
    return streams, skipped, built


def build_indexes(mf: McapFile, topics: Iterable[str]) -> dict[str, StreamIndex]:
    """Indexes for the given topics of a file, in one pass."""
    acc, _ = _accumulate(mf, set(topics))
    return {t: _index_from(mf, a) for t, a in acc.items()}


def read_frames(mf: McapFile, index: StreamIndex, ordinals: Iterable[int],
                on_error: Callable[[int, Exception], None] | None = None) -> dict[int, np.ndarray]:
    """RGB frames for the given message ordinals of one stream ({ordinal: uint8 [H,W,3]}).

    Raises when a wanted frame cannot be read or decoded; with ``on_error(ordinal, error)``, an image
    message that does not decode is reported there and left out of the result instead (one bad frame
    costs that frame), and frames that never arrive are simply absent.
    """
    need = sorted({int(o) for o in ordinals})
    if not need:
        return {}
    video = index.info.kind == "video"
    first, last = need[0], need[-1]
    if video:
        kf = np.flatnonzero(index.keyframe[: first + 1])
        if not len(kf):
            raise ValueError(f"no keyframe before message {first}")
        first = int(kf[-1])
    wanted = set(need)
    out: dict[int, np.ndarray] = {}
    dec = None
    if mf.mode == "indexed":
        ordinal = int(np.searchsorted(index.log_ns, index.log_ns[first], side="left"))
        it = mf.messages([index.info.topic], int(index.log_ns[first]), int(index.log_ns[last]) + 1)
    else:
        ordinal, it = 0, mf.messages([index.info.topic])
    for schema, channel, msg in it:
        o, ordinal = ordinal, ordinal + 1
        if o < first:
            continue
        if o >= len(index.log_ns) or msg.log_time != index.log_ns[o]:
            raise ValueError(f"message {o} of {index.info.topic} moved (file changed since indexing?)")
        if video:
            cm = mf.decode(schema, channel, msg.data)
            dec = dec or PacketDecoder(cm.fmt)
            out.update((t, f) for t, f in dec.decode(cm.data, o) if t in wanted)
        elif o in wanted:
            try:
                out[o] = mf.decode(schema, channel, msg.data).to_rgb()
            except Exception as e:  # a corrupt JPEG / PNG, a size that does not match the data
                if on_error is None:
                    raise ValueError(f"message {o} (log time {msg.log_time} ns): {e}") from None
                on_error(o, e)
        if o >= last:
            break
    if dec is not None:
        out.update((t, f) for t, f in dec.flush() if t in wanted)
        for t in (t for t in dec.dropped if t in wanted and on_error is not None):  # decoded from damaged data
            on_error(t, ValueError("video frame decoded from damaged data (dropped up to the next keyframe)"))
    missing = wanted - out.keys()
    if missing and on_error is None:
        raise ValueError(f"{len(missing)} of {len(wanted)} frames unreadable (first: message {min(missing)})"
                         + (f"; {mf.damage}" if mf.damage else ""))
    return out
