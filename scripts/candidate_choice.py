#!/usr/bin/env python
"""More than one candidate per frame: does a per-frame choice by match score beat the single refined tracker?

On labeled sets (TAP-Vid pickles with exact tracks), per clip:
- `refined`: the network's tracks refined at full resolution (`model.Tracker(refine="zncc")`, offline);
- `lk`: OpenCV's pyramidal Lucas-Kanade from the query point (the evaluation baseline);
- `choice`: per frame, whichever of the two matches the query's template better (the ZNCC score of
  `model.refine`, taken at each candidate's point on the same 256-px frames); visibility is the network's.

    python scripts/candidate_choice.py --checkpoint bundled:ego-small --sets outputs/camera/sets/all.pkl ...

Prints AJ / δavg / OA (×100) per set and method, and the share of frames where `choice` took Lucas-Kanade.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bootstap.evaluation.baselines import lucas_kanade_predictor  # noqa: E402
from bootstap.evaluation.labeled import evaluate_labeled  # noqa: E402
from model.refine import RefineConfig, refine_size, refine_view  # noqa: E402
from model.refine.zncc import _grid, _normalize, _sample  # noqa: E402


def match_scores(frames: np.ndarray, points: np.ndarray, queries: np.ndarray, cfg: RefineConfig) -> np.ndarray:
    """ZNCC [Q, T] of the patch at points [Q, T, 2] (x, y px of frames) against each query's template."""
    h, w = frames.shape[1:3]
    rh, rw = refine_size((h, w), cfg.size)
    s = torch.tensor([rw / w, rh / h], dtype=torch.float32)
    gray = torch.from_numpy(refine_view(frames, cfg.size)).float()  # [T, h, w]
    off = _grid(cfg.template, None)
    tq = queries[:, 0].round().astype(int)
    q_xy = torch.tensor(queries[:, 1:], dtype=torch.float32) * s
    tmpl = torch.stack([_normalize(_sample(gray[t:t + 1], q_xy[None, i:i + 1], off))[0][0, 0]
                        for i, t in enumerate(tq)])  # [Q, K]
    pts = torch.tensor(points, dtype=torch.float32) * s  # [Q, T, 2]
    z, _ = _normalize(_sample(gray, pts.transpose(0, 1), off))  # [T, Q, K]
    return (z * tmpl[None]).sum(-1).T.numpy()


class Choice:
    def __init__(self, tracker, cfg: RefineConfig):
        self.tracker, self.cfg, self.lk = tracker, cfg, lucas_kanade_predictor()
        self.took_lk: list[float] = []

    def __call__(self, video: np.ndarray, queries: np.ndarray):
        r = self.tracker.track(video, queries, online=False)
        lk_tracks, _ = self.lk(video, queries)
        s_lk = match_scores(video, lk_tracks, queries, self.cfg)
        use_lk = np.nan_to_num(s_lk, nan=-2.0) > r.score
        self.took_lk.append(float(use_lk.mean()))
        return np.where(use_lk[..., None], lk_tracks, r.tracks), r.visible


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="bundled:ego-small")
    p.add_argument("--sets", nargs="+", required=True, type=Path)
    p.add_argument("--max-clips", type=int, default=None)
    args = p.parse_args(argv)

    import itertools

    from bootstap.data.labeled.tapvid import iter_tapvid
    from model.tracker import Tracker
    from model.weights import load_model

    model, _ = load_model(args.checkpoint)
    cfg = RefineConfig(kind="zncc")
    refined = Tracker(model, refine=cfg)
    print("| set | refined AJ / δavg / OA | Lucas-Kanade | per-frame choice | frames taken from LK |")
    print("|---|---|---|---|---|")
    for path in args.sets:
        clips = list(itertools.islice(iter_tapvid(path, query_mode="first"), args.max_clips))
        choice = Choice(refined, cfg)
        cells = []
        for predict in (lambda v, q: (lambda r: (r.tracks, r.visible))(refined.track(v, q, online=False)),
                        lucas_kanade_predictor(), choice):
            m = evaluate_labeled(clips, predict, query_mode="first")["metrics"]
            cells.append(" / ".join(f"{100 * m[k]:.1f}" for k in
                                    ("average_jaccard", "average_pts_within_thresh", "occlusion_accuracy")))
        print(f"| {path.stem} | {cells[0]} | {cells[1]} | {cells[2]} | {100 * np.mean(choice.took_lk):.0f} % |",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
