"""Label-free metrics of a tracker on unlabeled clips: did adaptation help where no labels exist?

The tracker is a `Predictor` (contract in `bootstap.evaluation.baselines`): predict(video uint8 [T,H,W,3],
queries float32 [Q,3] (t,x,y) raster px) -> (tracks float32 [Q,T,2] (x,y) raster px, visible
bool [Q,T]). It is read as causal: only frames after each query's frame are scored.

Per clip, from one run on the clean clip, one on an augmented view and one on the reversed clip:

- equivariance error (view px): tracks predicted on the view vs the clean tracks mapped into the
  view, where both say visible and the mapped point lies inside the view; plus the visibility
  agreement rate over the same frames (without the both-visible condition);
- cycle error (px): forward to the last frame predicted visible, back on the reversed clip from
  the predicted position, distance to the query at its own frame;
- jitter (px/frame²): |p[t+1] - 2 p[t] + p[t-1]| over three consecutive visible frames;
- appearance error (grey levels, 0-255): mean |patch at the prediction - patch at the query| on
  visible frames. It is not in the brief's list; it is here because a tracker that never moves
  scores zero cycle error and zero jitter, and this is the number that exposes it.

Views: `AffineJpegView` (default; a similarity warp drifting over the clip + JPEG) or the
training augmentation through `pipeline_view_fn(AugmentConfig(...))`.

Queries: uniform in space, half of them at t = 0 and half at t in [1, T-2]; every random draw
comes from a generator seeded by (seed, clip index), so two runs on the same data agree.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Iterable

import cv2
import numpy as np

from augment import (
    AugmentConfig,
    ViewParams,
    ViewPipeline,
    inside_view,
    sample_quality,
    sample_similarity_path,
    warp_points,
)
from bootstap.evaluation.baselines import Predictor, query_frames, run_predictor
from bootstap.evaluation.metrics import render_table

# view_fn(video, rng) -> (view uint8 [T,H',W',3], matrices float [T,3,3] clean raster (x,y) ->
# view raster (x,y), out_size (H', W')).
ViewFn = Callable[[np.ndarray, np.random.Generator], tuple[np.ndarray, np.ndarray, tuple[int, int]]]


@dataclasses.dataclass
class AffineJpegView:
    """The default view: a similarity warp drifting over the clip + JPEG, drawn and rendered by `augment`.

    The warp's parameters move linearly from a random start to a random end over the clip
    (`augment.sample_similarity_path`), so a tracker that does not move is not equivariant (a
    constant warp would let it pass); the frames are rendered by `augment.ViewParams.render`.
    """

    max_rotation_deg: float = 10.0
    scale_range: tuple[float, float] = (0.85, 1.15)
    max_shift_frac: float = 0.08  # of the output size, per axis
    jpeg_quality: tuple[int, int] | None = (40, 90)  # None: no JPEG
    out_size: tuple[int, int] | None = None  # (H, W); None: the clip's size

    def params(self, shape: tuple[int, int, int], rng: np.random.Generator) -> ViewParams:
        """The view of a clip of `shape` (T, H, W): matrices first, then one JPEG quality for the clip."""
        num_frames, height, width = shape
        out_size = tuple(self.out_size or (height, width))
        mats = sample_similarity_path(rng, (height, width), out_size, num_frames, max_rotation_deg=self.max_rotation_deg,
                                      scale_range=self.scale_range, max_shift_frac=self.max_shift_frac)
        quality = None if self.jpeg_quality is None else sample_quality(rng, tuple(self.jpeg_quality), num_frames)
        return ViewParams(mats, (height, width), out_size, jpeg_quality=quality)

    def __call__(self, video: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
        params = self.params(video.shape[:3], rng)
        return params.render(video), params.matrices, params.out_size


class PipelineView:
    """`ViewFn` rendering views with the training augmentation (`augment.ViewPipeline`).

    `out_size=None` renders each view at its clip's size (the config's `out_size` is replaced);
    an (H, W) renders at that size. The matrices are `ViewParams.matrices` (clip raster (x, y) ->
    view raster). With the default AugmentConfig the warp is constant over the clip, and a tracker
    that never moves then has zero equivariance error; use `time_varying=True` (or the drifting
    `AffineJpegView`, the default of `evaluate_unlabeled`) to catch it.
    """

    def __init__(self, cfg: AugmentConfig, out_size: tuple[int, int] | None = None) -> None:
        if not isinstance(cfg, AugmentConfig):
            raise TypeError(f"expected an augment.AugmentConfig, got {type(cfg).__name__}")
        cfg.validate()
        self.cfg, self.out_size = cfg, None if out_size is None else (int(out_size[0]), int(out_size[1]))
        self._pipes: dict[tuple[int, int], ViewPipeline] = {}

    def __repr__(self) -> str:
        return f"PipelineView(out_size={self.out_size or 'clip size'}, cfg={self.cfg})"

    def pipeline(self, size: tuple[int, int]) -> ViewPipeline:
        size = self.out_size or (int(size[0]), int(size[1]))
        if size not in self._pipes:
            self._pipes[size] = ViewPipeline(dataclasses.replace(self.cfg, out_size=size))
        return self._pipes[size]

    def __call__(self, video: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
        view, params = self.pipeline(video.shape[1:3])(video, rng)
        return view, np.asarray(params.matrices, dtype=np.float64), tuple(int(s) for s in params.out_size)


def pipeline_view_fn(cfg: AugmentConfig | None = None, out_size: tuple[int, int] | None = None) -> PipelineView:
    """The real augmentation as a `ViewFn` (default `AugmentConfig()`: crop + JPEG); see `PipelineView`."""
    return PipelineView(AugmentConfig() if cfg is None else cfg, out_size)


def sample_queries(
    shape: tuple[int, int, int], num_queries: int, rng: np.random.Generator, first_frame_fraction: float = 0.5
) -> np.ndarray:
    """Queries float32 [Q, 3] (t, x, y): uniform over [0,W)×[0,H); a fraction at t=0, the rest in [1, T-2]."""
    num_frames, height, width = shape
    n_first = int(round(num_queries * first_frame_fraction)) if num_frames > 2 else num_queries
    t = np.zeros(num_queries)
    if num_frames > 2:
        t[n_first:] = rng.integers(1, num_frames - 1, size=num_queries - n_first)
    y = rng.uniform(0.0, height, size=num_queries)
    x = rng.uniform(0.0, width, size=num_queries)
    return np.stack([t, x, y], axis=1).astype(np.float32)


def _stats(values: np.ndarray, name: str) -> dict[str, float]:
    values = np.asarray(values, dtype=np.float64).ravel()
    if values.size == 0:
        return {f"{name}_median": float("nan"), f"{name}_mean": float("nan")}
    return {f"{name}_median": float(np.median(values)), f"{name}_mean": float(np.mean(values))}


def _after_query(t_q: np.ndarray, num_frames: int) -> np.ndarray:
    return np.arange(num_frames)[None, :] > t_q[:, None]


def equivariance(
    tracks: np.ndarray, visible: np.ndarray, t_q: np.ndarray, view_tracks: np.ndarray, view_visible: np.ndarray,
    matrices: np.ndarray, out_size: tuple[int, int],
) -> dict[str, float]:
    """Equivariance error and visibility agreement of predictions on the clean clip vs a view."""
    mapped = warp_points(tracks.astype(np.float64), matrices)
    scored = _after_query(t_q, tracks.shape[1]) & inside_view(mapped, out_size)
    both = scored & visible & view_visible
    err = np.linalg.norm(view_tracks - mapped, axis=-1)[both]
    agree = (visible == view_visible)[scored]
    out = _stats(err, "equivariance_px")
    out["visibility_agreement"] = float(agree.mean()) if agree.size else float("nan")
    out["equivariance_count"] = int(both.sum())
    return out


def cycle_queries(queries: np.ndarray, tracks: np.ndarray, visible: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows with a visible frame after the query, and their queries on the reversed clip."""
    num_frames = tracks.shape[1]
    t_q = query_frames(queries, num_frames)
    later = visible & _after_query(t_q, num_frames)
    rows = np.flatnonzero(later.any(axis=1))
    t_last = num_frames - 1 - np.argmax(later[rows, ::-1], axis=1)
    xy = tracks[rows, t_last]
    rev = np.concatenate([(num_frames - 1 - t_last)[:, None], xy], axis=1).astype(np.float32)
    return rows, rev


def jitter(tracks: np.ndarray, visible: np.ndarray, t_q: np.ndarray) -> np.ndarray:
    """|p[t+1] - 2 p[t] + p[t-1]| where all three frames are visible and not before the query."""
    ok = visible & (np.arange(tracks.shape[1])[None, :] >= t_q[:, None])
    triple = ok[:, :-2] & ok[:, 1:-1] & ok[:, 2:]
    accel = tracks[:, 2:] - 2.0 * tracks[:, 1:-1] + tracks[:, :-2]
    return np.linalg.norm(accel, axis=-1)[triple]


def _patches(gray: np.ndarray, xy: np.ndarray, radius: int) -> np.ndarray:
    """Bilinear (2r+1)² patches centred at raster (x, y) points [N, 2] of one grey frame -> [N, k, k]."""
    offs = np.arange(-radius, radius + 1, dtype=np.float32)
    map_x = (xy[:, 0, None, None] - 0.5 + offs[None, None, :]).astype(np.float32)
    map_y = (xy[:, 1, None, None] - 0.5 + offs[None, :, None]).astype(np.float32)
    k = 2 * radius + 1
    map_x = np.ascontiguousarray(np.broadcast_to(map_x, (len(xy), k, k)).reshape(-1, k))
    map_y = np.ascontiguousarray(np.broadcast_to(map_y, (len(xy), k, k)).reshape(-1, k))
    out = cv2.remap(gray, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(len(xy), k, k)


def appearance_error(video: np.ndarray, queries: np.ndarray, tracks: np.ndarray, visible: np.ndarray,
                     radius: int = 3) -> np.ndarray:
    """Mean absolute grey-level difference between the query patch and the predicted patches."""
    num_frames = len(video)
    t_q = query_frames(queries, num_frames)
    gray = np.stack([cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_RGB2GRAY) for f in video]).astype(np.float32)
    ref = np.zeros((len(queries), 2 * radius + 1, 2 * radius + 1), dtype=np.float32)
    for t in np.unique(t_q):
        rows = np.flatnonzero(t_q == t)
        ref[rows] = _patches(gray[t], queries[rows][:, 1:], radius)
    scored = visible & _after_query(t_q, num_frames)
    errors = []
    for t in range(num_frames):
        rows = np.flatnonzero(scored[:, t])
        if rows.size:
            errors.append(np.abs(_patches(gray[t], tracks[rows, t], radius) - ref[rows]).mean(axis=(1, 2)))
    return np.concatenate(errors) if errors else np.zeros(0)


def evaluate_clip(video: np.ndarray, predict: Predictor, queries: np.ndarray, view_fn: ViewFn,
                  rng: np.random.Generator) -> dict[str, float]:
    """All label-free metrics of one clip for the given queries."""
    num_frames = len(video)
    t_q = query_frames(queries, num_frames)
    tracks, visible = run_predictor(predict, video, queries)
    out: dict[str, float] = {"num_queries": len(queries), "num_frames": num_frames}

    view, mats, out_size = view_fn(video, rng)
    mats = np.asarray(mats, dtype=np.float64)
    if mats.shape != (num_frames, 3, 3):
        raise ValueError(f"view_fn returned matrices {mats.shape}, expected ({num_frames}, 3, 3)")
    q_view = warp_points(queries[:, 1:].astype(np.float64), mats[t_q])
    in_view = np.flatnonzero(inside_view(q_view, out_size))
    v_queries = np.concatenate([queries[in_view, :1], q_view[in_view]], axis=1).astype(np.float32)
    if in_view.size:
        v_tracks, v_visible = run_predictor(predict, view, v_queries)
    else:  # nothing to compare: the metrics come out NaN
        v_tracks, v_visible = tracks[:0], visible[:0]
    out.update(equivariance(tracks[in_view], visible[in_view], t_q[in_view], v_tracks, v_visible, mats, out_size))

    rows, rev_queries = cycle_queries(queries, tracks, visible)
    cycle_err, returned = np.zeros(0), np.zeros(0, dtype=bool)
    if rows.size:
        b_tracks, b_visible = run_predictor(predict, np.ascontiguousarray(video[::-1]), rev_queries)
        back_t = num_frames - 1 - t_q[rows]
        ends = b_tracks[np.arange(rows.size), back_t]
        cycle_err = np.linalg.norm(ends - queries[rows][:, 1:], axis=-1)
        returned = b_visible[np.arange(rows.size), back_t]
    out.update(_stats(cycle_err, "cycle_px"))
    out["cycle_return_visible"] = float(returned.mean()) if returned.size else float("nan")
    out["cycle_count"] = int(rows.size)

    out.update(_stats(jitter(tracks, visible, t_q), "jitter_px"))
    out.update(_stats(appearance_error(video, queries, tracks, visible), "appearance"))
    return out


def _frames_of(clip: Any) -> np.ndarray:
    if isinstance(clip, np.ndarray):
        frames = clip
    else:
        frames = getattr(clip, "frames", None)
        frames = getattr(clip, "video", None) if frames is None else frames
        valid = getattr(clip, "valid", None)
        if frames is not None and valid is not None:
            frames = frames[np.asarray(valid, dtype=bool)]  # drop padded frames
    if frames is None or frames.ndim != 4 or frames.dtype != np.uint8:
        raise ValueError(f"expected a uint8 [T,H,W,3] video or an object with .frames, got {type(clip).__name__}")
    return np.ascontiguousarray(frames)


SUMMARY_KEYS = (
    "equivariance_px_median", "equivariance_px_mean", "visibility_agreement", "cycle_px_median", "cycle_px_mean",
    "cycle_return_visible", "jitter_px_median", "jitter_px_mean", "appearance_median", "appearance_mean",
)


def evaluate_unlabeled(
    clips: Iterable[Any],
    predict: Predictor,
    num_queries: int = 256,
    seed: int = 0,
    view_fn: ViewFn | None = None,
    first_frame_fraction: float = 0.5,
) -> dict[str, Any]:
    """Label-free metrics over clips (uint8 videos or objects with `.frames`).

    Returns {"per_clip": one dict per clip, "summary": the mean over clips of each metric
    (clips where a metric is undefined are left out of it) plus "num_clips"}.
    """
    view_fn = AffineJpegView() if view_fn is None else view_fn
    per_clip = []
    for index, clip in enumerate(clips):
        video = _frames_of(clip)
        query_rng = np.random.default_rng([seed, index, 0])
        view_rng = np.random.default_rng([seed, index, 1])
        queries = sample_queries(video.shape[:3], num_queries, query_rng, first_frame_fraction)
        row = evaluate_clip(video, predict, queries, view_fn, view_rng)
        row["source"] = getattr(clip, "source", f"clip {index}")
        per_clip.append(row)
    if not per_clip:
        raise ValueError("evaluate_unlabeled() got no clips")
    summary: dict[str, float] = {}
    for key in SUMMARY_KEYS:
        vals = np.array([row[key] for row in per_clip], dtype=np.float64)
        vals = vals[np.isfinite(vals)]
        summary[key] = float(vals.mean()) if vals.size else float("nan")
    summary["num_clips"] = len(per_clip)
    return {"per_clip": per_clip, "summary": summary}


def format_label_free(rows: dict[str, dict[str, float]]) -> str:
    """Table of label-free summaries, one row per method: px values and rates ×100."""
    cols = [("equivariance_px_median", "equiv med px", 1), ("equivariance_px_mean", "equiv mean px", 1),
            ("visibility_agreement", "vis agree %", 100), ("cycle_px_median", "cycle med px", 1),
            ("cycle_px_mean", "cycle mean px", 1), ("jitter_px_median", "jitter med", 1),
            ("jitter_px_mean", "jitter mean", 1), ("appearance_mean", "appear err", 1)]
    body = [[name] + [f"{scale * row.get(k, float('nan')):.2f}" for k, _, scale in cols] for name, row in rows.items()]
    return render_table(["method"] + [h for _, h, _ in cols], body)
