"""Schemas of `bootstap eval` (conf/eval.yaml) and `bootstap eval-unlabeled` (conf/eval_unlabeled.yaml).

The dataclasses are registered in Hydra's ConfigStore (`register_configs`) and named by the
YAML files' defaults lists, so an unknown key, a wrong type or a value outside an enum fails when
the config is composed, before any model or data is loaded. The apps turn the composed config
into these dataclasses with `OmegaConf.to_object` and pass plain objects on.
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any, Dict, List, Optional

from omegaconf import MISSING

from augment import AugmentConfig
from bootstap.data.core.remote import StorageConf
from model.heads import DECODES
from model.refine import CHOICES as REFINE_KINDS


class DataFormat(enum.Enum):
    auto = "auto"  # 'generator' path -> generator; a folder of <seq>/<seq>.npy -> kubric; else a TAP-Vid pickle
    davis = "davis"
    kinetics = "kinetics"
    rgb_stacking = "rgb_stacking"
    robotap = "robotap"
    generator = "generator"
    kubric = "kubric"


class QueryMode(enum.Enum):
    first = "first"
    strided = "strided"


class Baseline(enum.Enum):
    static = "static"  # every point stays put, always visible
    lk = "lk"  # pyramidal Lucas-Kanade with a forward-backward check


class ViewKind(enum.Enum):
    drift = "drift"  # label_free.AffineJpegView: similarity warp drifting over the clip + JPEG
    augment = "augment"  # the training augmentation (augment.ViewPipeline with the `augment` section)


@dataclasses.dataclass
class ModelSection:
    checkpoint: Optional[str] = None  # null: the bundled small model (random-init, loudly, if absent)


# ----------------------------------------------------------------------------- bootstap eval
@dataclasses.dataclass
class LabeledDataSection:
    path: str = MISSING  # TAP-Vid pickle / folder / glob, a Kubric folder, or the literal 'generator'
    format: DataFormat = DataFormat.auto
    num_videos: int = 8  # generator: validation clips
    num_frames: int = 24  # generator / kubric: clip length
    num_points: int = 256  # generator / kubric: tracks per clip (before benchmark query selection)
    kubric_num_val: int = 30  # kubric: the first N sequences (sorted) are the validation split
    generator: Dict[str, Any] = dataclasses.field(default_factory=dict)  # generator: SyntheticConfig overrides


@dataclasses.dataclass
class LabeledEvalSection:
    query_mode: QueryMode = QueryMode.first
    stride: int = 5  # strided query spacing, frames
    support_grid: int = 0  # 0: all queries jointly; n: one query at a time + local n×n grid + global grid
    support_global: int = 4  # global support grid side (with support_grid > 0)
    support_extent: float = 24.0  # local support grid extent, pixels of the evaluated frames
    use_certainty: bool = False  # occlusion by sigmoid(logit)·certainty > 0.5 instead of logit > 0
    resolution: Optional[int] = 256  # frames read at resolution² (null: source size); metrics always in 256²
    baselines: List[Baseline] = dataclasses.field(default_factory=list)
    max_videos: Optional[int] = None
    autocast: Optional[str] = None  # null/fp32, bf16, fp16
    batch_queries: Optional[int] = None  # track at most this many queries per model call
    refine: str = "none"  # none | zncc | zncc+lk: the model's tracks refined at full resolution (model.refine)
    window: Optional[int] = None  # the network in windows of this many frames, re-anchored (model.windowed)
    decode: str = "axis"  # axis: the official decoding | motion: each axis's mode nearest the last point (the
    # users' Tracker and `bootstap track` default; model.heads.decode_near)
    save_predictions: bool = True  # predictions.npz next to metrics.json
    checkpoints: List[str] = dataclasses.field(default_factory=list)  # several models in one table (model.checkpoint: one)


@dataclasses.dataclass
class EvalAppConfig:
    model: ModelSection = dataclasses.field(default_factory=ModelSection)
    data: LabeledDataSection = dataclasses.field(default_factory=LabeledDataSection)
    eval: LabeledEvalSection = dataclasses.field(default_factory=LabeledEvalSection)
    device: str = "auto"  # auto: cuda when available
    seed: int = 0

    def __post_init__(self) -> None:
        e, d = self.eval, self.data
        checks = [
            ("eval.stride", e.stride >= 1, "must be >= 1"),
            ("eval.support_grid", e.support_grid >= 0, "must be >= 0"),
            ("eval.support_global", e.support_global >= 0, "must be >= 0"),
            ("eval.support_extent", e.support_extent > 0, "must be > 0"),
            ("eval.resolution", e.resolution is None or e.resolution >= 16, "must be >= 16 or null"),
            ("eval.max_videos", e.max_videos is None or e.max_videos >= 1, "must be >= 1 or null"),
            ("eval.batch_queries", e.batch_queries is None or e.batch_queries >= 1, "must be >= 1 or null"),
            ("eval.refine", e.refine in REFINE_KINDS, f"must be one of {', '.join(REFINE_KINDS)}"),
            ("eval.window", e.window is None or e.window >= 2, "must be >= 2 frames or null"),
            ("eval.decode", e.decode in DECODES, f"must be one of {', '.join(DECODES)}"),
            ("eval.window", e.window is None or e.refine != "zncc+lk", "runs frame by frame: refine zncc+lk is offline only"),
            ("eval.checkpoints", not (e.checkpoints and self.model.checkpoint),
             "and model.checkpoint are both set (list every model to compare in eval.checkpoints)"),
            ("eval.checkpoints", all(e.checkpoints) and len(set(e.checkpoints)) == len(e.checkpoints),
             "must name each checkpoint once, none empty (bundled:NAME for a bundled model)"),
            ("data.num_videos", d.num_videos >= 1, "must be >= 1"),
            ("data.num_frames", d.num_frames >= 2, "must be >= 2"),
            ("data.num_points", d.num_points >= 1, "must be >= 1"),
            ("data.kubric_num_val", d.kubric_num_val >= 1, "must be >= 1"),
        ]
        _check(checks, self)


# -------------------------------------------------------------------- bootstap eval-unlabeled
@dataclasses.dataclass
class RealDataSection:
    real: List[str] = MISSING  # video files, image folders, tar-shard globs, .mcap files, ROS bags
    topics: Optional[List[str]] = None  # MCAP camera topics (patterns); null: every camera topic
    clip_len: int = 24
    stride: int = 1  # take every stride-th frame (ignored when fps is set)
    fps: Optional[float] = None  # resample to this rate
    max_clips: Optional[int] = 8  # in total, spread over the inputs; null: one pass over everything
    max_side: Optional[int] = 256  # cap the longer side (area downscale); null: source resolution
    image_fps: float = 30.0  # frame rate assumed for image folders
    storage: StorageConf = dataclasses.field(default_factory=StorageConf)  # URL inputs; credentials: environment only


@dataclasses.dataclass
class ViewSection:
    kind: ViewKind = ViewKind.drift
    out_size: Optional[List[int]] = None  # [H, W] of the view; null: the clip's size
    # drift (AffineJpegView) settings; kind=augment reads the top-level `augment` section instead
    max_rotation_deg: float = 10.0
    scale_range: List[float] = dataclasses.field(default_factory=lambda: [0.85, 1.15])
    max_shift_frac: float = 0.08
    jpeg_quality: Optional[List[int]] = dataclasses.field(default_factory=lambda: [40, 90])  # null: no JPEG


@dataclasses.dataclass
class UnlabeledEvalSection:
    num_queries: int = 256  # per clip
    seed: int = 0  # queries, views and clip order
    first_frame_fraction: float = 0.5  # share of queries at t = 0 (the rest in [1, T-2])
    use_certainty: bool = False
    baselines: List[Baseline] = dataclasses.field(default_factory=list)
    autocast: Optional[str] = None
    batch_queries: Optional[int] = None
    refine: str = "none"  # none | zncc | zncc+lk: the model's tracks refined at full resolution (model.refine)
    window: Optional[int] = None  # the network in windows of this many frames, re-anchored (model.windowed)
    decode: str = "axis"  # axis: the official decoding | motion: each axis's mode nearest the last point (the
    # users' Tracker and `bootstap track` default; model.heads.decode_near)


@dataclasses.dataclass
class EvalUnlabeledAppConfig:
    model: ModelSection = dataclasses.field(default_factory=ModelSection)
    data: RealDataSection = dataclasses.field(default_factory=RealDataSection)
    eval: UnlabeledEvalSection = dataclasses.field(default_factory=UnlabeledEvalSection)
    view: ViewSection = dataclasses.field(default_factory=ViewSection)
    augment: AugmentConfig = dataclasses.field(default_factory=AugmentConfig)  # out_size: see view.out_size
    device: str = "auto"

    def __post_init__(self) -> None:
        d, e, v = self.data, self.eval, self.view
        checks = [
            ("data.real", len(d.real) > 0, "must name at least one input"),
            ("data.clip_len", d.clip_len >= 3, "must be >= 3"),
            ("data.stride", d.stride >= 1, "must be >= 1"),
            ("data.fps", d.fps is None or d.fps > 0, "must be > 0 or null"),
            ("data.max_clips", d.max_clips is None or d.max_clips >= 1, "must be >= 1 or null"),
            ("data.max_side", d.max_side is None or d.max_side >= 16, "must be >= 16 or null"),
            ("eval.num_queries", e.num_queries >= 1, "must be >= 1"),
            ("eval.first_frame_fraction", 0 <= e.first_frame_fraction <= 1, "must be in [0, 1]"),
            ("eval.batch_queries", e.batch_queries is None or e.batch_queries >= 1, "must be >= 1 or null"),
            ("eval.refine", e.refine in REFINE_KINDS, f"must be one of {', '.join(REFINE_KINDS)}"),
            ("eval.window", e.window is None or e.window >= 2, "must be >= 2 frames or null"),
            ("eval.decode", e.decode in DECODES, f"must be one of {', '.join(DECODES)}"),
            ("eval.window", e.window is None or e.refine != "zncc+lk", "runs frame by frame: refine zncc+lk is offline only"),
            ("view.out_size", v.out_size is None or (len(v.out_size) == 2 and min(v.out_size) >= 8),
             "must be [H, W] (>= 8) or null"),
            ("view.scale_range", len(v.scale_range) == 2 and 0 < v.scale_range[0] <= v.scale_range[1],
             "must be [lo, hi] with 0 < lo <= hi"),
            ("view.jpeg_quality", v.jpeg_quality is None
             or (len(v.jpeg_quality) == 2 and 1 <= v.jpeg_quality[0] <= v.jpeg_quality[1] <= 100),
             "must be [lo, hi] in [1, 100] or null"),
        ]
        _check(checks, self)


def _check(checks: list, cfg: object) -> None:
    for name, ok, what in checks:
        if not ok:
            obj = cfg
            for part in name.split("."):
                obj = getattr(obj, part)
            raise ValueError(f"{name} {what}, got {obj!r}")


def register_configs() -> None:
    """Store the schemas under the names the YAML defaults lists use (idempotent)."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="eval_schema", node=EvalAppConfig)
    cs.store(name="eval_unlabeled_schema", node=EvalUnlabeledAppConfig)
    # conf/augment/*.yaml name their schema `augment_schema` in their own defaults lists; the trainer's
    # config module stores the same node under the same name, so whichever registers first is fine.
    cs.store(group="augment", name="augment_schema", node=AugmentConfig)
