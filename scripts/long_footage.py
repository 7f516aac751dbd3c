#!/usr/bin/env python
"""Why the bundled model's tracks jump and drift on long footage, and what the long-video options change.

    python scripts/long_footage.py modes --videos DIR/pillow.mp4 DIR/backpack.mp4 ...
    python scripts/long_footage.py growth --set outputs/camera/sets/clean_96.pkl
    python scripts/long_footage.py table --sets outputs/camera/sets/clean_96.pkl outputs/camera/sets/all.pkl ...
    python scripts/long_footage.py still --videos DIR/apple.mp4 DIR/cat.mp4 ... --settings motion+win16

* modes: the model offline on each video (an 8 x 8 grid at frame 0, frames at --max-side); of the frame-to-frame
  moves of 3 px or more, the axis-aligned ones (the smaller coordinate change under 15 % of the larger). For
  each, on the axis that jumped: the softmax mass within +-8 bins of the new position on the frame before
  (a second mode already there) and of the old position on the frame after (the old mode still there), and
  how broad the axis's distribution is (mass within +-8 bins of its argmax) early and late in the clip.
* growth: on a labeled set, the median error (px of the set's frames) and the share within 4 px per block of
  16 frames, for each tracker setting: how the error grows past the training clip length.
* table: AJ / δavg / OA per labeled set and tracker setting (official decoding, decode="motion", windows, the
  forget-gate clip, refinement), all with `model.Tracker` offline as `bootstap eval` runs it.
* still: each video's first frame (at --max-side) repeated --length times, so nothing moves: the median distance
  of an 8 x 8 grid from where it started, at frames 8, 16, 32, 64 and the last (px of that frame, and model px),
  for each tracker setting. A tracker that holds still scores 0.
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
from bootstap.evaluation.baselines import lucas_kanade_predictor, static_predictor  # noqa: E402
from bootstap.evaluation.labeled import evaluate_labeled  # noqa: E402
from bootstap.evaluation.long_footage import ALIGNED_MIN_MOVE, ALIGNED_RATIO, moves  # noqa: E402
from model.frames import model_frames, queries_to_model, tracks_from_model  # noqa: E402
from model.points import grid_points  # noqa: E402
from model.refine import RefineConfig  # noqa: E402
from model.tracker import Tracker  # noqa: E402
from model.weights import load_model  # noqa: E402

# name -> (Tracker keyword arguments, model overrides)
SETTINGS = {
    "axis": ({"decode": "axis"}, {}),
    "motion": ({"decode": "motion"}, {}),
    "axis+win16": ({"decode": "axis", "window": 16}, {}),
    "motion+win16": ({"decode": "motion", "window": 16}, {}),
    "motion+win8": ({"decode": "motion", "window": 8}, {}),
    "motion+win24": ({"decode": "motion", "window": 24}, {}),
    "axis+fgclip": ({"decode": "axis"}, {"forget_gate_clip": (0.0, 0.1)}),
    "motion+fgclip": ({"decode": "motion"}, {"forget_gate_clip": (0.0, 0.1)}),
    "motion+win16+fgclip": ({"decode": "motion", "window": 16}, {"forget_gate_clip": (0.0, 0.1)}),
    "axis+zncc": ({"decode": "axis", "refine": "zncc"}, {}),
    "motion+zncc": ({"decode": "motion", "refine": "zncc"}, {}),
    "axis+win16+zncc": ({"decode": "axis", "window": 16, "refine": "zncc"}, {}),
    "motion+win16+zncc": ({"decode": "motion", "window": 16, "refine": "zncc"}, {}),
    # the refinement without its strong-match rule (RefineConfig.visible_above=None: the network's call stands)
    "motion+win16+zncc-netvis": ({"decode": "motion", "window": 16,
                                  "refine": RefineConfig(kind="zncc", visible_above=None)}, {}),
    # the refinement whose matches stay inside the frame (RefineConfig.min_overlap=None: before session 12)
    "motion+win16+zncc-inside": ({"decode": "motion", "window": 16,
                                  "refine": RefineConfig(kind="zncc", min_overlap=None)}, {}),
}


def predictor(checkpoint: str, name: str):
    if name == "static":
        return static_predictor
    if name == "lucas-kanade":
        return lucas_kanade_predictor()
    kw, overrides = SETTINGS[name]
    tracker = Tracker(load_model(checkpoint, **overrides)[0], **kw)

    def predict(video, queries):
        r = tracker.track(video, queries, online=False)
        return r.tracks, r.visible

    return predict


def _mass(p: np.ndarray, centre: np.ndarray, w: float = 8.0) -> np.ndarray:
    """Softmax mass within w bins of centre: p [N, n], centre [N] (bin coordinates) -> [N]."""
    i = np.arange(p.shape[-1]) + 0.5
    return (p * (np.abs(i[None] - centre[:, None]) <= w)).sum(-1)


def _share(hit: np.ndarray, of: np.ndarray) -> float:
    return float(hit[of].mean()) if of.any() else float("nan")


def modes(videos: list[str], checkpoint: str, max_side: int, grid: int) -> dict:
    from bootstap.data.media.video_streams import read_video

    model, _ = load_model(checkpoint)
    model.eval()
    out = {}
    for path in videos:
        frames, _ = read_video(path, max_side=max_side)
        size = frames.shape[1:3]
        q = grid_points(size, grid, margin=0.1 * min(size))
        qm = torch.from_numpy(queries_to_model(q, size, model.image_size))[None]
        with torch.inference_mode():
            tracks, logits, _, _ = model(model_frames(frames, model.image_size, "cpu")[None], qm, None)
        by = model.num_bins[0]
        p = torch.softmax(logits[0].float().reshape(*logits.shape[1:3], 2, by) * 0.5, -1).numpy()  # T, Q, 2, n
        bins = (tracks[0] / tracks.new_tensor(model.bin_size)).numpy()  # T, Q, 2 (y, x)
        xy = tracks_from_model(tracks[0].numpy(), size, model.image_size).transpose(1, 0, 2)  # Q, T, 2 (x, y)
        step, _ = moves(xy, np.ones(xy.shape[:2], bool))
        ax, ay = np.abs(step[..., 0]), np.abs(step[..., 1])
        moving = np.hypot(ax, ay) >= ALIGNED_MIN_MOVE
        aligned = moving & (np.minimum(ax, ay) < ALIGNED_RATIO * np.maximum(ax, ay))  # as the report counts them
        qi, ti = np.nonzero(aligned)
        d = np.diff(xy, axis=1)[qi, ti]
        axis = np.where(np.abs(d[:, 0]) > np.abs(d[:, 1]), 1, 0)  # the model axis that jumped: x is model axis 1
        old, new = bins[ti, qi, axis], bins[ti + 1, qi, axis]
        before, after = p[ti, qi, axis], p[ti + 1, qi, axis]
        new_before, old_after = _mass(before, new), _mass(after, old)
        am = p.argmax(-1) + 0.5  # T, Q, 2
        breadth = _mass(p.reshape(-1, by), am.reshape(-1)).reshape(p.shape[:3])
        t = len(frames)
        out[f"{Path(path).name} ({t} frames)"] = {
            "moves_3px": int(moving.sum()), "aligned_share": float(aligned.sum() / max(moving.sum(), 1)),
            "median_jump_px": float(np.median(np.abs(d).max(-1))) if len(d) else float("nan"),
            "median_jump_bins": float(np.median(np.abs(new - old))) if len(d) else float("nan"),
            "new_mode_before_ge_5pct": float((new_before >= 0.05).mean()) if len(d) else float("nan"),
            "old_mode_after_ge_5pct": float((old_after >= 0.05).mean()) if len(d) else float("nan"),
            "median_new_mass_before": float(np.median(new_before)) if len(d) else float("nan"),
            "median_old_mass_after": float(np.median(old_after)) if len(d) else float("nan"),
            # jumps longer than the two +-8-bin windows: the masses cannot share bins
            "jumps_over_16_bins": float((np.abs(new - old) > 16).mean()) if len(d) else float("nan"),
            "far_new_mode_before_ge_5pct": _share(new_before >= 0.05, np.abs(new - old) > 16),
            "far_old_mode_after_ge_5pct": _share(old_after >= 0.05, np.abs(new - old) > 16),
            "mass_near_argmax_first16": float(np.median(breadth[1:16])),
            "mass_near_argmax_last_third": float(np.median(breadth[2 * t // 3:])),
        }
    return out


def growth(set_path: str, checkpoint: str, names: list[str], block: int = 16) -> dict:
    clips = load_tapvid(set_path, size=None)
    out = {}
    for name in names:
        res = evaluate_labeled(clips, predictor(checkpoint, name))
        errs: dict[int, list[np.ndarray]] = {}
        for clip, pred in zip(clips, res["predictions"]):
            e = np.linalg.norm(pred["tracks"] - clip.tracks, axis=-1)  # Q, T
            tq = np.asarray(clip.query_points)[:, 0].astype(int)
            t = np.arange(e.shape[1])
            ok = ~np.asarray(clip.occluded, bool) & (t[None] > tq[:, None])
            for b in range(0, e.shape[1], block):
                errs.setdefault(b, []).append(e[:, b:b + block][ok[:, b:b + block]])
        out[name] = {f"{b}-{b + block - 1}": {"median_px": float(np.median(np.concatenate(v))),
                                              "within_4px": float((np.concatenate(v) <= 4).mean())}
                     for b, v in sorted(errs.items())}
    return out


def still(videos: list[str], checkpoint: str, names: list[str], max_side: int, grid: int, length: int) -> dict:
    from bootstap.data.media.video_streams import decode_frames, probe
    from bootstap.data.core.sampling import resize_max_side

    out = {}
    trackers = {name: predictor(checkpoint, name) for name in names}  # each model loaded once
    model_side = max(load_model(checkpoint)[0].image_size)
    for v in videos:
        frame = resize_max_side(decode_frames(probe(v), np.array([0]))[0], max_side)
        video = np.repeat(frame[None], length, 0)
        queries = grid_points(video.shape[1:3], grid, margin=0.1 * min(video.shape[1:3]))
        per_model_px = model_side / max(video.shape[1:3])
        for name, predict in trackers.items():
            tracks, _ = predict(video, queries)
            err = np.linalg.norm(tracks - queries[:, None, 1:], axis=-1)
            at = {t: float(np.median(err[:, t])) for t in (8, 16, 32, 64, length - 1) if t < length}
            out.setdefault(Path(v).name, {})[name] = {"px": at, "model_px": {t: d * per_model_px for t, d in at.items()}}
            print(Path(v).name, name, " ".join(f"{t}:{d:.1f}" for t, d in at.items()), flush=True)
    return out


def table(sets: list[str], checkpoint: str, names: list[str], max_videos: int | None) -> dict:
    out = {}
    for s in sets:
        clips = load_tapvid(s, size=None)[:max_videos]
        for name in names:
            m = evaluate_labeled(clips, predictor(checkpoint, name))["metrics"]
            out.setdefault(Path(s).stem, {})[name] = {k: 100 * m[k] for k in
                                                      ("average_jaccard", "average_pts_within_thresh",
                                                       "occlusion_accuracy")}
            print(Path(s).stem, name, " ".join(f"{v:.1f}" for v in out[Path(s).stem][name].values()), flush=True)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("what", choices=["modes", "growth", "table", "still"])
    p.add_argument("--videos", nargs="+", default=[])
    p.add_argument("--set", default=None)
    p.add_argument("--sets", nargs="+", default=[])
    p.add_argument("--checkpoint", default="bundled:ego-robust")
    p.add_argument("--settings", default="static,axis,motion,axis+win16,motion+win16,axis+fgclip",
                   help=f"comma list of: static, lucas-kanade, {', '.join(SETTINGS)}")
    p.add_argument("--max-side", type=int, default=480)
    p.add_argument("--grid", type=int, default=8)
    p.add_argument("--max-videos", type=int, default=None)
    p.add_argument("--length", type=int, default=99, help="still: frames of the still clip")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    names = args.settings.split(",")
    unknown = [n for n in names if n not in ("static", "lucas-kanade") and n not in SETTINGS]
    if unknown:
        p.error(f"unknown setting(s) {unknown}; choose from static, lucas-kanade, {', '.join(SETTINGS)}")
    if args.what == "modes":
        res = modes(args.videos, args.checkpoint, args.max_side, args.grid)
    elif args.what == "growth":
        res = growth(args.set, args.checkpoint, names)
    elif args.what == "still":
        res = still(args.videos, args.checkpoint, names, args.max_side, args.grid, args.length)
    else:
        res = table(args.sets, args.checkpoint, names, args.max_videos)
    print(json.dumps(res, indent=1))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
