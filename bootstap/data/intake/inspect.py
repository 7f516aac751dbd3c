"""`bootstap inspect FILE [--json]`: the camera topics of an MCAP file or ROS bag, or a video's stream.

MCAP and bags (ROS 1 .bag, ROS 2 .db3 or bag folder; the same columns): per camera topic its
schema, message encoding, pixel encoding/format, message count, frame size, rate (median spacing
of the chosen clock), time span and which clock was used; topics that cannot be used (depth,
unsupported, or whose first frames do not decode) with the reason; and any damage (truncated
recording), and where a topic's frame size changes (frame index and time; `frame_sizes.py`). Video: codec, size, fps, frames, duration. The frame count of a video is the number
of frames that really decode: files up to 128 MB are decoded in full (`video_scan.decode_summary`;
a truncated or damaged file shows "24 (claims 64)" and a line on the damage); larger files show
the container's claim and say that they were not decoded. A missing or unreadable file prints one
line naming it and exits with code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from bootstap.data.core import remote
from bootstap.data.core.inputs import sniff
from bootstap.data.core.sampling import estimate_fps

MCAP_MAGIC = b"\x89MCAP0\r\n"


def describe_recording(path: str, kind: str = "mcap") -> dict[str, Any]:
    """The JSON of an MCAP file (kind 'mcap') or a ROS bag ('bag'); both have the same topic fields."""
    from bootstap.data.robot.frame_sizes import size_changes
    from bootstap.data.robot.mcap_reader import build_indexes, discover, read_frames
    from bootstap.data.robot.recording import header_of, open_recording

    with open_recording(path, kind) as mf:
        header = header_of(mf)
        streams, skipped, built = discover(mf)
        todo = [s.topic for s in streams if s.topic not in built]
        indexes = {**built, **(build_indexes(mf, todo) if todo else {})}
        topics, undecodable = [], []
        for s in streams:
            idx = indexes.get(s.topic)
            why = _decode_problem(mf, idx, read_frames)
            if why:
                undecodable.append({"topic": s.topic, "reason": why})
                continue
            row: dict[str, Any] = {"topic": s.topic, "schema": s.schema, "message_encoding": s.message_encoding,
                                   "encoding": s.encoding, "messages": len(idx.log_ns) if idx else 0,
                                   "frames": len(idx) if idx else 0, "width": s.width or None, "height": s.height or None}
            if idx is not None and len(idx):
                ts = idx.timestamps
                fps = estimate_fps(ts)
                row.update(fps=round(fps, 3) if fps else None, start_s=float(ts[0]), end_s=float(ts[-1]),
                           duration_s=round(float(ts[-1] - ts[0]), 6), clock=idx.clock)
                changes = size_changes(idx)
                if changes:
                    row["size_changes"] = changes
                if not row["width"]:
                    try:
                        img = next(iter(read_frames(mf, idx, [int(idx.order[0])]).values()))
                        row["height"], row["width"] = int(img.shape[0]), int(img.shape[1])
                    except Exception as e:
                        row["size_error"] = f"{type(e).__name__}: {e}"[:120]
            topics.append(row)
        other = 0
        if mf.summary is not None:
            cams = {s.topic for s in streams} | {t for t, _ in skipped}
            other = len({ch.topic for ch in mf.summary.channels.values()} - cams)
        return {"file": path, "type": kind, "header": header, "read_mode": mf.mode, "damage": mf.damage,
                "camera_topics": topics,
                "unusable_topics": [{"topic": t, "reason": r} for t, r in skipped] + undecodable,
                "other_topics": other}


DECODE_PROBE = 8  # frames tried per topic: one that decodes lists it as usable
INSPECT_DECODE_MB = 128  # = video_scan.INSPECT_DECODE_BYTES, kept here so that rendering imports no decoder


def _decode_problem(mf: Any, idx: Any, read_frames: Any) -> str | None:
    """Why a listed topic gives no frame (no keyframe, nothing decodes), from decoding its first few frames."""
    if idx is None or len(idx.log_ns) == 0:
        return "unusable: no messages could be read"
    from bootstap.data.robot.mcap_video import no_keyframe_reason

    if len(idx) == 0:
        return f"unusable: {no_keyframe_reason(idx) or 'no frames'}"
    errors: dict[int, str] = {}
    try:  # one bad frame costs that frame: the topic is unusable only when none of the probed frames decodes
        got = read_frames(mf, idx, [int(o) for o in idx.order[:DECODE_PROBE]],
                          on_error=lambda o, e: errors.setdefault(int(o), str(e)))
    except Exception as e:
        return f"unusable: its first frames do not decode ({str(e)[:160]})"
    if got:
        return None
    o, why = next(iter(errors.items()), (int(idx.order[0]), "not read"))
    return f"unusable: none of its first {min(DECODE_PROBE, len(idx))} frames decodes (message {o}: {why[:160]})"


def describe_video(path: str) -> dict[str, Any]:
    from bootstap.data.media import av_io
    from bootstap.data.media.video_scan import decode_summary

    return {"file": path, "type": "video", **av_io.probe(path), **decode_summary(path)}


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3f}"
    return str(v)


def _table(rows: list[dict[str, Any]], cols: list[tuple[str, str]]) -> str:
    cells = [[title for _, title in cols]] + [[_fmt(r.get(k)) for k, _ in cols] for r in rows]
    widths = [max(len(c[i]) for c in cells) for i in range(len(cols))]
    return "\n".join("  ".join(c[i].ljust(widths[i]) for i in range(len(cols))).rstrip() for c in cells)


def _frames_cell(d: dict[str, Any]) -> str:
    claimed = d.get("claimed_frames")
    return f"{d['frames']} (claims {claimed})" if claimed is not None and claimed != d["frames"] else str(d["frames"])


def render(d: dict[str, Any]) -> str:
    if d["type"] == "video":
        return f"{d['file']}: video ({d.get('format') or '-'})\n" + _table([{**d, "frames": _frames_cell(d)}], [("codec", "codec"), ("width", "width"), ("height", "height"), ("fps", "fps"),
                            ("frames", "frames"), ("duration_s", "duration [s]"), ("pix_fmt", "pix_fmt")]) + (
            f"\n{'damaged: ' if d.get('decoded') else ''}{d['decode_note']}" if d.get("decode_note") else "") + (
            f"\nframes: counted by decoding every one (inspect decodes files up to {INSPECT_DECODE_MB} MB)"
            if d.get("decoded") else "")
    hdr = d["header"]
    if d["type"] == "bag":
        what = f"{hdr['format']} ({hdr['storage']} storage, {hdr['messages']} messages)"
    else:
        what = "MCAP" + (f" ({hdr['error']})" if "error" in hdr else f" (profile {hdr['profile'] or '-'}, {hdr['library']})")
    lines = [f"{d['file']}: {what}, read {d['read_mode']}"]
    if d["damage"]:
        lines.append(f"damaged: {d['damage']}; showing the messages before the damage")
    for r in d["camera_topics"]:
        r["size"] = f"{r['width']}x{r['height']}" if r.get("width") else None
    if d["camera_topics"]:
        lines.append(_table(d["camera_topics"], [
            ("topic", "topic"), ("schema", "schema"), ("message_encoding", "enc"), ("encoding", "format"),
            ("messages", "msgs"), ("size", "size"), ("fps", "fps"), ("duration_s", "span [s]"),
            ("start_s", "start [s]"), ("clock", "clock")]))
    else:
        lines.append("no usable camera topics")
    from bootstap.data.robot.frame_sizes import describe

    for r in d["camera_topics"]:
        if r.get("size_changes"):
            lines.append(f"{r['topic']}: {describe(r['size_changes'])} (clips are cut at the change)")
    for u in d["unusable_topics"]:
        lines.append(f"skipped {u['topic']}: {u['reason']}")
    if d["other_topics"]:
        lines.append(f"{d['other_topics']} other (non-camera) topics")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bootstap inspect", description=__doc__.split("\n\n")[0])
    p.add_argument("file")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    args = p.parse_args(argv)
    path = args.file
    is_bag = sniff(path) == "bag"
    try:
        exists = remote.exists(path) if remote.is_url(path) else Path(path).exists()
    except remote.RemoteError as e:
        print(f"bootstap inspect: error: {e}", file=sys.stderr)
        return 2
    local = not remote.is_url(path)
    problem = ("no such file" if not exists else None if is_bag or not local else
               "is a folder (inspect takes one file)" if Path(path).is_dir() else
               "empty file (0 bytes)" if Path(path).stat().st_size == 0 else
               "a tar shard (inspect reads MCAP logs, bags and videos; the shard's clips are listed in its ingest manifest)"
               if sniff(path) == "shards" else None)
    if problem:
        print(f"bootstap inspect: error: {path}: {problem}", file=sys.stderr)
        return 2
    try:
        if is_bag:
            d = describe_recording(path, "bag")
        else:
            with remote.open_read(path) as f:
                magic = f.read(8)
            is_mcap = magic == MCAP_MAGIC or Path(path).suffix.lower() == ".mcap"
            d = describe_recording(path) if is_mcap else describe_video(path)
    except Exception as e:
        from bootstap.data.media.av_io import describe_error

        why = describe_error(e)
        print(f"bootstap inspect: error: {path}: cannot read ({why})", file=sys.stderr)
        return 2
    print(json.dumps(d, indent=1) if args.json else render(d))
    return 0
