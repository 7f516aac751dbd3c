"""The damaged-input corpus (issue 16): `make_corpus(dir) -> list[Case]` (no tests here).

Every case is written small (a few KB to a few hundred KB) from the writers in `media_files.py`,
`ShardWriter` and the TAP-Vid layout. A `Case` says which commands take it and, per command, the
outcome the issue's rule demands (a bad input costs exactly its bad part, says so in one line naming
the file, and the good input beside it still flows), with the clip and frame counts computed here from
how the file was made, independently of the readers. `tests/test_corpus.py` asserts every cell and
`scripts/reliability_table.py` prints the same cells as docs/reliability.md.

Outcomes: ``ok`` (read whole), ``partial`` (the good part is read, the rest reported), ``skipped`` (the
input gives nothing, the good input beside it runs), ``error`` (the command stops with one line, exit 2).
"""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import struct
import tarfile
import zlib
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
from media_files import (
    NS,
    ROS2_COMPRESSED,
    ROS2_IMAGE,
    T0,
    jpeg,
    pattern,
    raw_fields,
    ros2_time,
    write_mp4,
)

CLIP_LEN = 6  # frames per clip in every command run on the corpus
H, W = 32, 48  # frame size of every recording
N = 18  # frames of a damaged recording: 3 clips of CLIP_LEN
GOOD_FRAMES = 12  # the good neighbour: 2 clips
COMMANDS = ("inspect", "ingest", "train", "eval-unlabeled", "eval", "track")


@dataclasses.dataclass(frozen=True)
class Expect:
    """One cell: the outcome and the numbers the command's output must show."""

    outcome: str  # ok | partial | skipped | error
    clips: int | None = None  # clips this input gives (ingest manifest, eval-unlabeled; train draws at random)
    frames: int | None = None  # frames read (inspect: per the named topic or the video; track: frames tracked)
    says: tuple[str, ...] = ()  # substrings of the one-line reason, besides the file (topic, frame index, why)
    dropped: tuple[int, ...] | None = None  # ingest of an MCAP topic: the message ordinals reported as undecodable
    found_late: bool = False  # train: the damage shows only when a drawn clip reaches it (random starts)

    def text(self) -> str:
        nums = [f"{v} {k}" for k, v in (("clips", self.clips), ("frames", self.frames)) if v is not None]
        if self.found_late:
            nums.append("when a drawn clip reaches the damage")
        return self.outcome + (f" ({', '.join(nums)})" if nums else "")


@dataclasses.dataclass
class Case:
    kind: str  # e.g. "mp4: truncated late"
    path: Path  # the input given to the commands
    expect: dict[str, Expect]  # command -> cell; only the commands that take this input
    topic: str | None = None  # MCAP: the topic the reason and the counts are about
    files: list[Path] = dataclasses.field(default_factory=list)  # everything written for the case

    @property
    def group(self) -> str:
        return self.kind.split(":")[0]


def clips_avoiding(n: int, bad: set[int] | frozenset = frozenset(), length: int = CLIP_LEN) -> int:
    """Consecutive non-overlapping clips of `length` in `n` frames that hold none of the `bad` frames."""
    return sum(1 for s in range(0, n - length + 1, length) if not bad & set(range(s, s + length)))


# ----------------------------------------------------------------------------- writers
def good_video(path: Path, n: int = GOOD_FRAMES) -> Path:
    return write_mp4(path, [pattern(H, W, i) for i in range(n)], fps=10)


def faststart_mp4(path: Path, n: int = N) -> Path:
    """An mp4 with its index (moov) before the frames, so that a cut file keeps the frames before the cut."""
    with av.open(str(path), "w", options={"movflags": "faststart"}) as c:
        s = c.add_stream("libx264", rate=10)
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        s.options = {"crf": "12", "preset": "ultrafast"}  # ultrafast: no B-frames, decode order = display order
        for i in range(n):
            for p in s.encode(av.VideoFrame.from_ndarray(pattern(H, W, i), format="rgb24")):
                c.mux(p)
        for p in s.encode(None):
            c.mux(p)
    return path


def packet_ends(path: Path) -> tuple[int, list[int]]:
    """(end of the moov box, byte offset after each packet in display order) of an mp4."""
    data = path.read_bytes()
    pos, moov_end = 0, 0
    while pos + 8 <= len(data):
        size, name = struct.unpack(">I4s", data[pos:pos + 8])
        if name == b"moov":
            moov_end = pos + size
        pos += size
    with av.open(str(path)) as c:
        ends = [(p.pts, p.pos + p.size) for p in c.demux(c.streams.video[0]) if p.size]
    return moov_end, [e for _, e in sorted(ends)]


def ros2_log(path: Path, topics: dict[str, list[tuple[str, dict]]], chunk_size: int = 1024 * 1024) -> Path:
    """topics: {topic: [(schema kind 'raw' | 'compressed' | 'string', fields)]}, frames 0.1 s apart."""
    from mcap_ros2.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size)
        schemas = {"raw": w.register_msgdef("sensor_msgs/msg/Image", ROS2_IMAGE),
                   "compressed": w.register_msgdef("sensor_msgs/msg/CompressedImage", ROS2_COMPRESSED),
                   "string": w.register_msgdef("std_msgs/msg/String", "string data\n")}
        seq = 0
        for i in range(max(len(m) for m in topics.values())):
            for topic, msgs in topics.items():
                if i >= len(msgs):
                    continue
                kind, fields = msgs[i]
                t = T0 + i * NS // 10
                msg = dict(fields) if kind == "string" else {"header": {"stamp": ros2_time(t), "frame_id": "cam"}, **fields}
                w.write_message(topic, schemas[kind], msg, log_time=t + 1000, publish_time=t + 1000, sequence=seq)
                seq += 1
        w.finish()
    return path


def raw_stream(n: int = N) -> list[tuple[str, dict]]:
    return [("raw", raw_fields(pattern(H, W, i), "rgb8")) for i in range(n)]


def jpeg_stream(n: int = N, bad: set[int] = frozenset()) -> list[tuple[str, dict]]:
    rng = np.random.default_rng(7)
    return [("compressed", {"format": "jpeg",
                            "data": b"\xff\xd8\xff" + rng.bytes(400) if i in bad else jpeg(pattern(H, W, i))})
            for i in range(n)]


def huge_png() -> bytes:
    """A PNG whose header declares 60000 x 60000 RGB pixels (10.8 GB decoded), with a few bytes of data."""
    def chunk(name: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + name + body + struct.pack(">I", zlib.crc32(name + body) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", 60000, 60000, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + chunk(b"IEND", b"")


def video_log(path: Path, drop_first: int, n: int = 24, gop: int = 8) -> Path:
    """foxglove.CompressedVideo h264, one access unit per message, the first `drop_first` packets left out."""
    from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo
    from mcap_protobuf.writer import Writer

    ctx = av.CodecContext.create("libx264", "w")
    ctx.width, ctx.height, ctx.pix_fmt = W, H, "yuv420p"
    ctx.time_base, ctx.framerate = Fraction(1, 10), Fraction(10, 1)
    ctx.options = {"bf": "0", "g": str(gop), "keyint_min": str(gop), "sc_threshold": "0", "tune": "zerolatency",
                   "preset": "ultrafast"}
    packets = []
    for i in range(n):
        fr = av.VideoFrame.from_ndarray(pattern(H, W, i), format="rgb24")
        fr.pts = i
        packets += [bytes(p) for p in ctx.encode(fr)]
    packets += [bytes(p) for p in ctx.encode(None)]
    with open(path, "wb") as f:
        wr = Writer(f)
        for i in range(drop_first, n):
            t = T0 + i * NS // 10
            v = CompressedVideo(frame_id="cam", format="h264", data=packets[i])
            v.timestamp.FromNanoseconds(t)
            wr.write_message("/fox/video", v, log_time=t + 3000, publish_time=t + 3000)
        wr.finish()
    return path


def write_shard(path: Path, n: int = 3, damage: dict[int, tuple[str, bytes]] | None = None) -> Path:
    """A tar shard of `n` samples of CLIP_LEN frames (KEY.mp4 + KEY.json, as `bootstap ingest` writes them);
    `damage` replaces member ('mp4' or 'json') of sample i with other bytes."""
    from bootstap.data.media import av_io
    from bootstap.data.store.shards import ShardWriter

    damage = damage or {}
    writer = ShardWriter(path.parent, path.name[:-len("-000000.tar")], n)
    for k in range(n):
        frames = np.stack([pattern(H, W, k * CLIP_LEN + i) for i in range(CLIP_LEN)])
        meta = {"source": "corpus", "topic": None, "start": k * 0.6, "fps": 10.0, "width": W, "height": H,
                "frames": CLIP_LEN, "timestamps": [k * 0.6 + i / 10 for i in range(CLIP_LEN)]}
        members = {"mp4": av_io.encode_mp4(frames, 10.0), "json": json.dumps(meta).encode()}
        if k in damage:
            members[damage[k][0]] = damage[k][1]
        writer.add(f"clip_{k:06d}", members)
    (written,) = writer.finish()
    assert (path.parent / written["name"]) == path, written
    return path


def member_offsets(path: Path) -> list[tuple[str, int, int]]:
    with tarfile.open(path) as tf:
        return [(m.name, m.offset_data, m.size) for m in tf.getmembers()]


def tapvid_entry(t: int = 8, n: int = 5) -> dict:
    rng = np.random.default_rng(3)
    return {"video": np.stack([pattern(H, W, i) for i in range(t)]), "points": rng.uniform(0.1, 0.9, (n, t, 2)),
            "occluded": np.zeros((n, t), bool)}


# ----------------------------------------------------------------------------- the corpus
def _media_garbage(d: Path, ext: str, good: Path) -> list[Case]:
    """zero-byte, random bytes and text-as-media for one extension."""
    zero = d / f"zero{ext}"
    zero.write_bytes(b"")
    rnd = d / f"random{ext}"
    rnd.write_bytes(np.random.default_rng(5).bytes(6000))
    text = d / f"text{ext}"
    text.write_text("this is a text file, not media\n" * 40)
    out = []
    for kind, p in (("zero-byte", zero), ("random bytes", rnd), ("text as media", text)):
        out.append(Case(f"{ext[1:]}: {kind}", p, _unreadable(ext), files=[p]))
    return out


def _unreadable(ext: str) -> dict[str, Expect]:
    """The cells of a file that holds nothing readable, by extension."""
    if ext == ".tar":
        return {"train": Expect("skipped"), "eval-unlabeled": Expect("skipped", clips=0)}
    return {"inspect": Expect("error"), "ingest": Expect("skipped", clips=0), "train": Expect("skipped"),
            "eval-unlabeled": Expect("skipped", clips=0), "track": Expect("error")}


def _sample_lost() -> dict[str, Expect]:
    """The cells of a shard whose second sample is damaged: the other two samples are read."""
    return {"train": Expect("partial", says=("clip_000001",), found_late=True),
            "eval-unlabeled": Expect("partial", clips=2, says=("clip_000001",))}


def make_corpus(d: str | os.PathLike) -> list[Case]:
    """Write every case under `d` (and the good neighbour `d/good.mp4`); returns the cases."""
    d = Path(d)
    d.mkdir(parents=True, exist_ok=True)
    good = good_video(d / "good.mp4")
    cases: list[Case] = []

    # ---- mp4
    cases += _media_garbage(d, ".mp4", good)
    src = faststart_mp4(d / "full.mp4")
    moov_end, ends = packet_ends(src)
    early, late = d / "cut_early.mp4", d / "cut_late.mp4"
    early.write_bytes(src.read_bytes()[: moov_end // 2])  # inside the index: nothing is readable
    kept = 13  # cut right after the 13th frame's packet: 13 whole frames, 5 lost
    late.write_bytes(src.read_bytes()[: ends[kept - 1]])
    cases.append(Case("mp4: truncated early", early, _unreadable(".mp4"), files=[early]))
    cases.append(Case("mp4: truncated late", late, {
        "inspect": Expect("partial", frames=kept),
        "ingest": Expect("partial", clips=clips_avoiding(kept)),
        "train": Expect("partial"),
        "eval-unlabeled": Expect("partial", clips=clips_avoiding(kept)),
        "track": Expect("partial", frames=kept)}, files=[late]))
    wrong = d / "video_named.mcap"
    wrong.write_bytes(good.read_bytes())
    cases.append(Case("mp4: wrong extension (.mcap)", wrong, {
        "inspect": Expect("error", says=("not an MCAP file",)), "ingest": Expect("skipped", clips=0, says=("not an MCAP file",)),
        "train": Expect("skipped", says=("not an MCAP file",)), "eval-unlabeled": Expect("skipped", clips=0),
        "track": Expect("error", says=("not an MCAP file",))}, files=[wrong]))
    short = good_video(d / "short.mp4", n=3)
    cases.append(Case("mp4: too short a recording", short, {
        "inspect": Expect("ok", frames=3), "ingest": Expect("skipped", clips=0, says=("too short",)),
        "train": Expect("skipped", says=("too short",)), "eval-unlabeled": Expect("skipped", clips=0, says=("too short",)),
        "track": Expect("ok", frames=3)}, files=[short]))

    # ---- MCAP: damaged files
    cases += _media_garbage(d, ".mcap", good)
    full = ros2_log(d / "full.mcap", {"/cam/raw": raw_stream()}, chunk_size=1)  # one message per chunk
    from mcap.reader import make_reader

    with open(full, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    data = full.read_bytes()
    early, late = d / "cut_early.mcap", d / "cut_late.mcap"
    early.write_bytes(data[:100])  # the header and a little more
    kept = 13
    c = chunks[kept]  # cut in the middle of the 14th chunk: 13 whole messages
    late.write_bytes(data[: c.chunk_start_offset + c.chunk_length // 2])
    cases.append(Case("mcap: truncated early", early, {
        "inspect": Expect("partial", frames=0, says=("damaged",)), "ingest": Expect("skipped", clips=0), "train": Expect("skipped"),
        "eval-unlabeled": Expect("skipped", clips=0), "track": Expect("error")}, files=[early]))
    cases.append(Case("mcap: truncated late", late, {
        "inspect": Expect("partial", frames=kept, says=("damaged",)),
        "ingest": Expect("partial", clips=clips_avoiding(kept)), "train": Expect("partial"),
        "eval-unlabeled": Expect("partial", clips=clips_avoiding(kept)),
        "track": Expect("partial", frames=kept, says=("damaged",))}, topic="/cam/raw", files=[late]))
    wrong = d / "log_named.mp4"
    wrong.write_bytes(full.read_bytes())
    cases.append(Case("mcap: wrong extension (.mp4)", wrong, {
        "inspect": Expect("ok", frames=N), "ingest": Expect("skipped", clips=0), "train": Expect("skipped"),
        "eval-unlabeled": Expect("skipped", clips=0), "track": Expect("error")}, topic="/cam/raw", files=[wrong]))

    # ---- MCAP: damaged topics and frames
    def log_case(kind: str, name: str, topics: dict, expect: dict[str, Expect], topic: str | None = "/cam/a") -> None:
        p = ros2_log(d / name, topics)
        cases.append(Case(f"mcap: {kind}", p, expect, topic=topic, files=[p]))

    strings = [("string", {"data": f"hello {i}"}) for i in range(N)]
    log_case("no camera topic", "no_camera.mcap", {"/chatter": strings}, {
        "inspect": Expect("ok", frames=0), "ingest": Expect("skipped", clips=0, says=("no usable camera",)),
        "train": Expect("skipped", says=("no usable camera",)), "eval-unlabeled": Expect("skipped", clips=0),
        "track": Expect("error", says=("no usable camera",))}, topic=None)
    for kind, name, bad in (("corrupt JPEG, first frame", "jpeg_first.mcap", {0}),
                            ("corrupt JPEG, one in the middle", "jpeg_middle.mcap", {9}),
                            ("corrupt JPEGs, several", "jpeg_several.mcap", {1, 3, 15})):
        log_case(kind, name, {"/cam/a": jpeg_stream(bad=bad)}, {
            "inspect": Expect("ok", frames=N),  # inspect reads no pixels beyond the first decodable frame
            "ingest": Expect("partial", clips=clips_avoiding(N, bad), says=(f"{len(bad)} undecodable frame",),
                             dropped=tuple(sorted(bad))),
            "train": Expect("partial", found_late=True), "eval-unlabeled": Expect("partial", clips=clips_avoiding(N, bad)),
            "track": Expect("partial", frames=N, says=(f"{len(bad)} undecodable frame",))})  # bad frames held
    weird = [("raw", {**raw_fields(pattern(H, W, i), "rgb8"), "encoding": "weird24"}) for i in range(N)]
    log_case("unknown image encoding", "weird_encoding.mcap", {"/cam/a": weird}, {
        "inspect": Expect("skipped", frames=0, says=("weird24",)), "ingest": Expect("skipped", clips=0, says=("weird24",)),
        "train": Expect("skipped", says=("weird24",)), "eval-unlabeled": Expect("skipped", clips=0, says=("weird24",)),
        "track": Expect("error", says=("weird24",))})
    short_rows = [("raw", {**raw_fields(pattern(H, W, i), "rgb8"), "height": H + 8}) for i in range(N)]
    log_case("data length not width x height", "bad_length.mcap", {"/cam/a": short_rows}, {
        "inspect": Expect("skipped", frames=0, says=("bytes for",)), "ingest": Expect("skipped", clips=0, says=("bytes for",)),
        "train": Expect("skipped", says=("bytes for",)), "eval-unlabeled": Expect("skipped", clips=0, says=("bytes for",)),
        "track": Expect("error", says=("bytes for",))})
    huge = jpeg_stream()
    huge[9] = ("compressed", {"format": "png", "data": huge_png()})
    log_case("huge declared dimensions (one 60000x60000 PNG)", "huge.mcap", {"/cam/a": huge}, {
        "inspect": Expect("ok", frames=N), "ingest": Expect("partial", clips=clips_avoiding(N, {9}), says=("1 undecodable frame",), dropped=(9,)),
        "train": Expect("partial", found_late=True), "eval-unlabeled": Expect("partial", clips=clips_avoiding(N, {9})),
        "track": Expect("partial", frames=N, says=("1 undecodable frame",))})  # frame t stays frame t: held
    from media_files import write_no_summary

    nosum = write_no_summary(d / "no_summary.mcap", N, H, W)  # two JSON topics, read by a scan
    cases.append(Case("mcap: no index or summary", nosum, {
        "inspect": Expect("ok", frames=N), "ingest": Expect("ok", clips=2 * clips_avoiding(N)), "train": Expect("ok"),
        "eval-unlabeled": Expect("ok", clips=2 * clips_avoiding(N)), "track": Expect("error", says=("--topic",))},
        topic="/json/png", files=[nosum]))
    pstart = video_log(d / "p_frame_start.mcap", drop_first=3)  # 21 messages, the first keyframe is the 6th
    usable = 24 - 8
    cases.append(Case("mcap: H.264 starting on a P-frame", pstart, {
        "inspect": Expect("partial", frames=usable), "ingest": Expect("partial", clips=clips_avoiding(usable)),
        "train": Expect("partial"), "eval-unlabeled": Expect("partial", clips=clips_avoiding(usable)),
        "track": Expect("partial", frames=usable)}, topic="/fox/video", files=[pstart]))

    # ---- frame folders
    def folder(name: str, n: int, bad: set[int] = frozenset()) -> Path:
        f = d / name
        f.mkdir()
        for i in range(n):
            p = f / f"frame_{i:03d}.png"
            if i in bad:
                p.write_bytes(b"\x89PNG\r\n\x1a\n" + np.random.default_rng(i).bytes(300))
            else:
                from media_files import png

                p.write_bytes(png(pattern(H, W, i)))
        return f

    corrupt = folder("frames_corrupt", N, {9})
    cases.append(Case("frames: a corrupt image", corrupt, {
        "ingest": Expect("partial", clips=clips_avoiding(N, {9}), says=("frame_009.png",)),
        "train": Expect("partial", found_late=True), "eval-unlabeled": Expect("partial", clips=clips_avoiding(N, {9}))}, files=[corrupt]))
    empty = d / "frames_empty"
    empty.mkdir()
    cases.append(Case("frames: an empty folder", empty, {
        "ingest": Expect("skipped", clips=0, says=("is a folder with no video, image",)),
        "train": Expect("skipped", says=("is a folder with no video, image",)),
        "eval-unlabeled": Expect("skipped", clips=0, says=("is a folder with no video, image",))}, files=[empty]))
    loop = folder("frames_loop", GOOD_FRAMES)
    (loop / "again").symlink_to(loop, target_is_directory=True)
    cases.append(Case("frames: a symlink loop", loop, {
        "ingest": Expect("ok", clips=clips_avoiding(GOOD_FRAMES)), "train": Expect("ok"),
        "eval-unlabeled": Expect("ok", clips=clips_avoiding(GOOD_FRAMES))}, files=[loop]))

    # ---- tar shards
    cases += _media_garbage(d, ".tar", good)
    whole = write_shard(d / "whole-000000.tar")
    offsets = member_offsets(whole)
    data = whole.read_bytes()
    early, late = d / "cut_early.tar", d / "cut_late.tar"
    early.write_bytes(data[:300])  # inside the first member's header
    name, off, size = next(m for m in offsets if m[0] == "clip_000002.mp4")
    late.write_bytes(data[: off + size // 2])  # inside the third sample's video: two whole samples
    cases.append(Case("tar: truncated early", early, _unreadable(".tar"), files=[early]))
    cases.append(Case("tar: truncated late", late, {"train": Expect("partial"), "eval-unlabeled": Expect("partial", clips=2)},
                      files=[late]))
    wrong = d / "shard_named.mp4"
    wrong.write_bytes(data)
    cases.append(Case("tar: wrong extension (.mp4)", wrong, _unreadable(".tar"), files=[wrong]))
    member = write_shard(d / "bad_member-000000.tar", damage={1: ("mp4", np.random.default_rng(9).bytes(2000))})
    cases.append(Case("tar: a corrupt member", member, _sample_lost(), files=[member]))
    sidecar = write_shard(d / "bad_json-000000.tar", damage={1: ("json", b"{not json")})
    cases.append(Case("tar: a bad JSON sidecar", sidecar, _sample_lost(), files=[sidecar]))

    # ---- TAP-Vid pickles: a good video and a bad one in one file
    for kind, says in (("NaN points", "visible points are NaN"), ("pixel coordinates", "look like pixels"),
                       ("missing keys", "missing key(s) occluded")):
        bad = tapvid_entry()
        if kind == "NaN points":
            bad["points"][2, 3] = np.nan
        elif kind == "pixel coordinates":
            bad["points"] = bad["points"] * [W, H]
        else:
            del bad["occluded"]
        p = d / f"tapvid_{kind.split()[0].lower()}.pkl"
        p.write_bytes(pickle.dumps({"vid_ok": tapvid_entry(), "vid_bad": bad}))
        cases.append(Case(f"tapvid: {kind}", p, {"eval": Expect("error", says=("vid_bad", says))}, files=[p]))
    return cases


__all__ = ["CLIP_LEN", "COMMANDS", "GOOD_FRAMES", "Case", "Expect", "H", "N", "W", "clips_avoiding", "make_corpus"]
