"""Evaluation during training: the sets a run is scored on, and the evaluator the loop calls.

    evaluator = TrainingEvaluator(cfg, image_size, device, run_dir)
    evaluator.run(teacher, step, logger)  # logs eval/* rows; keeps checkpoints/best/teacher.pt
"""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

from bootstap.evaluation.hook import EvalSets, baseline_scalars, run_eval, with_benchmark_queries
from bootstap.runtime.metric_log import MetricLogger
from bootstap.train.train_config import TrainConf
from model.checkpoint import export_checkpoint, read_metadata


def build_eval_sets(cfg: TrainConf, image_size) -> EvalSets:
    """Labeled clips (generator validation split or a TAP-Vid pickle) and held-out real clips."""
    from bootstap.data.labeled.synthetic import validation_set
    from bootstap.train.feed.batches import build_real_source, generator_config

    labeled = unlabeled = None
    e = cfg.eval
    if e.labeled == "generator":
        gcfg = dataclasses.replace(generator_config(cfg.data, image_size, max(cfg.data.num_queries, 64)),
                                   **{**e.generator, "length": e.clip_len})  # a fixed length: runs compare
        labeled = [with_benchmark_queries(c, e.query_mode) for c in validation_set(gcfg, e.num_videos)]
    elif e.labeled:
        from bootstap.data.labeled.tapvid import iter_tapvid

        labeled = list(itertools.islice(iter_tapvid(e.labeled, query_mode=e.query_mode), e.num_videos))
    if cfg.data.held_out and e.unlabeled_clips:
        source = build_real_source(dataclasses.replace(cfg.data, clip_len=e.clip_len), image_size,
                                   seed=cfg.trainer.seed, rank=0, world=1, specs=cfg.data.held_out)
        it = iter(source)
        unlabeled = [next(it) for _ in range(e.unlabeled_clips)]  # Clips: padded frames are dropped
    return EvalSets(labeled=labeled, unlabeled=unlabeled)


def has_eval_sets(cfg: TrainConf) -> bool:
    return bool(cfg.eval.labeled) or bool(cfg.data.held_out and cfg.eval.unlabeled_clips)


class TrainingEvaluator:
    """Scores the teacher on the run's eval sets (and the baselines, once); keeps the best checkpoint."""

    def __init__(self, cfg: TrainConf, image_size, device, run_dir: Path):
        self.cfg, self.device = cfg, device
        self.sets = build_eval_sets(cfg, image_size)
        self.baselines: dict[str, float] | None = None
        self.best = None
        self.best_file = Path(run_dir) / "checkpoints" / "best" / "teacher.pt"
        if cfg.eval.best_metric and self.best_file.is_file():  # resumed: beat the stored best, not None
            self.best = read_metadata(self.best_file).get(cfg.eval.best_metric)

    def run(self, model, step: int, logger: MetricLogger) -> None:
        e = self.cfg.eval
        metrics = run_eval(model, self.sets, num_queries=e.num_queries, query_mode=e.query_mode, device=self.device,
                           seed=self.cfg.trainer.seed)
        if self.baselines is None:  # the reference trackers' scores on the same clips, once per run
            self.baselines = baseline_scalars(self.sets, e.baselines, e.query_mode)
        metrics.update(self.baselines)
        logger.log_eval(step, metrics)
        key = e.best_metric
        if key and key in metrics:
            v = metrics[key]
            better = self.best is None or (v > self.best if e.best_mode == "max" else v < self.best)
            if better:
                self.best = v
                # one atomic file: the metric travels in the checkpoint's meta
                export_checkpoint(model, self.best_file, "bootstap", {"step": step, key: v})
