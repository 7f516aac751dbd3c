"""One input of `bootstap ingest` -> tar shards of fixed-length clips (`ingest_one`, run in a worker process).

MCAP logs and ROS bags: every camera topic, read in batches of frames; videos and image folders: the first
video stream, decoded frame by frame. Either way a frame that does not decode costs that frame: clips are cut
from the runs of good consecutive frames (`video_scan.RunCutter`) and the dropped frames are listed. Each clip is encoded as an H.264 mp4 with a JSON record (source, topic, start time,
fps, size, frame count, per-frame timestamps) by `shards.ShardWriter`. The result dict is what the manifest
records for the input (`manifest.build_manifest`). A shard that cannot be written (`model.files.WriteFailed`:
a full disk, a file-size limit) is no fault of the input: `ingest_one` removes the input's shards and raises it.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
from pathlib import Path
from typing import Any

import numpy as np

from bootstap.data.media import av_io

from bootstap.data.core import remote
from bootstap.data.robot.mcap_video import leading_loss, no_keyframe_reason
from bootstap.data.core.sampling import clip_starts, cut_clip, estimate_fps
from bootstap.data.store.shards import ShardWriter
from bootstap.data.core.types import Clip, ClipSampling
from model.files import WriteFailed

log = logging.getLogger(__name__)

BATCH_FRAMES = 256  # frames read at once from an MCAP stream (their clips are cut as they come)


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "_", s).strip("_") or "x"


def shard_prefix(path: str) -> str:
    p = remote.abspath(path)
    return f"{_slug(Path(p).stem)[:40]}-{hashlib.sha1(p.encode()).hexdigest()[:8]}"


def _sampling(s: dict[str, Any]) -> ClipSampling:
    return ClipSampling(length=s["clip_len"], fps=s["fps"], max_side=s["max_side"], random_start=False)


def _emit(writer: ShardWriter, key: str, clip: Clip, meta: dict[str, Any], fps: float | None) -> float:
    """Encode one clip into the shard; returns its duration in seconds."""
    fps = fps or round(estimate_fps(clip.timestamps) or 30.0, 3)  # the estimate carries float noise
    t, h, w = clip.frames.shape[:3]
    mp4 = av_io.encode_mp4(clip.frames, fps)
    meta = {**meta, "start": clip.start, "fps": fps, "width": w - w % 2, "height": h - h % 2, "frames": t,
            "timestamps": [float(x) for x in clip.timestamps]}
    writer.add(key, {"mp4": mp4, "json": json.dumps(meta, sort_keys=True).encode()})
    return t / fps


def _ingest_mcap(path: str, s: dict[str, Any], writer: ShardWriter, res: dict[str, Any]) -> None:
    from bootstap.data.robot.frame_sizes import describe, segments, size_changes
    from bootstap.data.robot.mcap_reader import build_indexes, discover, read_frames
    from bootstap.data.robot.recording import open_recording
    from bootstap.data.media.video_scan import RunCutter

    sampling = _sampling(s)
    with open_recording(path, res["kind"]) as mf:  # an MCAP file or a ROS bag (a bag folder being recorded too)
        streams, skipped, built = discover(mf, s["topics"])
        res["skipped"] += [{"item": f"{path}:{t}", "reason": r} for t, r in skipped]
        if not streams:
            raise ValueError("no usable camera stream" + (f" ({skipped[0][1]})" if skipped else ""))
        todo = [st.topic for st in streams if st.topic not in built]
        indexes = {**built, **(build_indexes(mf, todo) if todo else {})}
        if mf.damage:
            res["damage"] = mf.damage
        for st in streams:
            idx = indexes.get(st.topic)
            segs = segments(idx) if idx is not None else []  # one size each: a size change cuts the topic
            changes = size_changes(idx)
            has_clip = any(clip_starts(idx.timestamps[a:b], sampling) for a, b in segs)
            if changes:  # said once; no clip spans a change (frame_sizes.py: cut, not resize)
                res["skipped"].append({"item": st.name, "reason": f"{describe(changes)}: clips are cut at the change"})
            if not has_clip:
                res["skipped"].append({"item": st.name, "reason": no_keyframe_reason(idx) or f"too short for a "
                                       f"{sampling.length}-frame clip ({len(idx) if idx else 0} frames)"})
            lead = leading_loss(idx)
            if lead:  # a recording that starts inside a group of pictures: said, and counted below
                res["skipped"].append({"item": st.name, "reason": lead})
            bad: dict[int, str] = {}  # message ordinal -> why it did not decode (one bad frame costs that frame)
            made = {"n": 0, "dur": 0.0}

            def emit(sel: Any, frames: dict[int, np.ndarray], ts: np.ndarray, st=st, idx=idx, made=made) -> None:
                try:
                    clip = cut_clip(frames, ts, sampling, start_index=sel.start, source=st.name)
                    meta = {"source": path, "topic": st.topic, "schema": st.schema, "clock": idx.clock}
                    made["dur"] += _emit(writer, f"{_slug(st.topic)}_{made['n']:06d}", clip, meta, s["fps"])
                    made["n"] += 1
                except WriteFailed:
                    raise
                except Exception as e:  # e.g. the resolution changes inside the clip
                    res["skipped"].append({"item": f"{st.name}@{sel.timestamps[0]:.3f}s", "reason": av_io.describe_error(e, 200)})

            if has_clip:  # clips from the runs of good consecutive frames (`video_scan.RunCutter`, as for videos)
                cutters = [RunCutter(idx.timestamps[a:b], sampling, lambda sel, fr, ts=idx.timestamps[a:b]: emit(sel, fr, ts))
                           for a, b in segs]  # frame j of segment k is cutters[k]'s frame j - a
                seg_lo = np.array([a for a, _ in segs])
                for lo in range(0, len(idx), BATCH_FRAMES):
                    chunk = range(lo, min(lo + BATCH_FRAMES, len(idx)))
                    try:
                        frames = read_frames(mf, idx, idx.order[lo:chunk.stop],
                                             on_error=lambda o, e: bad.setdefault(int(o), av_io.describe_error(e, 120)))
                    except Exception as e:
                        res["skipped"].append({"item": f"{st.name}@{idx.timestamps[lo]:.3f}s",
                                               "reason": f"{type(e).__name__}: {e}"[:200]})
                        continue
                    for j in chunk:
                        if int(idx.order[j]) in frames:
                            k = int(np.searchsorted(seg_lo, j, side="right")) - 1
                            cutters[k].feed(j - segs[k][0], frames[int(idx.order[j])])
            n_clips, dur = made["n"], made["dur"]
            res["topics"][st.topic] = {"schema": st.schema, "encoding": st.encoding, "frames": len(idx) if idx else 0,
                                       "clips": n_clips, "duration_s": round(dur, 6), "clock": idx.clock if idx else None,
                                       "bad_frames": sorted(bad), **({"size_changes": changes} if changes else {})}
            if bad:
                first = min(bad)
                res["skipped"].append({"item": st.name, "reason": f"{len(bad)} undecodable frame(s) dropped "
                                       f"(messages {', '.join(map(str, sorted(bad)[:8]))}; message {first}: {bad[first]})"})
            res["clips"] += n_clips
            res["duration_s"] += dur
        if mf.damage:  # used up to the damage: said and counted as salvaged, not as skipped
            got = ", ".join(f"{t} {v['frames']}" for t, v in res["topics"].items())
            res["salvaged"] = {"item": path, "reason": f"damaged recording ({mf.damage}); frames before it: {got}"}


def _ingest_video(path: str, s: dict[str, Any], writer: ShardWriter, res: dict[str, Any]) -> None:
    """One video file or image folder: clips from its runs of good consecutive frames (`video_scan`); the
    frames that do not decode are dropped and listed, a truncated file is named as such."""
    from bootstap.data.media.video_scan import RunCutter

    sampling = _sampling(s)
    state = {"n": 0, "dur": 0.0}
    times: list[np.ndarray] = []

    def emit(sel: Any, frames: dict[int, np.ndarray]) -> None:
        try:
            clip = cut_clip(frames, times[0], sampling, start_index=sel.start, source=path)
            state["dur"] += _emit(writer, f"video_{state['n']:06d}", clip, {"source": path, "topic": None}, s["fps"])
            state["n"] += 1
        except WriteFailed:
            raise
        except Exception as e:  # e.g. the frame size changes inside the clip
            res["skipped"].append({"item": f"{path}@{sel.timestamps[0]:.3f}s", "reason": av_io.describe_error(e, 200)})

    def consumer(ts: np.ndarray) -> Any:
        times.append(ts)
        return RunCutter(ts, sampling, emit).feed

    sc = _decode_stream(path, sampling, consumer)
    n, dur = state["n"], state["dur"]
    note = sc.note()
    res["topics"]["video"] = {"frames": sc.num_frames, "clips": n, "duration_s": round(dur, 6),
                              "claimed_frames": sc.claimed, "dropped_frames": sc.dropped}
    if note:
        res["skipped"].append({"item": path, "reason": note})
    if n == 0:
        failed = [x["reason"] for x in res["skipped"] if x["item"].startswith(f"{path}@")]
        raise ValueError(f"no clip could be written (first: {failed[0]})" if failed else
                         f"no clip could be decoded ({note or f'{sc.num_frames} frames'})")
    res["clips"], res["duration_s"] = n, dur


def _decode_stream(path: str, sampling: ClipSampling, feed_for: Any) -> Any:
    """Decode every frame of a video or image folder once; ``feed_for(timestamps)`` returns the consumer of
    its good frames. Raises ValueError for a stream too short for one clip."""
    from bootstap.data.media import video_scan

    if not Path(path).is_dir() and remote.stat(path)[0] == 0:
        raise ValueError("empty file (0 bytes)")
    if Path(path).is_dir():
        from bootstap.data.media.video_streams import StreamError, read_image, probe

        info = probe(path)
        times = info.timestamps
    else:
        index = video_scan.packets(path)
        times = index.times
    if len(times) == 0:
        raise ValueError("no video frames")
    if not clip_starts(times, sampling):
        raise ValueError(f"too short: {len(times)} frames for a {sampling.length}-frame clip")
    feed = feed_for(times)
    if not Path(path).is_dir():
        return video_scan.scan(path, feed, index)
    good, errors = np.zeros(len(times), bool), []
    for i, f in enumerate(info.images):
        try:
            img = read_image(f)
        except StreamError as e:
            errors.append(str(e))
            continue
        good[i] = True
        feed(i, img)
    return video_scan.VideoScan(path, None, None, good, errors[:3])


def ingest_one(path: str, kind: str, out: str, settings: dict[str, Any]) -> dict[str, Any]:
    """One input -> its shards. The input's failures come back as status 'skipped'; a shard that cannot be
    written raises `WriteFailed` (after removing this input's shards)."""
    size, mtime_ns = remote.stat(path)
    res: dict[str, Any] = {"input": remote.abspath(path), "kind": kind, "size": size, "mtime_ns": mtime_ns,
                           "status": "done", "shards": [], "clips": 0, "duration_s": 0.0, "topics": {}, "skipped": []}
    prefix = shard_prefix(path)
    for old in remote.glob(remote.join(out, f"{prefix}-*.tar*")):  # leftovers of an interrupted earlier attempt
        remote.remove(old)
    writer = ShardWriter(out, prefix, settings["clips_per_shard"])
    try:
        (_ingest_mcap if kind in ("mcap", "bag") else _ingest_video)(path, settings, writer, res)
        res["shards"] = writer.finish()
    except WriteFailed:
        writer.abort()
        for sh in writer.written:
            remote.remove(remote.join(out, sh["name"]))
        raise
    except Exception as e:
        writer.abort()
        for sh in writer.written:
            remote.remove(remote.join(out, sh["name"]))
        res.update(status="skipped", reason=av_io.describe_error(e),
                   shards=[], clips=0, duration_s=0.0)
    res["duration_s"] = round(res["duration_s"], 6)
    return res
