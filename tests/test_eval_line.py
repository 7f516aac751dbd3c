"""The evaluation printed during training: AJ / δavg / OA ×100 beside the baselines, on clips of a fixed length."""

from __future__ import annotations

import json
import logging

from omegaconf import OmegaConf

from bootstap.runtime.eval_line import format_eval_line
from bootstap.runtime.metric_log import MetricLogger

LABELED = {"eval/labeled/average_jaccard": 0.0446, "eval/labeled/average_pts_within_thresh": 0.09071,
           "eval/labeled/occlusion_accuracy": 0.7965, "eval/labeled/jaccard_1": 0.0, "eval/labeled/num_videos": 4.0,
           "eval/labeled/static/average_jaccard": 0.04532, "eval/labeled/static/average_pts_within_thresh": 0.09232,
           "eval/labeled/static/occlusion_accuracy": 0.7965, "eval/labeled/static/num_videos": 4.0,
           "eval/labeled/lk/average_jaccard": 0.186, "eval/labeled/lk/average_pts_within_thresh": 0.313,
           "eval/labeled/lk/occlusion_accuracy": 0.835}
UNLABELED = {"eval/unlabeled/equivariance_median": 3.214, "eval/unlabeled/visibility_agreement": 0.912,
             "eval/unlabeled/cycle_median": float("nan"), "eval/unlabeled/jitter_median": 0.31,
             "eval/unlabeled/appearance_median": 12.3, "eval/unlabeled/num_clips": 2.0}


def test_the_line_shows_x100_with_the_baselines_next_to_each_number():
    line = format_eval_line(20, LABELED)
    assert line == ("eval step 20 (4 labeled clips, ×100): AJ 4.5 (static 4.5, lk 18.6) | "
                    "δavg 9.1 (static 9.2, lk 31.3) | OA 79.7 (static 79.7, lk 83.5)")
    both = format_eval_line(20, {**LABELED, **UNLABELED})
    assert both.startswith(line + "; held-out (2 clips): equivariance 3.21 px | visibility agreement 91.2 % | cycle nan")
    assert format_eval_line(3, UNLABELED).startswith("eval step 3: held-out (2 clips): ")
    no_baseline = {k: v for k, v in LABELED.items() if k.count("/") == 2}
    assert "static" not in format_eval_line(1, no_baseline) and "AJ 4.5 |" in format_eval_line(1, no_baseline)


def test_metrics_jsonl_keeps_the_raw_fractions(tmp_path, caplog):
    logger = MetricLogger(tmp_path, 10, tensorboard=False)
    with caplog.at_level(logging.INFO, logger="bootstap"):
        logger.log_eval(5, LABELED)
    row = json.loads((tmp_path / "metrics.jsonl").read_text())
    assert row == {"step": 5, **LABELED}
    assert "AJ 4.5 (static 4.5, lk 18.6)" in caplog.text


def test_training_evaluation_clips_do_not_follow_data_clip_len():
    from bootstap.train.run.evaluator import build_eval_sets
    from bootstap.train.train_config import TrainConf

    def sets(**data):
        cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(TrainConf), {
            "model": {"checkpoint": None}, "data": {"real": [], **data}, "eval": {"num_videos": 1}}))
        return build_eval_sets(cfg, (32, 32))

    a, b = sets(clip_len=4), sets(clip_len=12, syn_clip_len=6)
    assert len(a.labeled[0].video) == len(b.labeled[0].video) == 24  # eval.clip_len
    assert (a.labeled[0].video == b.labeled[0].video).all()
