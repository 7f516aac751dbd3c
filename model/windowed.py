"""Long footage in windows of the training length: the network restarts every `window` frames, re-anchored.

A TAPNext trained on clips of 16-24 frames drifts past that length: its recurrent state has never carried a
point so long, and over 96 frames of camera motion the bundled model falls to about static's score
(docs/results.md §6). A windowed session never runs the network past `window` frames. Frames s .. s+W-1 go
through one online session; at its last frame the tracks are re-anchored: a fresh session starts there, each
track's query being its current point at that frame (frame s+W-1 is fed to the new session again, its output
discarded, so the new window starts from the same frame the old one ended on), and so on. A track whose query
frame lies after a window's first frame keeps its own query in that window.

Re-anchoring on the network's own points would carry its error forward window after window. With the
refinement (`Tracker(refine="zncc")`) the anchors are the refined points: one refinement chain runs over the
whole footage, its templates taken at each track's original query frame and never renewed, so each window starts
where the query's own patch is, not where the network drifted. Where the chain loses the match (score below
`RefineConfig.occlude_below`) the point is reported occluded rather than guessed; the chain keeps searching
around the network's point and the point is visible again once the match comes back.

Offline (`Tracker.track(online=False)`) runs this same session frame by frame, so online equals offline.
"""

from __future__ import annotations

import numpy as np

from model.online import OnlineSession, StepResult
from model.points import check_queries


class WindowedSession:
    """Frame-by-frame tracking of the queries (t, x, y) given at the start, in windows of `window` frames."""

    def __init__(self, tracker, queries_txy, window: int):
        if int(window) < 2:
            raise ValueError(f"window must be >= 2 frames, got {window}")
        self.tracker, self.window = tracker, int(window)
        self.queries = check_queries(queries_txy)
        self.ids = np.arange(len(self.queries), dtype=np.int64)
        self.anchor = self.queries[:, 1:].copy()  # each track's point at the current window's first frame
        self.next_frame = 0
        self.size: tuple[int, int] | None = None
        self.windows = 0  # sessions opened so far
        self._inner: OnlineSession | None = None
        self._start = 0  # the inner session's first frame
        self._last_frame: np.ndarray | None = None
        self._refine = tracker.refiner.session() if getattr(tracker, "refiner", None) is not None else None
        if self._refine is not None:
            self._refine.add(self.ids, self.queries)

    def _open(self, start: int) -> None:
        """A fresh inner session from frame `start`: tracks begun by then are re-anchored at their current point."""
        tq = self.queries[:, 0]
        begun = tq <= start
        anchor = self.anchor
        if self.size is not None:  # a refined point past the frame's edge: the network restarts at the edge
            h, w = self.size
            anchor = np.stack([anchor[:, 0].clip(0, w - 1e-3), anchor[:, 1].clip(0, h - 1e-3)], -1)
        q = np.concatenate([np.where(begun, 0.0, tq - start)[:, None],
                            np.where(begun[:, None], anchor, self.queries[:, 1:])], 1).astype(np.float32)
        self._inner = OnlineSession(self.tracker, q, template=False, refine=False)
        self._start = start
        self.windows += 1

    def step(self, frame: np.ndarray) -> StepResult:
        """Track one RGB uint8 [H, W, 3] frame; returns every track's point at it."""
        t = self.next_frame
        if self._inner is None:
            self._open(0)
        elif t - self._start >= self.window:  # the window is full: re-anchor on the frame it ended with
            self._open(t - 1)
            self._inner.step(self._last_frame)
        r = self._inner.step(frame)
        self.size = self._inner.size
        xy, visible, score = r.tracks, r.visible, None
        if self._refine is not None:
            xy, score = self._refine.step(t, frame, self.ids, xy)
            xy, score = xy.astype(np.float32), score.astype(np.float32)
            visible = self._refine.cfg.occluded(visible, score, xy, frame.shape[:2])
        begun = self.queries[:, 0] <= t
        self.anchor = np.where(begun[:, None], xy, self.anchor)
        self._last_frame = frame
        self.next_frame += 1
        return StepResult(t, self.ids, xy, visible, r.visible_prob, score)
