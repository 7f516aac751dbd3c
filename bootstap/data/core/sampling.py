"""Cutting fixed-length clips out of a longer frame stream (shared by every real-video source).

A stream is a sequence of frames plus one timestamp (seconds, float) per frame, sorted by
time. `ClipSampling` (types.py) says how to cut it:

* ``fps is None``: take ``length`` frames spaced by ``stride``:
  ``indices = start + stride * arange(length)``. Clip timestamps are the source timestamps.
* ``fps`` set: resample from the timestamps by nearest-frame selection on the grid
  ``t0 + k / fps`` (t0 = the start frame's time). Frames repeat when fps is above the
  source rate and are dropped when it is below. Clip timestamps are the grid times.
* A stream too short for a full clip is skipped (``None``), or, with ``pad_short``, padded
  by repeating its last frame; padded frames have ``valid == False``.
* ``random_start``: the start frame is drawn uniformly (with ``rng``) among the starts that
  give a full clip; otherwise the caller passes ``start_index``, typically from
  `clip_starts` (consecutive, non-overlapping clips).
* ``max_side``: the longer image side is capped with an area downscale (aspect kept).

Typical use by a source that can decode frames lazily::

    sel = select_indices(ts, sampling, rng)            # decide first, decode only what is needed
    if sel is not None:
        clip = cut_clip(lambda i: decode(i), ts, sampling, rng, start_index=sel.start, source=name)

or simply ``cut_clip(frames_array, ts, sampling, rng, source=name)``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Sequence, Union

import cv2
import numpy as np

from bootstap.data.core.types import Clip, ClipSampling

# A stream's frames: an array [N,H,W,3], a list, a dict {index: frame}, or a callable index -> frame.
Frames = Union[np.ndarray, Sequence[np.ndarray], Callable[[int], np.ndarray], Any]


@dataclasses.dataclass
class Selection:
    """Which source frames make up one clip."""

    indices: np.ndarray  # int64 [length], source frame index per clip frame (padded frames repeat the last)
    valid: np.ndarray  # bool [length], False for padding
    timestamps: np.ndarray  # float64 [length], seconds
    start: int  # source index of the first frame

    @property
    def padded(self) -> bool:
        return not bool(self.valid.all())


def median_dt(timestamps: np.ndarray) -> float:
    """Median frame spacing in seconds (robust to drops and bursts); 0 for < 2 frames."""
    ts = np.asarray(timestamps, dtype=np.float64)
    if len(ts) < 2:
        return 0.0
    d = np.diff(ts)
    d = d[d > 0]
    return float(np.median(d)) if len(d) else 0.0


def estimate_fps(timestamps: np.ndarray) -> float | None:
    """Frame rate from the median spacing, or None when it cannot be told."""
    dt = median_dt(timestamps)
    return 1.0 / dt if dt > 0 else None


def order_frames(timestamps: np.ndarray) -> np.ndarray:
    """Indices that sort frames by time, dropping later duplicates of an identical stamp."""
    ts = np.asarray(timestamps, dtype=np.float64)
    order = np.argsort(ts, kind="stable")
    if len(order) < 2:
        return order
    keep = np.ones(len(order), dtype=bool)
    keep[1:] = np.diff(ts[order]) > 0
    return order[keep]


def nearest_indices(timestamps: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Index of the frame nearest to each query time (ties go to the earlier frame)."""
    ts = np.asarray(timestamps, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    if len(ts) == 1:
        return np.zeros(len(times), dtype=np.int64)
    pos = np.clip(np.searchsorted(ts, times), 1, len(ts) - 1)
    left, right = ts[pos - 1], ts[pos]
    return np.where(times - left <= right - times, pos - 1, pos).astype(np.int64)


def _span(sampling: ClipSampling) -> float:
    """Seconds covered by a clip in fps mode (first to last grid point)."""
    assert sampling.fps is not None
    return (sampling.length - 1) / sampling.fps


def _tolerance(ts: np.ndarray) -> float:
    """How far past the last frame a grid point may fall and still use it (half a frame)."""
    return 0.5 * median_dt(ts)


def valid_starts(timestamps: np.ndarray, sampling: ClipSampling) -> np.ndarray:
    """Every start index that yields a full (unpadded) clip; empty when the stream is too short."""
    ts = np.asarray(timestamps, dtype=np.float64)
    n = len(ts)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    if sampling.fps is None:
        need = (sampling.length - 1) * sampling.stride + 1
        return np.arange(max(0, n - need + 1), dtype=np.int64)
    ok = ts + _span(sampling) <= ts[-1] + _tolerance(ts) + 1e-9
    if sampling.length == 1:
        ok[:] = True
    return np.flatnonzero(ok).astype(np.int64)


def clip_starts(timestamps: np.ndarray, sampling: ClipSampling) -> list[int]:
    """Start indices of consecutive, non-overlapping clips from the beginning of the stream.

    With ``pad_short`` and a stream too short for even one full clip, returns ``[0]`` (one
    padded clip); otherwise an incomplete tail is dropped.
    """
    ts = np.asarray(timestamps, dtype=np.float64)
    ok = valid_starts(ts, sampling)
    if len(ok) == 0:
        return [0] if (sampling.pad_short and len(ts) > 0) else []
    last = int(ok[-1])
    if sampling.fps is None:
        return list(range(0, last + 1, sampling.length * sampling.stride))
    starts, i = [], 0
    step = sampling.length / sampling.fps
    while i <= last:
        starts.append(i)
        nxt = int(np.searchsorted(ts, ts[i] + step - 1e-9, side="left"))
        i = max(nxt, i + 1)
    return starts


def select_indices(
    timestamps: np.ndarray,
    sampling: ClipSampling,
    rng: np.random.Generator | None = None,
    start_index: int | None = None,
) -> Selection | None:
    """Choose the source frames for one clip (no pixels touched); None when the stream is too short.

    ``start_index`` fixes the first frame; otherwise it is drawn with ``rng`` when
    ``sampling.random_start`` is set, else 0. A stream too short for a full clip returns None
    unless ``sampling.pad_short``.
    """
    ts = np.asarray(timestamps, dtype=np.float64)
    n, length = len(ts), sampling.length
    if n == 0:
        return None
    ok = valid_starts(ts, sampling)
    if start_index is None:
        if len(ok) == 0:
            start_index = 0
        elif sampling.random_start:
            if rng is None:
                raise ValueError("select_indices: random_start needs an rng")
            start_index = int(ok[int(rng.integers(0, len(ok)))])
        else:
            start_index = 0
    start = int(start_index)
    if not 0 <= start < n:
        raise IndexError(f"start_index {start} outside a stream of {n} frames")
    if sampling.fps is None:
        idx = start + sampling.stride * np.arange(length, dtype=np.int64)
        valid = idx < n
        dt = median_dt(ts) * sampling.stride
        real = ts[np.minimum(idx, n - 1)]
        last_real = real[valid][-1]
        extra = np.cumsum(~valid) * (dt if dt > 0 else 1.0)
        times = np.where(valid, real, last_real + extra)
    else:
        times = ts[start] + np.arange(length, dtype=np.float64) / sampling.fps
        valid = times <= ts[-1] + _tolerance(ts) + 1e-9
        idx = nearest_indices(ts, times)
    if not valid.all() and not sampling.pad_short:
        return None
    idx = np.where(valid, idx, idx[valid][-1] if valid.any() else n - 1)
    return Selection(indices=np.minimum(idx, n - 1), valid=valid, timestamps=times.astype(np.float64), start=start)


def resize_max_side(frame: np.ndarray, max_side: int | None) -> np.ndarray:
    """Downscale (area filter) so the longer side is at most ``max_side``; never upscales."""
    if max_side is None:
        return frame
    h, w = frame.shape[:2]
    if max(h, w) <= max_side:
        return frame
    s = max_side / max(h, w)
    nw, nh = max(1, round(w * s)), max(1, round(h * s))
    return cv2.resize(frame, (nw, nh), interpolation=cv2.INTER_AREA)


def _fetch(frames: Frames, i: int) -> np.ndarray:
    img = frames(i) if callable(frames) else frames[i]
    img = np.asarray(img)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"frame {i}: expected uint8 [H,W,3] RGB, got {img.dtype} {img.shape}")
    return img


def cut_clip(
    frames: Frames,
    timestamps: np.ndarray,
    sampling: ClipSampling,
    rng: np.random.Generator | None = None,
    start_index: int | None = None,
    source: str = "",
) -> Clip | None:
    """Cut one clip from a stream; None when the stream is too short and ``pad_short`` is off.

    ``frames`` is indexable by source frame index (array, list, dict) or a callable
    ``index -> uint8 [H,W,3] RGB``; only the selected indices are fetched, each once.
    ``timestamps`` are seconds, sorted ascending (see `order_frames`).
    """
    sel = select_indices(timestamps, sampling, rng, start_index)
    if sel is None:
        return None
    cache: dict[int, np.ndarray] = {}
    out = []
    for i in sel.indices.tolist():
        if i not in cache:
            cache[i] = resize_max_side(_fetch(frames, i), sampling.max_side)
        out.append(cache[i])
    shapes = {f.shape for f in out}
    if len(shapes) != 1:
        raise ValueError(f"{source}: frame sizes change within a clip: {sorted(shapes)}")
    return Clip(
        frames=np.stack(out),
        timestamps=sel.timestamps,
        source=source,
        start=float(sel.timestamps[0]),
        valid=None if not sel.padded else sel.valid.copy(),
    )


def hold_gaps(frames: dict[int, np.ndarray], n: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames 0..n-1 from the good ones (``{index: frame}``): an index with no good frame shows the last good
    frame before it (the first good one at the start), so frame t stays frame t of the input. Returns
    (frames [n, ...], held: bool [n], True where a frame was filled in). Raises ValueError when none is good."""
    if not frames:
        raise ValueError("no frame decodes")
    held = np.ones(n, bool)
    out, last = [], frames[min(frames)]
    for t in range(n):
        if t in frames:
            last, held[t] = frames[t], False
        out.append(last)
    return np.stack(out), held


def held_note(held: np.ndarray, why: dict[int, str]) -> str:
    """'2 undecodable frames (frame 3: why; frame 9: why); each shows the nearest earlier good frame ...'."""
    bad = np.flatnonzero(held).tolist()
    listed = "; ".join(f"frame {t}" + (f": {why[t]}" if t in why else "") for t in bad[:3])
    more = f"; and {len(bad) - 3} more" if len(bad) > 3 else ""
    return (f"{len(bad)} undecodable frame{'s' if len(bad) != 1 else ''} ({listed}{more}); each shows the last good "
            "frame before it (the first good one at the start) and its points are marked not visible")
