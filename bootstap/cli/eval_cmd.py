"""`bootstap eval`: TAP-Vid metrics of a TAPNext on a labeled set (Hydra app, conf/eval.yaml).

    bootstap eval data.path=/data/tapvid_davis/tapvid_davis.pkl model.checkpoint=ckpt.pt
    bootstap eval data.path=generator data.num_videos=16 eval.baselines=[static,lk]
    bootstap eval data.path='/data/kinetics/*_of_0010.pkl' eval.query_mode=strided
    bootstap eval data.path=set.pkl 'eval.checkpoints=[bundled:ego-long,run/final.pt]' 'eval.baselines=[static,lk]'

Hydra stops here: the composed config becomes an `EvalAppConfig` (bootstap.evaluation.eval_config) and
`evaluate(cfg, out_dir)` is a plain function. Writes `metrics.json` (averages as fractions,
per-threshold values, a per-video table, the checkpoint used, baselines) and `predictions.npz`
into the Hydra run directory, and prints the table.
"""

from __future__ import annotations

import glob
import itertools
import logging
import math
import sys
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from bootstap.cli import help_text
from bootstap.cli.app import UserError, run_app, typed
from bootstap.runtime.progress import bar, logs_above_bar
from bootstap.data.core.types import LabeledClip
from bootstap.evaluation.eval_config import Baseline, DataFormat, EvalAppConfig, register_configs

log = logging.getLogger(__name__)
METRIC_SIZE = (256, 256)  # the benchmark's metric frame (method.md §F.1)
TAPVID_FORMATS = ("davis", "kinetics", "rgb_stacking", "robotap")


def jsonable(obj: Any) -> Any:
    """numpy scalars/arrays -> Python, NaN/inf -> None (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path: Path, obj: Any) -> None:
    from model.files import atomic_write_json

    atomic_write_json(path, jsonable(obj), indent=2, allow_nan=False)


def load_eval_model(checkpoint: str | None, seed: int) -> tuple[Any, str]:
    """(model, description); says which model it is on stdout."""
    import torch

    from model.weights import load_model, resolve

    try:
        resolved = resolve(checkpoint) if checkpoint else None
    except FileNotFoundError as e:
        raise UserError(str(e)) from None
    if checkpoint and not Path(resolved).is_file():
        raise UserError(f"model.checkpoint={checkpoint} does not exist")
    torch.manual_seed(seed)  # a random-init fallback is then reproducible
    model, description = load_model(checkpoint or None)
    if not checkpoint:
        print(f"model.checkpoint is null: using {description}")
    h, w = model.image_size
    print(f"model: {description} ({w}x{h}, width {model.width}, depth {len(model.blocks)})")
    return model, description


def config_dict(cfg: Any) -> dict[str, Any]:
    from omegaconf import OmegaConf

    return OmegaConf.to_container(OmegaConf.structured(cfg), resolve=True, enum_to_str=True)


# ----------------------------------------------------------------------------- data
def resolve_format(path: str, fmt: DataFormat) -> str:
    """The concrete data format; raises UserError when the path is missing."""
    from bootstap.data.labeled.kubric import list_sequences
    from bootstap.data.labeled.tapvid import detect_format

    if fmt is DataFormat.generator or (fmt is DataFormat.auto and path == "generator"):
        return "generator"
    if glob.has_magic(path):
        if not glob.glob(path):
            raise UserError(f"data.path={path} matches no file")
    elif not Path(path).exists():
        raise UserError(f"data.path={path} does not exist")
    if fmt is DataFormat.kubric:
        if not list_sequences(path):
            raise UserError(f"data.path={path}: no Kubric sequences (<seq>/<seq>.npy + <seq>/frames/)")
        return "kubric"
    if fmt is not DataFormat.auto:
        return fmt.value
    if Path(path).is_dir() and list_sequences(path):
        return "kubric"
    return detect_format(path)


def labeled_clips(cfg: EvalAppConfig, model_size: tuple[int, int], fmt: str | None = None) -> Iterator[LabeledClip]:
    """The clips of `cfg.data` with benchmark queries, read lazily one video at a time."""
    from bootstap.evaluation.hook import with_benchmark_queries

    data, ev = cfg.data, cfg.eval
    mode = ev.query_mode.value
    fmt = fmt or resolve_format(data.path, data.format)
    size = None if ev.resolution is None else (ev.resolution, ev.resolution)
    if fmt == "generator":
        from bootstap.data.labeled.synthetic import SyntheticConfig, validation_set

        gen = SyntheticConfig(**{"height": model_size[0], "width": model_size[1], "length": data.num_frames,
                                 "num_points": data.num_points, **data.generator})
        n = min(data.num_videos, ev.max_videos or data.num_videos)
        clips: Iterator[LabeledClip] = (with_benchmark_queries(c, mode, ev.stride)
                                        for c in validation_set(gen, n, seed=cfg.seed))
    elif fmt == "kubric":
        from bootstap.data.labeled.kubric import KubricSource

        source = KubricSource(data.path, length=data.num_frames, num_points=data.num_points,
                              size=size or METRIC_SIZE, seed=cfg.seed, split="val", num_val=data.kubric_num_val)
        n = len(source.sequences)  # the val split repeats forever: one pass
        clips = (with_benchmark_queries(c, mode, ev.stride) for c in itertools.islice(iter(source), n))
    else:
        from bootstap.data.labeled.tapvid import iter_tapvid

        clips = iter_tapvid(data.path, query_mode=mode, size=size, stride=ev.stride)
    if ev.max_videos:
        clips = itertools.islice(clips, ev.max_videos)
    return clips


# ----------------------------------------------------------------------------- evaluation
def baseline_predictor(name: Baseline) -> Any:
    from bootstap.evaluation.baselines import lucas_kanade_predictor, static_predictor

    return static_predictor if name is Baseline.static else lucas_kanade_predictor()


def model_names(checkpoints: list[str], taken: set[str] = frozenset()) -> list[str]:
    """Short unique row names for the checkpoints: the fewest trailing path parts that tell them apart, '.pt'
    dropped (`bundled:ego-robust` -> 'ego-robust'; runs/a/export/teacher.pt, runs/b/export/teacher.pt ->
    'a/export/teacher', 'b/export/teacher'); a name in ``taken`` (a baseline's) gets ' (model)' appended."""
    from model.checkpoint import BUNDLED

    parts = [Path(c.removeprefix(BUNDLED).removesuffix(".pt")).parts for c in checkpoints]
    for k in range(1, max(len(p) for p in parts) + 1):
        names = ["/".join(p[-k:]) for p in parts]
        if len(set(names)) == len(names):
            break
    else:
        names = list(checkpoints)
    return [f"{n} (model)" if n in taken else n for n in names]


def evaluate(cfg: EvalAppConfig, out_dir: Path) -> dict[str, Any]:
    """Run the evaluation described by `cfg`, write metrics.json (+ predictions.npz) to out_dir.

    Several checkpoints (``eval.checkpoints``) are scored on the same clips and queries, one row each in
    the table; the first is also the top-level result of metrics.json, as with one ``model.checkpoint``."""
    from bootstap.evaluation.hook import EvalSettings, tracker_for
    from bootstap.evaluation.metrics import aggregate, format_table
    from bootstap.evaluation.predictor import parse_dtype, resolve_device

    fmt = resolve_format(cfg.data.path, cfg.data.format)  # fail on a bad path before loading anything
    device = resolve_device(cfg.device)
    ev = cfg.eval
    checkpoints = list(ev.checkpoints) or [cfg.model.checkpoint]
    models = [load_eval_model(c, cfg.seed) for c in checkpoints]
    baselines = [b.value for b in dict.fromkeys(ev.baselines)]
    names = ["tapnext"] if len(models) == 1 else model_names(list(ev.checkpoints), set(baselines))
    settings = EvalSettings(query_mode=ev.query_mode.value, metric_size=METRIC_SIZE, support_grid=ev.support_grid,
                            support_global=ev.support_global, support_extent=ev.support_extent,
                            use_certainty=ev.use_certainty, autocast_dtype=parse_dtype(ev.autocast),
                            batch_queries=ev.batch_queries, refine=ev.refine, window=ev.window,
                            decode=ev.decode)
    methods = {name: tracker_for(model, settings, device) for name, (model, _) in zip(names, models)}
    for b in dict.fromkeys(ev.baselines):
        methods[b.value] = baseline_predictor(b)
    clips = labeled_clips(cfg, models[0][0].image_size, fmt)

    per_video: dict[str, list[dict[str, Any]]] = {name: [] for name in methods}
    predictions: dict[str, np.ndarray] = {}
    sources: list[str] = []
    with logs_above_bar():
        _score_videos(bar(clips, "eval", _expected_videos(cfg, fmt), "video"), methods, settings, per_video,
                      predictions, sources, names)
    if not sources:
        raise UserError(f"data.path={cfg.data.path}: no video with a query to evaluate")

    summaries = {name: _summary(aggregate(rows), rows) for name, rows in per_video.items()}
    result: dict[str, Any] = {
        "checkpoint": models[0][1],
        "device": str(device),
        "data": {"path": cfg.data.path, "format": fmt, "num_videos": len(sources)},
        "query_mode": settings.query_mode,
        "metric_size": list(METRIC_SIZE),
        **summaries[names[0]],
        "baselines": {name: s for name, s in summaries.items() if name not in names},
        "models": {name: {"checkpoint": desc, **summaries[name]} for name, (_, desc) in zip(names, models)},
        "config": config_dict(cfg),
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / "metrics.json", result)
    if ev.save_predictions:
        np.savez_compressed(out_dir / "predictions.npz", sources=np.array(sources), models=np.array(names), **predictions)
    table = {name: {k: v for k, v in s.items() if k != "per_video"} for name, s in summaries.items()}
    print(f"TAP-Vid ({fmt}, {settings.query_mode}, {len(sources)} videos, metrics at 256x256):")
    if len(names) > 1:
        print("models: " + "; ".join(f"{n} = {desc}" for n, (_, desc) in zip(names, models)))
    print(format_table(table))
    print(f"wrote {out_dir / 'metrics.json'}")
    return result


def _expected_videos(cfg: EvalAppConfig, fmt: str) -> int | None:
    """The number of videos the progress bar counts to, where it is known before reading."""
    n = cfg.data.num_videos if fmt == "generator" else None
    if cfg.eval.max_videos is not None:
        n = min(n, cfg.eval.max_videos) if n is not None else cfg.eval.max_videos
    return n


def _score_videos(clips: Any, methods: dict[str, Any], settings: Any, per_video: dict[str, list[dict[str, Any]]],
                  predictions: dict[str, np.ndarray], sources: list[str], models: list[str]) -> None:
    """Score every method on every clip (one at a time), filling per_video, predictions (of the methods in
    ``models``: the first as tracks_NNNN, model j as model{j}_tracks_NNNN) and sources."""
    from bootstap.evaluation.labeled import evaluate_labeled

    for index, clip in enumerate(clips):
        if len(clip.query_points) == 0:
            log.warning("%s: no query (no visible track), skipped", clip.source or f"video {index}")
            continue
        k = len(sources)
        for name, predict in methods.items():
            res = evaluate_labeled([clip], predict, query_mode=settings.query_mode, causal=True,
                                   metric_size=METRIC_SIZE)
            row = dict(res["per_video"][0], source=clip.source or f"video_{k:04d}")
            row["num_queries"], row["num_frames"] = len(clip.query_points), len(clip.video)
            per_video[name].append(row)
            if name in models:
                j = models.index(name)
                pre = f"model{j}_" if j else ""
                predictions[f"{pre}tracks_{k:04d}"] = res["predictions"][0]["tracks"]
                predictions[f"{pre}occluded_{k:04d}"] = res["predictions"][0]["occluded"]
        predictions[f"query_points_{k:04d}"] = clip.query_points.astype(np.float32)
        sources.append(per_video[models[0]][-1]["source"])
        scores = "  ".join(f"{name} AJ {100 * rows[-1]['average_jaccard']:.1f}" for name, rows in per_video.items())
        log.info("video %d %s (%d queries, %d frames): %s", len(sources), sources[-1], len(clip.query_points),
                 len(clip.video), scores)


def _summary(metrics: dict[str, float], rows: list[dict[str, Any]]) -> dict[str, Any]:
    from bootstap.evaluation.metrics import THRESHOLDS

    keys = ["average_jaccard", "average_pts_within_thresh", "occlusion_accuracy"]
    keys += [f"jaccard_{d}" for d in THRESHOLDS] + [f"pts_within_{d}" for d in THRESHOLDS]
    out: dict[str, Any] = {k: metrics[k] for k in keys}
    out["num_videos"] = metrics["num_videos"]
    out["num_queries"] = int(sum(r["num_queries"] for r in rows))
    out["per_video"] = rows
    return out


# ----------------------------------------------------------------------------- entry point
register_configs()
help_text.register()


def main(argv: list[str] | None = None) -> int:
    """`bootstap eval [overrides...]`; returns the exit code."""
    return run_app("eval", "bootstap eval", argv, lambda dcfg, out_dir: evaluate(typed(dcfg, EvalAppConfig), out_dir))


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
