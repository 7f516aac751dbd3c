"""The clips `bootstap label` shows: cut from one input on ingest's grid, spread over the input.

Inputs: a video file, an image folder (natural order, 30 fps, as ingest reads it), or one camera topic
of an MCAP log or ROS bag (`McapTopic`: without a topic, the log's only camera topic; a topic whose size
changes is read up to the first change). The grid is ingest's: consecutive, non-overlapping clips of
``clip_len`` frames from the start (`sampling.clip_starts`); ``count`` of them are taken evenly spread
over it, first and last included. A clip with a frame that does not decode is replaced by the next clip
of the grid (ingest drops such a clip). Frame t of a clip is source frame ``start + t`` (no resampling),
resized to a `FrameSize`. Only the chosen clips are decoded (video files seek to them).
"""

from __future__ import annotations

import dataclasses
import os
import re
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np

from bootstap.data.core.sampling import clip_starts, estimate_fps, resize_max_side
from bootstap.data.core.types import ClipSampling

DEFAULT_LONG_SIDE = 512  # default: source size, the longer side capped here (area downscale, never upscaled)
KINDS = ("video", "frames", "mcap", "bag")


@dataclasses.dataclass(frozen=True)
class FrameSize:
    """The size frames are labeled and written at: the longer side capped (``long_side``), or exactly W x H."""

    long_side: int | None = DEFAULT_LONG_SIDE
    exact: tuple[int, int] | None = None  # (W, H)

    @classmethod
    def parse(cls, text: str) -> "FrameSize":
        """'512' (cap the longer side), '640x360' (exactly W x H) or 'source' (as recorded)."""
        t = text.strip().lower()
        if t == "source":
            return cls(long_side=None)
        m = re.fullmatch(r"(\d+)x(\d+)", t)
        if m:
            w, h = int(m.group(1)), int(m.group(2))
            if min(w, h) < 16:
                raise ValueError(f"--size {text}: each side must be >= 16 px")
            return cls(long_side=None, exact=(w, h))
        if not t.isdigit() or int(t) < 16:
            raise ValueError(f"--size {text}: expected N (cap the longer side at N >= 16 px), WxH or 'source'")
        return cls(long_side=int(t))

    def __str__(self) -> str:
        if self.exact:
            return f"{self.exact[0]}x{self.exact[1]}"
        return "source" if self.long_side is None else str(self.long_side)

    def apply(self, frame: np.ndarray) -> np.ndarray:
        if self.exact is None:
            return resize_max_side(frame, self.long_side)
        w, h = self.exact
        if frame.shape[:2] == (h, w):
            return frame
        shrink = w <= frame.shape[1] and h <= frame.shape[0]
        return cv2.resize(frame, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


@dataclasses.dataclass
class LabelClip:
    name: str
    frames: np.ndarray  # uint8 [T, H, W, 3] at the label size
    start: int  # source frame index of frame 0 (video: decode order; MCAP: the topic's time order)
    times_s: np.ndarray  # float64 [T], the source's timestamps (seconds)
    log_time_ns: np.ndarray | None = None  # int64 [T], MCAP / bag log time

    @property
    def size_hw(self) -> tuple[int, int]:
        return int(self.frames.shape[1]), int(self.frames.shape[2])

    def describe(self) -> dict[str, Any]:
        """Provenance of one clip (JSON)."""
        out = {"name": self.name, "source_frames": [self.start, self.start + len(self.frames)],
               "time_s": [float(self.times_s[0]), float(self.times_s[-1])], "frames": len(self.frames)}
        if self.log_time_ns is not None:
            out["log_time_ns"] = [int(self.log_time_ns[0]), int(self.log_time_ns[-1])]
        return out


@dataclasses.dataclass
class SourceInfo:
    path: str  # absolute
    kind: str  # video | frames | mcap | bag
    topic: str | None
    frames: int  # frames of the stream (MCAP: up to the first size change)
    size_wh: tuple[int, int]  # as recorded
    fps: float | None
    notes: list[str]

    def describe(self) -> dict[str, Any]:
        return {"input": self.path, "kind": self.kind, "topic": self.topic, "source_frames": self.frames,
                "source_size_wh": list(self.size_wh), "fps": None if self.fps is None else round(self.fps, 3)}


def classify_input(path: str) -> str:
    """The kind of INPUT (one video, image folder, MCAP log or bag); ValueError naming it otherwise."""
    from bootstap.data.core.inputs import InputError, classify_one

    try:
        found = classify_one(path, kinds=KINDS, what="input")
    except InputError as e:
        raise ValueError(f"{path} {e.reason}") from None
    if len(found) != 1:
        raise ValueError(f"{path} holds {len(found)} inputs ({', '.join(sorted({i.kind for i in found}))}); "
                         "give one video, image folder, MCAP log or ROS bag")
    return found[0].kind


def spread(n_grid: int, count: int) -> list[int]:
    """``count`` grid positions evenly over ``n_grid`` (first and last included), fewer when the grid is short."""
    if n_grid <= count:
        return list(range(n_grid))
    return sorted({int(round(v)) for v in np.linspace(0, n_grid - 1, count)})


def _pick(starts: list[int], count: int, read: Callable[[int], Any]) -> tuple[list[Any], list[str]]:
    """Read the spread clips; a clip that fails is replaced by the next grid clip before the next choice."""
    chosen = spread(len(starts), count)
    got, errors = [], []
    for i, g in enumerate(chosen):
        stop = chosen[i + 1] if i + 1 < len(chosen) else len(starts)
        for h in range(g, stop):
            try:
                got.append(read(starts[h]))
                break
            except ValueError as e:
                errors.append(f"frame {starts[h]}: {e}")
    return got, errors


def read_clips(path: str, topic: str | None, clip_len: int, count: int,
               size: FrameSize) -> tuple[list[LabelClip], SourceInfo]:
    """The clips to label and what the input is; a ValueError (one line naming the file) when there are none."""
    kind = classify_input(path)
    if topic is not None and kind not in ("mcap", "bag"):
        raise ValueError(f"--topic is for MCAP logs and ROS bags; {path} is a {'video' if kind == 'video' else 'folder of images'}")
    sampling = ClipSampling(length=clip_len, random_start=False)
    reader = _read_log if kind in ("mcap", "bag") else _read_video
    return reader(path, kind, topic, sampling, count, size)


def _finish(path: str, clips: list, errors: list[str], n_grid: int, count: int, notes: list[str]) -> None:
    if not clips:
        raise ValueError(f"{path}: no clip decodes ({errors[0]})" if errors else f"{path}: no clip to label")
    if errors:
        notes.append(f"{len(errors)} clip(s) did not decode and were replaced by the next ones (first: {errors[0]})")
    if len(clips) < count:
        notes.append(f"{len(clips)} clip(s), not {count}: the input holds {n_grid} clip(s) of this length")


def _read_video(path: str, kind: str, topic: None, sampling: ClipSampling, count: int,
                size: FrameSize) -> tuple[list[LabelClip], SourceInfo]:
    from bootstap.data.media.video_streams import StreamError, decode_frames, probe

    try:
        info = probe(path)
    except StreamError as e:
        raise ValueError(f"{path}: {e}") from None
    ts = info.timestamps
    starts = clip_starts(ts, sampling)
    if not starts:
        raise ValueError(f"{path}: too short: {len(ts)} frames for a {sampling.length}-frame clip (--clip-len)")
    stem = _slug(Path(path).stem)
    shape: list[tuple[int, int]] = []

    def read(s: int) -> LabelClip:
        idx = list(range(s, s + sampling.length))
        try:
            got = decode_frames(info, idx)
        except StreamError as e:
            raise ValueError(str(e)) from None
        shape.append(got[s].shape[:2])
        frames = np.stack([size.apply(got[i]) for i in idx])
        return LabelClip(f"{stem}-{s:06d}", frames, s, ts[s:s + sampling.length].copy())

    clips, errors = _pick(starts, count, read)
    notes: list[str] = []
    _finish(path, clips, errors, len(starts), count, notes)
    h, w = shape[0]
    src = SourceInfo(os.path.abspath(path), kind, None, len(ts), (int(w), int(h)), estimate_fps(ts), notes)
    return clips, src


def _read_log(path: str, kind: str, topic: str | None, sampling: ClipSampling, count: int,
              size: FrameSize) -> tuple[list[LabelClip], SourceInfo]:
    from bootstap.data.robot.mcap_reader import read_frames
    from bootstap.data.robot.mcap_topic import McapTopic

    cam = McapTopic(path, topic)  # ValueErrors name the file and the topic
    try:
        idx = cam.index
        ts = idx.timestamps[:cam.end]
        starts = clip_starts(ts, sampling)
        if not starts:
            raise ValueError(f"{path}: topic {cam.topic}: too short: {len(ts)} frames for a {sampling.length}-frame "
                             "clip (--clip-len)")
        stem = f"{_slug(Path(path).stem)}-{_slug(cam.topic)}"

        def read(s: int) -> LabelClip:
            order = idx.order[s:s + sampling.length]
            bad: dict[int, str] = {}
            # McapTopic has no public call for chosen frames; its open recording is the one to read them from
            got = read_frames(cam._mf, idx, order, on_error=lambda o, e: bad.setdefault(int(o), str(e)))
            missing = [int(o) for o in order if int(o) not in got]
            if missing:
                raise ValueError(f"message {missing[0]} does not decode ({bad.get(missing[0], 'not read')})")
            frames = [got[int(o)] for o in order]
            if len({f.shape for f in frames}) != 1:
                raise ValueError("the frame size changes inside the clip")
            return LabelClip(f"{stem}-{s:06d}", np.stack([size.apply(f) for f in frames]), s,
                             ts[s:s + sampling.length].copy(), np.asarray(idx.log_ns[order], np.int64))

        clips, errors = _pick(starts, count, read)
        notes = [f"damaged recording ({cam.damage}): read up to the damage"] if cam.damage else []
        _finish(f"{path}: topic {cam.topic}", clips, errors, len(starts), count, notes)
        src = SourceInfo(os.path.abspath(path), kind, cam.topic, len(ts), (int(cam.width), int(cam.height)),
                         cam.fps, notes)
    finally:
        cam.close()
    return clips, src


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_-]+", "_", s).strip("_") or "x"
