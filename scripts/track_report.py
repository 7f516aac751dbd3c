#!/usr/bin/env python
"""How trackers behave on real footage without labels: do the tracks follow the camera, and do they jump?

For every video, an n x n grid of points at frame 0 is tracked through the first ``--frames`` frames
(decoded at ``--max-side``) by each checkpoint, by the static baseline and by OpenCV's Lucas-Kanade
(a strong reference for camera motion on textured footage). Per tracker and video it reports:

* **axis-only share**: of the frame-to-frame moves of visible points that are at least ``--min-move``
  px long, the share that change only one coordinate (the other moves by less than ``--eps`` px).
  Real camera motion almost never does that; a coordinate head whose x or y argmax jumps between
  bins does (the axis-aligned jumps seen in docs/results.md §1.2).
* **median distance to Lucas-Kanade** (px) over frames where both call the point visible, and the
  share of points still visible at the last frame.
* **late in the clip** (the last third of the frames): the axis-only share there, and the **border pile-up**:
  the share of visible track points within ``--border`` px of the image edge (Lucas-Kanade beside it: what
  the footage itself puts there).

``--boomerang`` plays each video forward and then backward (frames 0..n-1, n-2..0), so short real videos
give clips of 100 frames or more whose camera comes back.

  python scripts/track_report.py --videos /data/a.mp4 /data/b.mp4 --checkpoints model/weights/ego-small.pt
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bootstap.data.media.video_streams import read_video  # noqa: E402
from bootstap.evaluation.baselines import lucas_kanade_predictor, static_predictor  # noqa: E402
from bootstap.evaluation.predictor import model_predictor  # noqa: E402
from model.tracker import grid_points  # noqa: E402


def axis_only_share(tracks: np.ndarray, visible: np.ndarray, min_move: float, eps: float) -> tuple[float, int]:
    """(share of moves >= min_move px that change one coordinate only, number of such moves)."""
    d = np.diff(tracks, axis=1)  # [Q, T-1, 2]
    both = visible[:, 1:] & visible[:, :-1]
    size = np.hypot(d[..., 0], d[..., 1])
    moving = both & (size >= min_move)
    one_axis = (np.abs(d[..., 0]) < eps) | (np.abs(d[..., 1]) < eps)
    n = int(moving.sum())
    return (float((one_axis & moving).sum() / n) if n else float("nan")), n


def border_share(tracks: np.ndarray, visible: np.ndarray, size: tuple[int, int], border: float) -> float:
    """Share of visible points within `border` px of the edge of an image of `size` (H, W)."""
    h, w = size
    x, y = tracks[..., 0], tracks[..., 1]
    near = (x < border) | (y < border) | (x > w - border) | (y > h - border)
    return float(near[visible].mean()) if visible.any() else float("nan")


def report(video: np.ndarray, predictors: dict, grid: int, min_move: float, eps: float,
           border: float = 2.0) -> dict[str, dict]:
    queries = grid_points(video.shape[1:3], grid, margin=0.1 * min(video.shape[1:3]))
    out = {}
    lk_tracks, lk_vis = predictors["lucas-kanade"](video, queries)
    for name, predict in predictors.items():
        tracks, vis = (lk_tracks, lk_vis) if name == "lucas-kanade" else predict(video, queries)
        share, n = axis_only_share(tracks, vis, min_move, eps)
        both = vis & lk_vis
        dist = np.hypot(*(tracks - lk_tracks).transpose(2, 0, 1))[both]
        out[name] = {"axis_only_share": share, "moves": n,
                     "median_px_to_lk": float(np.median(dist)) if dist.size else float("nan"),
                     "visible_at_end": float(vis[:, -1].mean()),
                     "mean_move_px": float(np.hypot(*np.diff(tracks, axis=1).transpose(2, 0, 1))[
                         vis[:, 1:] & vis[:, :-1]].mean())}
        late = slice(2 * video.shape[0] // 3, None)
        out[name]["late_axis_only_share"] = axis_only_share(tracks[:, late], vis[:, late], min_move, eps)[0]
        out[name]["late_border_share"] = border_share(tracks[:, late], vis[:, late], video.shape[1:3], border)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--videos", nargs="+", required=True)
    p.add_argument("--checkpoints", nargs="+", default=[], help="TAPNext checkpoints (any format load_checkpoint reads)")
    p.add_argument("--frames", type=int, default=48)
    p.add_argument("--max-side", type=int, default=256)
    p.add_argument("--grid", type=int, default=8)
    p.add_argument("--min-move", type=float, default=0.5, help="px: shorter moves are not counted")
    p.add_argument("--eps", type=float, default=0.05, help="px: a coordinate that moves less did not change")
    p.add_argument("--border", type=float, default=2.0, help="px: a point this close to the edge is at the border")
    p.add_argument("--boomerang", action="store_true", help="each video forward then backward")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    from model.checkpoint import load_checkpoint

    predictors = {"lucas-kanade": lucas_kanade_predictor(), "static": static_predictor}
    for ck in args.checkpoints:
        predictors[Path(ck).stem] = model_predictor(load_checkpoint(ck))
    rows = {}
    for path in args.videos:
        frames, _ = read_video(path, max_side=args.max_side)
        if args.boomerang:
            frames = np.concatenate([frames, frames[-2::-1]])
        clip = frames[: args.frames]
        rows[f"{Path(path).name} ({len(clip)} frames)"] = report(clip, predictors, args.grid, args.min_move, args.eps,
                                                                 args.border)
    print("| video | tracker | axis-only moves % | late axis-only % | late at border % | moves counted | "
          "median px to LK | visible at end % | mean move px |")
    print("|---|---|---|---|---|---|---|---|---|")
    for video, per in rows.items():
        for name, r in per.items():
            print(f"| {video} | {name} | {100 * r['axis_only_share']:.1f} | {100 * r['late_axis_only_share']:.1f} | "
                  f"{100 * r['late_border_share']:.1f} | {r['moves']} | {r['median_px_to_lk']:.2f} | "
                  f"{100 * r['visible_at_end']:.0f} | {r['mean_move_px']:.2f} |")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
