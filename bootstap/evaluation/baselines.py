"""The tracker callable that evaluation takes, and two reference trackers that follow it.

Contract (`Predictor`), shared by labeled (`bootstap.evaluation.labeled`) and label-free
(`bootstap.evaluation.label_free`) evaluation:

    predict(video, queries) -> (tracks, visible)
    video    uint8   [T, H, W, 3]  RGB
    queries  float32 [Q, 3]        (t, x, y): integer-valued frame index, raster pixels of `video`
    tracks   float32 [Q, T, 2]     (x, y) raster pixels of `video`, for every frame
    visible  bool    [Q, T]

Points follow the public convention of `model.frames` (README "Coordinates"): raster pixels
(method.md §B), pixel i spans [i, i+1), its centre is i + 0.5. The tracker is
treated as causal: evaluation reads its output only from the query frame on, unless it runs it a
second time on the time-reversed clip (strided evaluation, method.md §G.1).
"""

from __future__ import annotations

from typing import Protocol

import cv2
import numpy as np

from augment.affine import inside_view


class Predictor(Protocol):
    def __call__(self, video: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


def run_predictor(predict: Predictor, video: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Call `predict` and check its output against the contract: (float32 [Q,T,2], bool [Q,T])."""
    video = np.ascontiguousarray(video)
    queries = np.ascontiguousarray(queries, dtype=np.float32)
    if video.ndim != 4 or video.shape[-1] != 3 or video.dtype != np.uint8:
        raise ValueError(f"video must be uint8 [T,H,W,3], got {video.dtype} {video.shape}")
    if queries.ndim != 2 or queries.shape[1] != 3:
        raise ValueError(f"queries must be [Q,3] (t,x,y), got {queries.shape}")
    q, t = len(queries), len(video)
    tracks, visible = predict(video, queries)
    tracks = np.asarray(tracks, dtype=np.float32)
    visible = np.asarray(visible).astype(bool)
    if tracks.shape != (q, t, 2) or visible.shape != (q, t):
        raise ValueError(
            f"predictor returned tracks {tracks.shape} and visible {visible.shape}; "
            f"expected ({q}, {t}, 2) and ({q}, {t})"
        )
    return tracks, visible


def query_frames(queries: np.ndarray, num_frames: int) -> np.ndarray:
    """Integer query frames, int64 [Q]; raises if one lies outside [0, num_frames)."""
    t = np.round(np.asarray(queries)[:, 0]).astype(np.int64)
    if t.size and (t.min() < 0 or t.max() >= num_frames):
        raise ValueError(f"query frames must lie in [0, {num_frames}), got [{t.min()}, {t.max()}]")
    return t


def static_predictor(video: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every point stays at its query position and is visible in every frame."""
    xy = np.asarray(queries, dtype=np.float32)[:, 1:]
    tracks = np.repeat(xy[:, None, :], len(video), axis=1)
    return tracks, np.ones(tracks.shape[:2], dtype=bool)


class LucasKanadePredictor:
    """Pyramidal Lucas-Kanade, frame to frame forward from each query's frame.

    A point is visible in frame t+1 when LK converges both ways between t and t+1, the
    backward track returns within `fb_threshold` px of where it started, and it lies inside the
    frame. A point that fails keeps being tracked from its last estimate (held when LK finds no
    solution at all), so it can come back. Frames before the query hold the query position and
    are marked occluded. `levels` counts pyramid levels including full resolution
    (cv2 maxLevel = levels - 1). cv2 puts pixel centres at integers: raster p <-> cv2 p - 0.5.
    """

    def __init__(self, win: int = 21, levels: int = 3, fb_threshold: float = 1.0) -> None:
        if win < 3 or levels < 1 or fb_threshold <= 0:
            raise ValueError(f"bad LK settings win={win} levels={levels} fb_threshold={fb_threshold}")
        self.win, self.levels, self.fb_threshold = win, levels, fb_threshold
        self._lk = dict(
            winSize=(win, win),
            maxLevel=levels - 1,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01),
        )

    def __repr__(self) -> str:
        return f"LucasKanadePredictor(win={self.win}, levels={self.levels}, fb_threshold={self.fb_threshold})"

    def _flow(self, a: np.ndarray, b: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        moved, status, _ = cv2.calcOpticalFlowPyrLK(a, b, pts.reshape(-1, 1, 2), None, **self._lk)
        return moved.reshape(-1, 2), status.reshape(-1).astype(bool)

    def __call__(self, video: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        num_frames, height, width = video.shape[:3]
        queries = np.asarray(queries, dtype=np.float32)
        t_q = query_frames(queries, num_frames)
        gray = [cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_RGB2GRAY) for f in video]
        pos = queries[:, 1:] - 0.5  # cv2 pixel-centre coordinates (x, y)
        tracks = np.repeat(pos[:, None, :], num_frames, axis=1)
        visible = np.arange(num_frames)[None, :] == t_q[:, None]
        for t in range(int(t_q.min(initial=num_frames)), num_frames - 1):
            active = np.flatnonzero(t_q <= t)
            start = np.ascontiguousarray(pos[active], dtype=np.float32)
            fwd, ok_f = self._flow(gray[t], gray[t + 1], start)
            back, ok_b = self._flow(gray[t + 1], gray[t], fwd)
            fb_err = np.linalg.norm(back - start, axis=1)
            inside = inside_view(fwd + 0.5, (height, width))  # back to raster for the border rule
            pos[active] = np.where(ok_f[:, None], fwd, start)
            tracks[active, t + 1] = pos[active]
            visible[active, t + 1] = ok_f & ok_b & (fb_err < self.fb_threshold) & inside
        return (tracks + 0.5).astype(np.float32), visible


def lucas_kanade_predictor(win: int = 21, levels: int = 3, fb_threshold: float = 1.0) -> LucasKanadePredictor:
    """A `Predictor` running pyramidal Lucas-Kanade with a forward-backward occlusion check."""
    return LucasKanadePredictor(win=win, levels=levels, fb_threshold=fb_threshold)
