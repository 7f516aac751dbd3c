#!/usr/bin/env python
"""Where a tracker's visibility calls go wrong on a labeled set, beside Lucas-Kanade's on the same clips.

    python scripts/edge_visibility.py --set outputs/camera/sets/noise.pkl --clips 8 [--checkpoint bundled:ego-robust]

The tracker is `model.Tracker` as `bootstap track --refine` runs it (decode="motion", windows of 16, the
refinement with its occlusion rule; `--no-refine` for the network alone). Over the frames after each query's
frame it counts, per tracker: the ground-truth occluded frames, how many of them lie outside the frame, and how
many the tracker calls visible (with how far outside the frame the truth is, how far inside it the prediction
is, and the match score there); the
visible frames it calls occluded (their error, the score, the truth's distance to the frame's edge); the
position error (median, share within 1 px); and the set's AJ / δavg / OA (`evaluate_labeled`). Prints JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bootstap.data.labeled.tapvid import load_tapvid  # noqa: E402
from bootstap.evaluation.baselines import lucas_kanade_predictor  # noqa: E402
from bootstap.evaluation.labeled import evaluate_labeled  # noqa: E402
from model.tracker import Tracker  # noqa: E402
from model.weights import load_model  # noqa: E402


def _pct(x: np.ndarray, q) -> list[float] | None:
    x = x[np.isfinite(x)]
    return [round(float(v), 2) for v in np.percentile(x, q)] if len(x) else None


def breakdown(clips, predictions) -> dict:
    """The visibility errors of predictions [{tracks [Q, T, 2] (x, y), occluded [Q, T], score?}] on clips."""
    n = gt_occ = gt_out = 0
    false_vis_out, false_vis_score, false_vis_inside, false_occ_err, false_occ_score, false_occ_edge, vis_err = (
        [], [], [], [], [], [], [])
    for clip, p in zip(clips, predictions):
        occ = np.asarray(clip.occluded, bool)
        gt, h, w = clip.tracks, *clip.video.shape[1:3]
        after = np.arange(occ.shape[1])[None] > np.asarray(clip.query_points)[:, :1]
        vis = ~np.asarray(p["occluded"], bool)
        score = np.asarray(p.get("score"), np.float32) if p.get("score") is not None else np.full(occ.shape, np.nan)
        err = np.linalg.norm(p["tracks"] - gt, axis=-1)
        outside = np.hypot(np.clip(np.maximum(-gt[..., 0], gt[..., 0] - (w - 1)), 0, None),
                           np.clip(np.maximum(-gt[..., 1], gt[..., 1] - (h - 1)), 0, None))
        edge = np.minimum(np.minimum(gt[..., 0], w - 1 - gt[..., 0]), np.minimum(gt[..., 1], h - 1 - gt[..., 1]))
        pt = p["tracks"]
        inside = np.minimum(np.minimum(pt[..., 0], w - 1 - pt[..., 0]), np.minimum(pt[..., 1], h - 1 - pt[..., 1]))
        n += int(after.sum())
        gt_occ += int((occ & after).sum())
        gt_out += int((occ & after & (outside > 0)).sum())
        fv, fo = occ & vis & after, ~occ & ~vis & after
        false_vis_out.append(outside[fv])
        false_vis_score.append(score[fv])
        false_vis_inside.append(inside[fv])
        false_occ_err.append(err[fo])
        false_occ_score.append(score[fo])
        false_occ_edge.append(edge[fo])
        vis_err.append(err[~occ & after])
    cat = np.concatenate
    fo_err, e = cat(false_occ_err), cat(vis_err)
    return {"frames": n, "gt_occluded": gt_occ, "gt_occluded_outside_frame": gt_out,
            "called_visible_while_occluded": int(len(cat(false_vis_out))),
            "false_visible_truth_px_outside_p25_50_75": _pct(cat(false_vis_out), [25, 50, 75]),
            "false_visible_score_p10_50_90": _pct(cat(false_vis_score), [10, 50, 90]),
            "false_visible_prediction_px_inside_frame_p25_50_75": _pct(cat(false_vis_inside), [25, 50, 75]),
            "called_occluded_while_visible": int(len(fo_err)),
            "false_occluded_within_1px": int((fo_err <= 1).sum()),
            "false_occluded_score_p10_50_90": _pct(cat(false_occ_score), [10, 50, 90]),
            "false_occluded_truth_px_to_edge_p25_50_75": _pct(cat(false_occ_edge), [25, 50, 75]),
            "visible_median_error_px": round(float(np.median(e)), 3), "visible_within_1px": round(float((e <= 1).mean()), 3)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--set", required=True, help="a labeled set (TAP-Vid pickle)")
    p.add_argument("--clips", type=int, default=None)
    p.add_argument("--checkpoint", default="bundled:ego-robust")
    p.add_argument("--no-refine", action="store_true")
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    clips = load_tapvid(args.set, size=None)[: args.clips]
    tracker = Tracker(load_model(args.checkpoint)[0], refine=None if args.no_refine else "zncc", window=16,
                      decode="motion")
    scores: list[np.ndarray | None] = []

    def ours(video, queries):
        r = tracker.track(video, queries, online=False)
        scores.append(r.score)
        return r.tracks, r.visible

    out = {}
    for name, predict in (("lucas-kanade", lucas_kanade_predictor()), ("tracker", ours)):
        res = evaluate_labeled(clips, predict)
        preds = [dict(pr, score=s) for pr, s in zip(res["predictions"], scores)] if name == "tracker" else res["predictions"]
        m = res["metrics"]
        out[name] = {k: round(100 * m[k], 1) for k in ("average_jaccard", "average_pts_within_thresh",
                                                       "occlusion_accuracy")} | breakdown(clips, preds)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
