"""`bootstap eval-unlabeled`: label-free metrics of a TAPNext on real video (Hydra app).

    bootstap eval-unlabeled 'data.real=[/data/videos]' model.checkpoint=run/final.pt
    bootstap eval-unlabeled 'data.real=["/data/shards/real-{000..015}.tar"]' data.max_clips=32
    bootstap eval-unlabeled 'data.real=[/logs/run.mcap]' 'data.topics=[/camera/front/*]'
    bootstap eval-unlabeled 'data.real=[clip.mp4]' view.kind=augment augment=strong eval.baselines=[static]

Config: conf/eval_unlabeled.yaml, schema `EvalUnlabeledAppConfig`. Clips are cut consecutively
(no random start) from one pass over the inputs and taken round-robin over the input kinds
(video files / image folders, tar shards, MCAP) up to `data.max_clips`. Queries, views and the
clip order are seeded by `eval.seed`, so two runs give the same numbers. Writes `metrics.json`
(summary + per clip, for the model and each baseline) in the Hydra run directory.
"""

from __future__ import annotations

import itertools
import logging
import sys
from pathlib import Path
from typing import Any

from bootstap.data.core.inputs import InputError
from bootstap.data.sources import build_clip_source
from bootstap.data.core import remote
from bootstap.data.core.types import Clip, ClipSampling
from bootstap.cli.app import UserError, run_app, typed
from bootstap.cli.eval_cmd import config_dict, load_eval_model, write_json
from bootstap.evaluation.eval_config import Baseline, EvalUnlabeledAppConfig, ViewKind, register_configs

log = logging.getLogger(__name__)


def collect_clips(cfg: EvalUnlabeledAppConfig, skipped: list[dict[str, str]] | None = None) -> list[Clip]:
    """Up to `data.max_clips` clips: one epoch of each input kind, interleaved (`data.sources`). Inputs skipped
    or damaged on the way (with the frames they lost) are appended to ``skipped`` ({"item", "reason"})."""
    data, seed = cfg.data, cfg.eval.seed
    sampling = ClipSampling(length=data.clip_len, stride=data.stride, fps=data.fps, max_side=data.max_side,
                            random_start=False)
    remote.configure(data.storage)
    try:
        source = build_clip_source(list(data.real), sampling, topics=data.topics, seed=seed, image_fps=data.image_fps,
                                   one_pass=True)
    except InputError as e:
        raise UserError(str(e)) from None
    limit = data.max_clips or None
    clips = list(itertools.islice(source, limit))
    if skipped is not None:
        skipped.extend(source.skips.items)
    if not clips:
        raise UserError(f"data.real={list(data.real)}: no clip of {data.clip_len} frames could be read "
                        f"({source.skips.summary()})")
    return clips


def make_view_fn(cfg: EvalUnlabeledAppConfig) -> Any:
    from bootstap.evaluation.label_free import AffineJpegView, pipeline_view_fn

    v = cfg.view
    out_size = None if v.out_size is None else (int(v.out_size[0]), int(v.out_size[1]))
    if v.kind is ViewKind.augment:
        return pipeline_view_fn(cfg.augment, out_size)
    jpeg = None if v.jpeg_quality is None else (int(v.jpeg_quality[0]), int(v.jpeg_quality[1]))
    return AffineJpegView(max_rotation_deg=v.max_rotation_deg, scale_range=tuple(v.scale_range),
                          max_shift_frac=v.max_shift_frac, jpeg_quality=jpeg, out_size=out_size)


def evaluate(cfg: EvalUnlabeledAppConfig, out_dir: Path) -> dict[str, Any]:
    """Label-free metrics of the model (and baselines) on the clips of `cfg`; writes metrics.json."""
    from bootstap.cli.eval_cmd import baseline_predictor
    from bootstap.evaluation.hook import EvalSettings, tracker_for
    from bootstap.evaluation.label_free import evaluate_unlabeled, format_label_free
    from bootstap.evaluation.predictor import parse_dtype, resolve_device

    from bootstap.runtime.progress import bar, logs_above_bar

    ev = cfg.eval
    device = resolve_device(cfg.device)
    print(f"reading up to {cfg.data.max_clips or 'all'} clips of {cfg.data.clip_len} frames ...", flush=True)
    skipped: list[dict[str, str]] = []
    clips = collect_clips(cfg, skipped)
    model, description = load_eval_model(cfg.model.checkpoint, ev.seed)
    h, w = clips[0].frames.shape[1:3]
    print(f"{len(clips)} clips of {cfg.data.clip_len} frames (first: {clips[0].source}, {w}x{h})")  # W×H, as inspect
    settings = EvalSettings(use_certainty=ev.use_certainty, autocast_dtype=parse_dtype(ev.autocast),
                            batch_queries=ev.batch_queries, refine=ev.refine, window=ev.window,
                            decode=ev.decode)
    methods = {"tapnext": tracker_for(model, settings, device)}
    for b in dict.fromkeys(ev.baselines):
        methods[b.value] = baseline_predictor(b)
    view_fn = make_view_fn(cfg)
    results = {}
    for name, predict in methods.items():
        with logs_above_bar():
            res = evaluate_unlabeled(bar(clips, name, len(clips), "clip"), predict, num_queries=ev.num_queries,
                                     seed=ev.seed, view_fn=view_fn, first_frame_fraction=ev.first_frame_fraction)
        results[name] = res
        s = res["summary"]
        log.info("%s: equivariance %.2f px, cycle %.2f px, jitter %.2f (medians)", name,
                 s["equivariance_px_median"], s["cycle_px_median"], s["jitter_px_median"])
    result: dict[str, Any] = {
        "checkpoint": description,
        "device": str(device),
        "num_clips": len(clips),
        "view": repr(view_fn),
        "summary": results["tapnext"]["summary"],
        "per_clip": results["tapnext"]["per_clip"],
        "baselines": {name: r for name, r in results.items() if name != "tapnext"},
        "skipped": skipped,  # inputs left out, and damaged ones with the frames they lost
        "config": config_dict(cfg),
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / "metrics.json", result)
    print(f"label-free metrics ({len(clips)} clips, {ev.num_queries} queries each, seed {ev.seed}):")
    print(format_label_free({name: r["summary"] for name, r in results.items()}))
    for item in skipped:  # said in the log as they happened; repeated here beside the numbers they shaped
        print(f"  skipped {item['item']}: {item['reason']}")
    print(f"wrote {out_dir / 'metrics.json'}")
    return result


register_configs()


def main(argv: list[str] | None = None) -> int:
    """`bootstap eval-unlabeled [overrides...]`; returns the exit code."""
    return run_app("eval_unlabeled", "bootstap eval-unlabeled", argv,
                   lambda dcfg, out_dir: evaluate(typed(dcfg, EvalUnlabeledAppConfig), out_dir))


__all__ = ["Baseline", "collect_clips", "evaluate", "main", "make_view_fn"]

if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
