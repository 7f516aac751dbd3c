"""The tracker's proposal for a point, from its keyframes: forward and backward runs blended in time.

From every keyframe the tracker runs forward (the frames from it to the end, query at their first frame)
and backward (the frames from it down to frame 0, time-reversed: the model is causal). A frame before the
first keyframe takes the backward run of the first, a frame after the last the forward run of the last;
between two keyframes a and b, frame t takes ``(1 - w) * forward_a + w * backward_b`` with
``w = (t - a) / (b - a)``, for positions and visibility probabilities alike (visible: p > 0.5). So a
correction re-tracks its neighbourhood from the corrected position instead of interpolating to it. Runs
are cached per (clip, frame, position): moving one keyframe costs its two runs.
"""

from __future__ import annotations

import collections
import threading
from typing import Any, Sequence

import numpy as np

from bootstap.label.points import Point

CACHE_RUNS = 1024


class Proposer:
    def __init__(self, tracker: Any, clips: Sequence[np.ndarray]) -> None:
        self.tracker = tracker
        self.clips = clips  # uint8 [T, H, W, 3] per clip
        self._runs: collections.OrderedDict[tuple, tuple[np.ndarray, np.ndarray]] = collections.OrderedDict()
        self._lock = threading.Lock()  # one model call at a time
        self.calls = 0

    def _run(self, clip: int, t: int, x: float, y: float, forward: bool) -> tuple[np.ndarray, np.ndarray]:
        """(positions [T, 2], visible prob [T]); valid from t on (forward) or up to t (backward)."""
        key = (clip, t, float(x), float(y), forward)
        with self._lock:
            if key in self._runs:
                self._runs.move_to_end(key)
                return self._runs[key]
            video = self.clips[clip]
            part = video[t:] if forward else np.ascontiguousarray(video[:t + 1][::-1])
            res = self.tracker.track(part, np.array([[0.0, x, y]], np.float32), online=False)
            self.calls += 1
            pos = np.zeros((len(video), 2), np.float32)
            prob = np.zeros(len(video), np.float32)
            if forward:
                pos[t:], prob[t:] = res.tracks[0], res.visible_prob[0]
            else:
                pos[:t + 1], prob[:t + 1] = res.tracks[0][::-1], res.visible_prob[0][::-1]
            self._runs[key] = (pos, prob)
            while len(self._runs) > CACHE_RUNS:
                self._runs.popitem(last=False)
            return pos, prob

    def fill(self, clip: int, point: Point, lo: int = 0, hi: int | None = None) -> None:
        """Re-propose ``point.track`` and ``point.tracked_visible`` over frames [lo, hi] from its keyframes."""
        hi = point.frames - 1 if hi is None else hi
        keys = sorted(point.keyframes)
        for a, b in zip([None, *keys], [*keys, None]):  # the stretch before the first keyframe, between, after the last
            s0, s1 = (0 if a is None else a), (point.frames - 1 if b is None else b)
            if s1 < lo or s0 > hi:
                continue
            span = np.arange(max(s0, lo), min(s1, hi) + 1)
            if a is None:
                pos, prob = self._run(clip, b, *point.keyframes[b], forward=False)
                p, v = pos[span], prob[span]
            elif b is None:
                pos, prob = self._run(clip, a, *point.keyframes[a], forward=True)
                p, v = pos[span], prob[span]
            else:
                fp, fv = self._run(clip, a, *point.keyframes[a], forward=True)
                bp, bv = self._run(clip, b, *point.keyframes[b], forward=False)
                w = ((span - a) / max(b - a, 1)).astype(np.float32)
                p = (1 - w)[:, None] * fp[span] + w[:, None] * bp[span]
                v = (1 - w) * fv[span] + w * bv[span]
            point.track[span] = p
            point.tracked_visible[span] = v > 0.5
        for t, xy in point.keyframes.items():  # a keyframe is where the person put it
            if lo <= t <= hi:
                point.track[t] = xy
