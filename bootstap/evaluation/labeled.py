"""Labeled (TAP-Vid style) evaluation of any `Predictor`, without Hydra.

- 'first': one forward run with all queries (method.md §G.1, last bullet).
- 'strided' with a causal tracker: a forward run and a run on the time-reversed clip
  (queries at T-1-t); per query, frames before t_q come from the reversed run, frames from
  t_q on from the forward run (method.md §G.1, as the official torch demo does).
- Optional one-point-at-a-time tracking with support points (method.md §G.2).

Metrics are computed per clip in a `metric_size` frame (256×256, as TAP-Vid does: predictions
and labels are rescaled to it when the clip has another size) and averaged over clips.
"""

from __future__ import annotations

import logging
from typing import Any, Iterable

import numpy as np

from bootstap.evaluation.baselines import (
    LucasKanadePredictor,
    Predictor,
    lucas_kanade_predictor,
    query_frames,
    run_predictor,
    static_predictor,
)
from bootstap.data.core.types import LabeledClip
from bootstap.evaluation.metrics import aggregate, compute_tapvid_metrics, format_table
from model.frames import scale_points
from model.tracker import grid_points

log = logging.getLogger(__name__)

__all__ = [
    "LucasKanadePredictor",
    "Predictor",
    "bidirectional_predict",
    "evaluate_labeled",
    "format_table",
    "lucas_kanade_predictor",
    "static_predictor",
    "support_grid",
    "with_support_points",
]


def bidirectional_predict(
    predict: Predictor, video: np.ndarray, queries: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Forward run + time-reversed run of a causal tracker, combined per query (§G.1)."""
    num_frames = len(video)
    t_q = query_frames(queries, num_frames)
    fwd_tracks, fwd_vis = run_predictor(predict, video, queries)
    rev_queries = np.array(queries, dtype=np.float32, copy=True)
    rev_queries[:, 0] = num_frames - 1 - rev_queries[:, 0]
    bwd_tracks, bwd_vis = run_predictor(predict, video[::-1], rev_queries)
    bwd_tracks, bwd_vis = bwd_tracks[:, ::-1], bwd_vis[:, ::-1]
    before = np.arange(num_frames)[None, :] < t_q[:, None]  # [Q, T]
    tracks = np.where(before[..., None], bwd_tracks, fwd_tracks)
    visible = np.where(before, bwd_vis, fwd_vis)
    return tracks.astype(np.float32), visible


def evaluate_labeled(
    clips: Iterable[LabeledClip],
    predict: Predictor,
    query_mode: str = "first",
    causal: bool = True,
    metric_size: tuple[int, int] | None = (256, 256),
) -> dict[str, Any]:
    """TAP-Vid metrics of `predict` on labeled clips.

    `causal=False` means the tracker already uses the whole clip (one run suffices in strided
    mode). `metric_size` is the (H, W) frame the metrics are measured in (None = the clip's own
    pixels). Returns {"metrics": averages over clips, "per_video": one dict of scalars per clip
    (with "source"), "predictions": one {"tracks", "occluded"} per clip, clip pixels}.
    """
    if query_mode not in ("first", "strided"):
        raise ValueError(f"query_mode must be 'first' or 'strided', got {query_mode!r}")
    per_video: list[dict[str, Any]] = []
    predictions: list[dict[str, np.ndarray]] = []
    for clip in clips:
        queries = np.asarray(clip.query_points, dtype=np.float32)
        if query_mode == "strided" and causal:
            tracks, visible = bidirectional_predict(predict, clip.video, queries)
        else:
            tracks, visible = run_predictor(predict, clip.video, queries)
        predictions.append({"tracks": tracks, "occluded": ~visible})

        size = clip.video.shape[1:3]
        to_metric = size if metric_size is None else metric_size
        scores = compute_tapvid_metrics(
            queries[None],  # only the frame index is read
            np.asarray(clip.occluded, dtype=bool)[None],
            scale_points(clip.tracks, size, to_metric)[None],
            (~visible)[None],
            scale_points(tracks, size, to_metric)[None],
            query_mode=query_mode,
        )
        row: dict[str, Any] = {"source": clip.source}
        row.update({k: float(v[0]) for k, v in scores.items()})
        per_video.append(row)
        log.debug("%s: AJ %.1f  <δavg %.1f  OA %.1f", clip.source or f"clip {len(per_video) - 1}",
                 100 * row["average_jaccard"], 100 * row["average_pts_within_thresh"],
                 100 * row["occlusion_accuracy"])
    if not per_video:
        raise ValueError("evaluate_labeled() got no clips")
    return {"metrics": aggregate(per_video), "per_video": per_video, "predictions": predictions}


def _grid_1d(lo: float, hi: float, n: int) -> np.ndarray:
    return np.full(1, (lo + hi) / 2) if n == 1 else np.linspace(lo, hi, n)


def support_grid(
    query: np.ndarray,
    size: tuple[int, int],
    local: int = 9,
    local_extent: float = 24.0,
    global_: int = 4,
) -> np.ndarray:
    """Support queries for one query (t, x, y) in a frame of `size` (H, W): float32 [local² + global_², 3].

    The local grid is local×local points spanning query ± local_extent/2 (shifted to stay
    inside the frame), the global grid is global_×global_ cell centres over the whole frame;
    all at the query's own frame ([D] of method.md §G.2).
    """
    t, x, y = (float(v) for v in np.asarray(query, dtype=np.float64).reshape(3))
    height, width = size
    points = []
    if local > 0:
        half = local_extent / 2.0
        # Shift the window (not the points) so the grid keeps its spacing near the border.
        cx = float(np.clip(x, half + 0.5, width - half - 0.5)) if width > local_extent + 1 else width / 2
        cy = float(np.clip(y, half + 0.5, height - half - 0.5)) if height > local_extent + 1 else height / 2
        ys, xs = _grid_1d(cy - half, cy + half, local), _grid_1d(cx - half, cx + half, local)
        gy, gx = np.meshgrid(ys, xs, indexing="ij")
        points.append(np.stack([gx.ravel(), gy.ravel()], axis=1))
    if global_ > 0:
        points.append(grid_points(size, global_)[:, 1:])
    if not points:
        return np.zeros((0, 3), dtype=np.float32)
    xy = np.concatenate(points)
    xy[:, 0] = np.clip(xy[:, 0], 0.0, np.nextafter(width, 0))  # inside: 0 <= x < W (raster)
    xy[:, 1] = np.clip(xy[:, 1], 0.0, np.nextafter(height, 0))
    return np.concatenate([np.full((len(xy), 1), t), xy], axis=1).astype(np.float32)


class SupportPointPredictor:
    """Tracks each query alone together with its support points and keeps only its own output."""

    def __init__(self, predict: Predictor, local: int = 9, local_extent: float = 24.0, global_: int = 4) -> None:
        self.predict, self.local, self.local_extent, self.global_ = predict, local, local_extent, global_

    def __call__(self, video: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        size = video.shape[1:3]
        tracks = np.zeros((len(queries), len(video), 2), dtype=np.float32)
        visible = np.zeros((len(queries), len(video)), dtype=bool)
        for i, query in enumerate(np.asarray(queries, dtype=np.float32)):
            support = support_grid(query, size, self.local, self.local_extent, self.global_)
            out_tracks, out_vis = run_predictor(self.predict, video, np.concatenate([query[None], support]))
            tracks[i], visible[i] = out_tracks[0], out_vis[0]
        return tracks, visible


def with_support_points(
    predict: Predictor, local: int = 9, local_extent: float = 24.0, global_: int = 4
) -> SupportPointPredictor:
    """Wrap `predict` so every query is tracked alone with its support grid (method.md §G.2)."""
    return SupportPointPredictor(predict, local=local, local_extent=local_extent, global_=global_)
