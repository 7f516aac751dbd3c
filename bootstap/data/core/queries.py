"""Training query sampling (method.md §D.2): the 0.8 / 0.2 mixture of t = 0 and later queries.

A query is one (t, x, y) point on a track (the public order of `model.frames`) at a frame where the track is visible. Each query
slot draws its component independently:

* with probability ``p_first``: the **t = 0 component**. A track visible at frame 0 is
  re-queried at (0, x_0, y_0).
* otherwise: the **later component**. A track is queried at a random visible frame t > 0.

A frame is eligible as a query frame only if the track is visible there **and** at one or
more later frames (``min_visible_after``, default 1): a track never visible after its query
gives no supervision to a causal tracker, so it is never chosen. Each track is used at most
once. When a component runs out of eligible tracks its remaining slots go to the other one;
so the mixture is exact only while both pools are large enough, which is the normal case
(several hundred candidate tracks for 256 queries).

Too few usable tracks: the default returns fewer than ``num`` queries (check
``len(indices)``). With ``pad=True`` the drawn queries are repeated cyclically up to ``num``
(a repeated query is an exact duplicate: same track, same query point), so batches keep a
fixed size; if no track is usable at all, the result is empty either way.
"""

from __future__ import annotations

import numpy as np


def eligible_frames(occluded: np.ndarray, min_visible_after: int = 1) -> np.ndarray:
    """bool [N,T]: visible at t and visible at >= ``min_visible_after`` frames after t."""
    vis = ~np.asarray(occluded, dtype=bool)
    if min_visible_after <= 0:
        return vis
    # visible frames strictly after t = (total visible from t on) - visible at t
    after = np.cumsum(vis[:, ::-1], axis=1)[:, ::-1] - vis
    return vis & (after >= min_visible_after)


def sample_training_queries(
    tracks: np.ndarray,
    occluded: np.ndarray,
    num: int,
    rng: np.random.Generator,
    p_first: float = 0.8,
    min_visible_after: int = 1,
    pad: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Choose up to ``num`` tracks and their query points.

    Args:
      tracks: [N,T,2] (x, y) raster pixels.
      occluded: bool [N,T].
      num: number of queries wanted.
      rng: numpy Generator (the only source of randomness).
      p_first: probability of the t = 0 component per query slot.
      min_visible_after: visible frames required after the query frame.
      pad: repeat queries cyclically to reach ``num`` when too few tracks are usable.

    Returns:
      indices: int64 [M] rows of ``tracks`` (M = num, or fewer when not ``pad``).
      query_points: float32 [M,3] (t, x, y), t integer-valued, in the track's own coordinates.
    """
    tracks = np.asarray(tracks)
    occluded = np.asarray(occluded, dtype=bool)
    if tracks.ndim != 3 or tracks.shape[2] != 2 or occluded.shape != tracks.shape[:2]:
        raise ValueError(f"tracks must be [N,T,2] and occluded [N,T], got {tracks.shape}, {occluded.shape}")
    if not 0.0 <= p_first <= 1.0:
        raise ValueError(f"p_first must be in [0, 1], got {p_first}")
    if num < 0:
        raise ValueError(f"num must be >= 0, got {num}")
    ok = eligible_frames(occluded, min_visible_after)
    first_pool = np.flatnonzero(ok[:, 0])
    later_ok = ok.copy()
    later_ok[:, 0] = False
    later_pool = np.flatnonzero(later_ok.any(axis=1))

    n_first = int(rng.binomial(num, p_first)) if num else 0
    # t = 0 component first, then the later component from tracks not yet used.
    pick_first = rng.permutation(first_pool)[:n_first]
    used = np.zeros(len(tracks), dtype=bool)
    used[pick_first] = True
    n_later = num - len(pick_first)
    later_free = later_pool[~used[later_pool]]
    pick_later = rng.permutation(later_free)[:n_later]
    used[pick_later] = True
    short = num - len(pick_first) - len(pick_later)
    if short > 0:  # later pool ran dry: top up from unused t = 0 tracks
        more = first_pool[~used[first_pool]]
        extra = rng.permutation(more)[:short]
        pick_first = np.concatenate([pick_first, extra])

    # a uniformly random eligible frame per track: argmax of random keys over the allowed frames
    keys = rng.random((len(pick_later), occluded.shape[1]))
    keys[~later_ok[pick_later]] = -1.0
    t_later = keys.argmax(axis=1).astype(np.int64)
    idx = np.concatenate([pick_first, pick_later]).astype(np.int64)
    t = np.concatenate([np.zeros(len(pick_first), dtype=np.int64), t_later])
    order = rng.permutation(len(idx))
    idx, t = idx[order], t[order]
    if pad and 0 < len(idx) < num:
        rep = np.arange(num) % len(idx)
        idx, t = idx[rep], t[rep]
    return idx, queries_at(tracks, idx, t)


def queries_at(tracks: np.ndarray, rows: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """float32 [M, 3] (t, x, y) queries: track ``rows[i]`` ([N, T, 2] (x, y)) at frame ``frames[i]``."""
    rows, frames = np.asarray(rows, dtype=np.int64), np.asarray(frames, dtype=np.int64)
    xy = np.asarray(tracks)[rows, frames] if len(rows) else np.zeros((0, 2))
    return np.concatenate([frames[:, None], xy], axis=1).astype(np.float32).reshape(-1, 3)
