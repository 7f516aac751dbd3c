"""Metrics of tracks on unlabeled long footage: is the tracker holding, with no labels to say so?

Every function takes the `Predictor` contract's arrays (`bootstap.evaluation.baselines`): tracks float
[Q, T, 2] (x, y) raster px, visible bool [Q, T], queries [Q, 3] (t, x, y). A *move* is one point's step
from frame t to t+1 where the point is visible in both frames.

* `axis_only_share`: of the moves >= ``min_move`` px, the share that change one coordinate only (the other
  by less than ``eps`` px). Camera motion almost never does that; a coordinate head whose x or y argmax
  jumps between bins does.
* `axis_aligned_share`: of the moves >= ``min_move`` px (3 by default), the share whose smaller coordinate
  change is under ``ratio`` (0.15) of the larger one: within ~8.5 degrees of an axis. Moves in uniformly
  random directions give 4 * 2 * atan(0.15) / (2 pi) = 18.9 %; a per-axis decoder that jumps gives 50 % and more.
* `median_distance`: median px to a reference tracker (Lucas-Kanade) over frames where both say visible.
* `return_errors`: on a boomerang clip (frames 0..n-1, then n-2..0) a perfect tracker ends each point where
  it started; the error is the distance between the last frame's position and the query point.
* `tracked_at_end`, `mean_move`, `border_share`: the share visible at the last frame, the mean move length,
  the share of visible points within ``border`` px of the image edge.

`track_metrics` gathers them for one tracker on one clip, whole and late (the last third of the frames,
`late_slice`), as the `bootstap track-report` command reports them. numpy only.
"""

from __future__ import annotations

import math

import numpy as np

EPS = 0.05  # px: a coordinate that moves less did not change (axis-only)
MIN_MOVE = 0.5  # px: shorter moves are not counted (axis-only)
ALIGNED_MIN_MOVE = 3.0  # px: shorter moves are not counted (axis-aligned)
ALIGNED_RATIO = 0.15  # smaller / larger coordinate change below this: the move is axis-aligned
BORDER = 2.0  # px: a point this close to the image edge is at the border
RANDOM_ALIGNED_SHARE = 4 * 2 * math.atan(ALIGNED_RATIO) / (2 * math.pi)  # 0.189: moves in random directions

NAN = float("nan")


def moves(tracks: np.ndarray, visible: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(frame-to-frame steps float [Q, T-1, 2], bool [Q, T-1]: the point is visible at both ends)."""
    tracks = np.asarray(tracks, np.float64)
    visible = np.asarray(visible, bool)
    return np.diff(tracks, axis=1), visible[:, 1:] & visible[:, :-1]


def _share(hit: np.ndarray, counted: np.ndarray) -> tuple[float, int]:
    n = int(counted.sum())
    return (float((hit & counted).sum() / n) if n else NAN), n


def axis_only_share(tracks: np.ndarray, visible: np.ndarray, min_move: float = MIN_MOVE,
                    eps: float = EPS) -> tuple[float, int]:
    """(share of the moves >= ``min_move`` px that change one coordinate only, by less than ``eps`` px the
    other; the number of moves counted). NaN when none is counted."""
    d, both = moves(tracks, visible)
    counted = both & (np.hypot(d[..., 0], d[..., 1]) >= min_move)
    return _share((np.abs(d[..., 0]) < eps) | (np.abs(d[..., 1]) < eps), counted)


def axis_aligned_share(tracks: np.ndarray, visible: np.ndarray, min_move: float = ALIGNED_MIN_MOVE,
                       ratio: float = ALIGNED_RATIO) -> tuple[float, int]:
    """(share of the moves >= ``min_move`` px whose smaller coordinate change is under ``ratio`` times the
    larger; the number of moves counted). NaN when none is counted. Random directions give ~0.189
    (`RANDOM_ALIGNED_SHARE`)."""
    d, both = moves(tracks, visible)
    ax, ay = np.abs(d[..., 0]), np.abs(d[..., 1])
    counted = both & (np.hypot(ax, ay) >= min_move)
    return _share(np.minimum(ax, ay) < ratio * np.maximum(ax, ay), counted)


def median_distance(tracks: np.ndarray, visible: np.ndarray, ref_tracks: np.ndarray,
                    ref_visible: np.ndarray) -> float:
    """Median px between two trackers' points over the (point, frame) pairs both call visible; NaN if none."""
    both = np.asarray(visible, bool) & np.asarray(ref_visible, bool)
    d = np.asarray(tracks, np.float64) - np.asarray(ref_tracks, np.float64)
    dist = np.hypot(d[..., 0], d[..., 1])[both]
    return float(np.median(dist)) if dist.size else NAN


def return_errors(tracks: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Per point, float [Q]: px between its position at the clip's last frame and its query point. On a
    boomerang clip (`boomerang`) with every query at frame 0, a perfect tracker returns 0 for every point."""
    queries = np.asarray(queries, np.float64)
    if queries.ndim != 2 or queries.shape[1] != 3 or len(queries) != len(tracks):
        raise ValueError(f"queries must be [{len(tracks)}, 3] (t, x, y), got {queries.shape}")
    if np.any(queries[:, 0] != 0):
        raise ValueError("a return error needs every query at frame 0")
    d = np.asarray(tracks, np.float64)[:, -1] - queries[:, 1:]
    return np.hypot(d[:, 0], d[:, 1])


def return_error(tracks: np.ndarray, visible: np.ndarray, queries: np.ndarray) -> tuple[float, float]:
    """(median return error over ALL points, whether or not the tracker calls them visible at the last
    frame; median over the points visible at the last frame, NaN if there are none)."""
    err = return_errors(tracks, queries)
    end = np.asarray(visible, bool)[:, -1]
    return (float(np.median(err)) if err.size else NAN), (float(np.median(err[end])) if end.any() else NAN)


def tracked_at_end(visible: np.ndarray) -> float:
    """Share of the points visible at the last frame."""
    visible = np.asarray(visible, bool)
    return float(visible[:, -1].mean()) if visible.size else NAN


def mean_move(tracks: np.ndarray, visible: np.ndarray) -> float:
    """Mean move length in px (all moves, however short); NaN if there are none."""
    d, both = moves(tracks, visible)
    size = np.hypot(d[..., 0], d[..., 1])[both]
    return float(size.mean()) if size.size else NAN


def border_share(tracks: np.ndarray, visible: np.ndarray, size: tuple[int, int], border: float = BORDER) -> float:
    """Share of the visible (point, frame) pairs within ``border`` px of the edge of an image of ``size``
    (H, W); NaN if none is visible."""
    h, w = size
    tracks = np.asarray(tracks, np.float64)
    visible = np.asarray(visible, bool)
    x, y = tracks[..., 0], tracks[..., 1]
    near = (x < border) | (y < border) | (x > w - border) | (y > h - border)
    return float(near[visible].mean()) if visible.any() else NAN


def late_slice(num_frames: int) -> slice:
    """The last third of a clip's frames (from frame 2T // 3 on)."""
    return slice(2 * num_frames // 3, None)


def boomerang(frames: np.ndarray) -> np.ndarray:
    """Frames 0..n-1, then n-2..0: the camera comes back, so every point should end where it started."""
    return np.concatenate([frames, frames[-2::-1]])


def track_metrics(tracks: np.ndarray, visible: np.ndarray, queries: np.ndarray, size: tuple[int, int],
                  ref: tuple[np.ndarray, np.ndarray] | None = None, boomerang_clip: bool = False,
                  min_move: float = MIN_MOVE, eps: float = EPS, aligned_min_move: float = ALIGNED_MIN_MOVE,
                  aligned_ratio: float = ALIGNED_RATIO, border: float = BORDER) -> dict[str, float | int]:
    """Every metric of one tracker on one clip of ``size`` (H, W). ``ref``: the reference (Lucas-Kanade)
    tracks and visibility for `median_distance`; ``boomerang_clip``: the clip comes back, so add the return errors."""
    late = late_slice(np.asarray(tracks).shape[1])
    lt, lv = tracks[:, late], visible[:, late]
    aligned, n_aligned = axis_aligned_share(tracks, visible, aligned_min_move, aligned_ratio)
    only, n_only = axis_only_share(tracks, visible, min_move, eps)
    out: dict[str, float | int] = {
        "axis_aligned_share": aligned, "aligned_moves": n_aligned,
        "late_axis_aligned_share": axis_aligned_share(lt, lv, aligned_min_move, aligned_ratio)[0],
        "axis_only_share": only, "moves": n_only,
        "late_axis_only_share": axis_only_share(lt, lv, min_move, eps)[0],
        "median_px_to_lk": median_distance(tracks, visible, *ref) if ref is not None else NAN,
        "visible_at_end": tracked_at_end(visible),
        "mean_move_px": mean_move(tracks, visible),
        "late_border_share": border_share(lt, lv, size, border),
    }
    if boomerang_clip:
        out["return_error_px"], out["return_error_visible_px"] = return_error(tracks, visible, queries)
    return out


__all__ = ["ALIGNED_MIN_MOVE", "ALIGNED_RATIO", "BORDER", "EPS", "MIN_MOVE", "RANDOM_ALIGNED_SHARE",
           "axis_aligned_share", "axis_only_share", "boomerang", "border_share", "late_slice", "mean_move",
           "median_distance", "moves", "return_error", "return_errors", "track_metrics", "tracked_at_end"]
