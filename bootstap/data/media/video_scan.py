"""What of a video file really decodes: a per-packet decode that drops damaged frames and keeps the rest.

FFmpeg shows damage three ways, and a frame counts as good only when none applies to it:

* a packet whose decode raises (``InvalidDataError``): that frame never comes out;
* a frame flagged ``is_corrupt`` (error concealment was used), or a frame that never comes out at all;
* frames predicted from damaged data: after an error or a corrupt frame, every frame until the next
  keyframe that decodes clean is dropped, flagged or not. (On an H.264 mp4 with 2000 bytes
  overwritten in its mdat, the two frames after the damaged keyframe's GOP lost their references,
  came out unflagged and differed from the intact file by up to 255 grey levels.)

The frame index is the position of the packet pts among the stream's sorted unique packet pts
(the index of `video.StreamInfo`); packets without pts are indexed by output order. A truncated
file demuxes fewer packets than its header claims: `VideoScan.note` says so ("claims 64 frames,
25 decode") instead of letting it pass as a short video.

`run_starts` cuts consecutive clips from runs of good consecutive frames only.
"""

from __future__ import annotations

import dataclasses
import os
from typing import Callable, Iterator

import av
import numpy as np

from bootstap.data.core import remote
from bootstap.data.media.av_io import open_input, to_rgb, video_stream
from bootstap.data.core.sampling import select_indices
from bootstap.data.core.types import ClipSampling


def fmt_ranges(indices, limit: int = 4) -> str:
    """'3, 30-39, 60-63' for sorted indices (the first ``limit`` runs, then '...')."""
    idx = sorted(int(i) for i in indices)
    runs: list[list[int]] = []
    for i in idx:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    text = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs[:limit])
    return text + (", ..." if len(runs) > limit else "")


@dataclasses.dataclass
class VideoScan:
    """The outcome of decoding every frame of a file's first video stream."""

    path: str
    claimed: int | None  # frame count the container header states (None: it does not say)
    pts: np.ndarray | None  # int64 [N] sorted unique packet pts (None: packets carry no pts)
    good: np.ndarray  # bool [N] per frame index
    errors: list[str] = dataclasses.field(default_factory=list)  # the first few decode errors
    stopped: str | None = None  # demuxing stopped at damaged data

    @property
    def num_frames(self) -> int:
        """Frames the packets promise (the index range)."""
        return len(self.good)

    @property
    def decoded(self) -> int:
        return int(self.good.sum())

    @property
    def dropped(self) -> list[int]:
        return np.flatnonzero(~self.good).tolist()

    @property
    def truncated(self) -> bool:
        return self.stopped is not None or (self.claimed is not None and self.claimed > self.num_frames)

    def note(self) -> str | None:
        """One clause on what is wrong (None when every claimed frame decodes clean)."""
        parts = []
        if self.truncated:
            claimed = self.claimed if self.claimed is not None else self.num_frames
            parts.append(f"truncated: the container claims {claimed} frames, {self.decoded} decode")
        if self.dropped:
            why = f"; first error: {self.errors[0]}" if self.errors else ""
            parts.append(f"{len(self.dropped)} of {self.num_frames} frames undecodable, dropped "
                         f"(frames {fmt_ranges(self.dropped)}{why})")
        return "; ".join(parts) or None


@dataclasses.dataclass
class Packets:
    """What a demux-only pass learns: the frame index of a stream before anything is decoded."""

    claimed: int | None  # the container header's frame count, less the packets an edit list cuts (never shown)
    pts: np.ndarray | None  # int64 [N] sorted unique packet pts; None when packets carry none
    times: np.ndarray  # float64 [N] seconds per frame index (from pts, else from the frame rate)
    stopped: str | None  # demuxing stopped at damaged data


def packets(path: str | os.PathLike) -> Packets:
    """Demux the first video stream (no decoding); raises ValueError without a video stream."""
    with open_input(path) as c:
        s = video_stream(c)
        claimed = int(s.frames) or None
        tb, rate = s.time_base, float(s.average_rate or s.guessed_rate or 30)
        pts, no_pts, stopped, count, cut = [], False, None, 0, 0
        try:
            for pkt in c.demux(s):
                if pkt.size and getattr(pkt, "is_discard", False):
                    cut += 1
                if pkt.size == 0 or getattr(pkt, "is_discard", False):
                    continue
                count += 1
                if pkt.pts is None:
                    no_pts = True
                else:
                    pts.append(int(pkt.pts))
        except Exception as e:  # a damaged container: keep the packets before the damage
            stopped = f"{type(e).__name__}: {e}"[:160]
    claimed = claimed - cut if claimed is not None else None
    if no_pts or tb is None:
        return Packets(claimed, None, np.arange(count, dtype=np.float64) / rate, stopped)
    uniq = np.unique(np.asarray(pts, np.int64))
    return Packets(claimed, uniq, uniq.astype(np.float64) * (tb.numerator / tb.denominator), stopped)


def scan(path: str | os.PathLike, on_frame: Callable[[int, np.ndarray], None] | None = None,
         index: Packets | None = None) -> VideoScan:
    """Decode every frame of ``path`` packet by packet; ``on_frame(index, rgb)`` gets each good frame,
    in increasing index order. Raises only when the file cannot be opened at all."""
    result: list[VideoScan] = []
    for j, fr in good_frames(path, index, result):
        if on_frame is not None:
            on_frame(j, to_rgb(fr))
    return result[0]


def good_frames(path: str | os.PathLike, index: Packets | None = None,
                result: list | None = None) -> Iterator[tuple[int, av.VideoFrame]]:
    """(frame index, frame) of every good frame, in increasing index order; when the generator is run to
    its end, the `VideoScan` is appended to ``result``."""
    path = os.fspath(path)
    index = index or packets(path)
    pts, stopped, n = index.pts, index.stopped, len(index.times)
    good = np.zeros(n, bool)
    errors: list[str] = []
    tainted, seen, count = False, -1, 0

    def place(fr: av.VideoFrame) -> int | None:
        """The frame's index when it is good (the taint rule of the module doc), else None."""
        nonlocal tainted, seen, count
        if pts is not None:
            j = -1 if fr.pts is None else int(np.searchsorted(pts, fr.pts))
            if not 0 <= j < n or pts[j] != fr.pts:
                return None
        else:
            j = count
            if j >= n:
                return None
        count += 1
        if fr.is_corrupt:
            tainted = True
        elif fr.key_frame:
            tainted = False
        if tainted or j <= seen:  # damaged, or out of order (a frame never goes back)
            return None
        seen = j
        good[j] = True
        return j

    with open_input(path) as c:
        s = c.streams.video[0]
        try:
            for pkt in c.demux(s):
                if getattr(pkt, "is_discard", False):
                    continue
                try:
                    frames = pkt.decode()
                except av.error.FFmpegError as e:
                    tainted = True
                    if len(errors) < 3:
                        errors.append(f"packet pts {pkt.pts}: {e.strerror}")
                    continue
                for fr in frames:
                    j = place(fr)
                    if j is not None:
                        yield j, fr
        except av.error.FFmpegError as e:
            stopped = stopped or f"{type(e).__name__}: {e}"[:160]
    if result is not None:
        result.append(VideoScan(path, index.claimed, pts, good, errors, stopped))


def run_starts(timestamps: np.ndarray, good: np.ndarray, sampling: ClipSampling) -> list[int]:
    """Starts of consecutive non-overlapping clips made of good frames only: from the first good frame
    of each run, clip after clip (`sampling.clip_starts`' spacing); a clip that would hold a bad frame
    is not cut, and the next one starts at the first good frame after that bad frame."""
    ts = np.asarray(timestamps, np.float64)
    good = np.asarray(good, bool)
    out: list[int] = []
    i = _next_good(good, 0)
    while i is not None:
        sel = select_indices(ts, sampling, start_index=i)
        if sel is None:
            break
        hi = int(sel.indices.max())
        if not sel.valid.all():  # the stream ends inside this clip: padded only when no full clip fits (`clip_starts`)
            if sampling.pad_short and not out and good[i:hi + 1].all():
                out.append(i)
            break
        bad = np.flatnonzero(~good[i:hi + 1])
        if len(bad):
            i = _next_good(good, i + int(bad[0]) + 1)
            continue
        out.append(i)
        if sampling.fps is None:
            nxt = i + sampling.length * sampling.stride
        else:
            nxt = max(int(np.searchsorted(ts, ts[i] + sampling.length / sampling.fps - 1e-9, side="left")), i + 1)
        i = _next_good(good, nxt)
    return out


# `inspect` decodes files up to this size in full: H.264 decoded at 3.4 MB/s here (the five shared videos, 368x480 to
# 1296x720, on the shared 2-core CPU at load 2.7), so the largest file decoded costs about 40 s
INSPECT_DECODE_BYTES = 128 << 20


def decode_summary(path: str | os.PathLike, max_bytes: int = INSPECT_DECODE_BYTES) -> dict:
    """For `inspect`: how many frames really decode. Files over ``max_bytes`` are not decoded (cost); the
    result then says so and the frame count stays the container's claim."""
    size = remote.stat(path)[0]
    if size > max_bytes:
        return {"decoded": False, "damage": None, "decode_note": f"frames as the container claims: not decoded (the file is "
                                                  f"{size / 2**20:.0f} MB, over the {max_bytes >> 20} MB inspect decodes)"}
    sc = scan(path)
    return {"decoded": True, "frames": sc.decoded, "claimed_frames": sc.claimed, "dropped_frames": len(sc.dropped),
            "decode_note": sc.note(), "damage": sc.note()}  # damage: as for MCAP logs (None when intact)


class RunCutter:
    """`run_starts`, online: feed the good frames in increasing index order (a gap means bad frames);
    ``emit(selection, {index: frame})`` gets each whole clip as soon as its last frame has arrived."""

    def __init__(self, timestamps: np.ndarray, sampling: ClipSampling, emit: Callable) -> None:
        self.ts, self.sampling, self.emit = np.asarray(timestamps, np.float64), sampling, emit
        self.start: int | None = None  # the next clip's first frame (None: the next good frame)
        self.sel = None
        self.frames: dict[int, np.ndarray] = {}
        self.last = -1
        self.done = False

    def _begin(self, i: int) -> None:
        self.start, self.sel = i, select_indices(self.ts, self.sampling, start_index=i)
        if self.sel is None or not self.sel.valid.all():
            self.done = True  # too little stream left for another clip
        self.frames = {k: f for k, f in self.frames.items() if k >= i}

    def feed(self, j: int, frame: np.ndarray) -> None:
        if self.done:
            return
        if j > self.last + 1 and self.start is not None and self.start <= j - 1 and self.last + 1 <= int(self.sel.indices.max()):
            self.start, self.frames = None, {}  # a bad frame inside the pending clip
        self.last = j
        if self.start is None:
            self._begin(j)
        self.frames[j] = frame
        while not self.done and j >= int(self.sel.indices.max()):
            self.emit(self.sel, self.frames)
            s = self.start
            if self.sampling.fps is None:
                nxt = s + self.sampling.length * self.sampling.stride
            else:
                nxt = max(int(np.searchsorted(self.ts, self.ts[s] + self.sampling.length / self.sampling.fps - 1e-9)), s + 1)
            if nxt >= len(self.ts):
                self.done = True
            else:
                self._begin(nxt)


def _next_good(good: np.ndarray, i: int) -> int | None:
    if i >= len(good):
        return None
    k = np.flatnonzero(good[i:])
    return i + int(k[0]) if len(k) else None


__all__ = ["Packets", "RunCutter", "VideoScan", "decode_summary", "fmt_ranges", "good_frames", "packets", "run_starts",
           "scan"]

