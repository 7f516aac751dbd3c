"""Periodic evaluation for the trainer: one plain function, flat scalar metrics, no Hydra.

    sets = EvalSets(labeled=validation_clips, unlabeled=real_videos)
    scalars = run_eval(model, sets, EvalSettings(num_queries=128), device="cuda")
    # {"eval/labeled/average_jaccard": 0.41, ..., "eval/unlabeled/cycle_median": 2.3, ...}

Labeled clips are scored with the TAP-Vid metrics (`bootstap.evaluation.evaluate_labeled`, in
a 256×256 metric frame), unlabeled clips with the label-free metrics
(`bootstap.evaluation.label_free.evaluate_unlabeled`). Everything random is seeded by `settings.seed`, so
two calls with the same model and sets return the same numbers. NaN means "nothing to count"
(e.g. no visible prediction for the cycle error).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import numpy as np

from bootstap.data.core.types import LabeledClip
from bootstap.evaluation.labeled import evaluate_labeled, with_support_points
from bootstap.evaluation.label_free import ViewFn, evaluate_unlabeled
from bootstap.evaluation.predictor import model_predictor

# label_free summary key -> name under eval/unlabeled/
UNLABELED_KEYS = {
    "equivariance_px_median": "equivariance_median",
    "equivariance_px_mean": "equivariance_mean",
    "visibility_agreement": "visibility_agreement",
    "cycle_px_median": "cycle_median",
    "cycle_px_mean": "cycle_mean",
    "cycle_return_visible": "cycle_return_visible",
    "jitter_px_median": "jitter_median",
    "jitter_px_mean": "jitter_mean",
    "appearance_median": "appearance_median",
    "appearance_mean": "appearance_mean",
    "num_clips": "num_clips",
}


@dataclasses.dataclass
class EvalSets:
    """What to evaluate on. Either may be None (skipped)."""

    labeled: Sequence[LabeledClip] | None = None  # clips with ground truth and their queries
    unlabeled: Sequence[Any] | None = None  # uint8 [T,H,W,3] videos or `Clip`s


@dataclasses.dataclass
class EvalSettings:
    query_mode: str = "first"  # labeled: 'first' or 'strided' (forward + backward runs)
    metric_size: tuple[int, int] | None = (256, 256)  # labeled metrics frame; None = clip pixels
    support_grid: int = 0  # 0: all queries jointly; n: one query at a time + local n×n + global grid
    support_global: int = 4
    support_extent: float = 24.0  # local grid extent, pixels of the clip
    use_certainty: bool = False
    num_queries: int = 256  # unlabeled: queries per clip
    first_frame_fraction: float = 0.5
    seed: int = 0
    autocast_dtype: Any = None  # torch dtype for autocast, None = fp32
    batch_queries: int | None = None
    refine: str = "none"  # none | zncc: the model's tracks refined at full resolution (model.refine)
    window: int | None = None  # the network in windows of this many frames, re-anchored (model.windowed)
    decode: str = "axis"  # axis (official) | motion (model.heads.decode_near; the users' Tracker default)

    def __post_init__(self) -> None:
        if self.query_mode not in ("first", "strided"):
            raise ValueError(f"query_mode must be 'first' or 'strided', got {self.query_mode!r}")
        if self.support_grid < 0 or self.num_queries < 1:
            raise ValueError(f"support_grid must be >= 0 and num_queries >= 1, got {self.support_grid}, "
                             f"{self.num_queries}")


def with_benchmark_queries(clip: LabeledClip, query_mode: str = "first", stride: int = 5) -> LabeledClip:
    """The clip with TAP-Vid queries in place of its own (e.g. a training mixture).

    'first': one query per track at its first visible frame (never-visible tracks dropped);
    'strided': a query at frames 0, stride, ... for every track visible there (§F.1).
    """
    from bootstap.data.labeled.tapvid import sample_queries_first, sample_queries_strided

    tracks = np.asarray(clip.tracks, dtype=np.float32)
    if query_mode == "first":
        query, tracks, occluded = sample_queries_first(tracks, clip.occluded)
    elif query_mode == "strided":
        query, tracks, occluded, _ = sample_queries_strided(tracks, clip.occluded, stride)
    else:
        raise ValueError(f"query_mode must be 'first' or 'strided', got {query_mode!r}")
    return LabeledClip(video=clip.video, tracks=tracks, occluded=occluded, query_points=query, source=clip.source)


def tracker_for(model: Any, settings: EvalSettings, device: Any = None) -> Any:
    """The `Predictor` evaluation uses for `model` under `settings` (support points included)."""
    predict = model_predictor(model, device=device, use_certainty=settings.use_certainty,
                              autocast_dtype=settings.autocast_dtype, batch_queries=settings.batch_queries,
                              refine=settings.refine, window=settings.window, decode=settings.decode)
    if settings.support_grid:
        predict = with_support_points(predict, local=settings.support_grid, local_extent=settings.support_extent,
                                      global_=settings.support_global)
    return predict


def labeled_scalars(metrics: dict[str, Any], prefix: str = "eval/labeled/") -> dict[str, float]:
    return {prefix + k: float(v) for k, v in metrics.items()}


def unlabeled_scalars(summary: dict[str, Any], prefix: str = "eval/unlabeled/") -> dict[str, float]:
    return {prefix + name: float(summary[key]) for key, name in UNLABELED_KEYS.items() if key in summary}


def baseline_scalars(sets: EvalSets, names: Sequence[str], query_mode: str = "first") -> dict[str, float]:
    """TAP-Vid metrics of reference trackers ('static', 'lk') on the labeled clips: eval/labeled/<name>/*."""
    from bootstap.evaluation.baselines import lucas_kanade_predictor, static_predictor

    makers = {"static": lambda: static_predictor, "lk": lucas_kanade_predictor}
    unknown = sorted(set(names) - set(makers))
    if unknown:
        raise ValueError(f"eval.baselines: unknown {', '.join(unknown)} (known: {', '.join(makers)})")
    out: dict[str, float] = {}
    for name in names if sets.labeled else ():
        res = evaluate_labeled(sets.labeled, makers[name](), query_mode=query_mode, causal=True)
        out.update(labeled_scalars(res["metrics"], prefix=f"eval/labeled/{name}/"))
    return out


def run_eval(model: Any, sets: EvalSets, settings: EvalSettings | None = None, device: Any = None,
             view_fn: ViewFn | None = None, **overrides: Any) -> dict[str, float]:
    """Flat scalar metrics of `model` on `sets`: eval/labeled/* and eval/unlabeled/*.

    `settings` fields can also be given as keywords (`run_eval(model, sets, num_queries=64)`).
    `device=None` runs where the model is. `view_fn=None` uses the drifting `AffineJpegView`.
    The model's train/eval mode is restored afterwards; no gradients are taken.
    """
    settings = dataclasses.replace(settings or EvalSettings(), **overrides)
    predict = tracker_for(model, settings, device)
    out: dict[str, float] = {}
    if sets.labeled:
        res = evaluate_labeled(sets.labeled, predict, query_mode=settings.query_mode, causal=True,
                               metric_size=settings.metric_size)
        out.update(labeled_scalars(res["metrics"]))
    if sets.unlabeled:
        res = evaluate_unlabeled(sets.unlabeled, predict, num_queries=settings.num_queries, seed=settings.seed,
                                 view_fn=view_fn, first_frame_fraction=settings.first_frame_fraction)
        out.update(unlabeled_scalars(res["summary"]))
    return out
