#!/usr/bin/env python
"""Write the labeled real-texture evaluation set (TAP-Vid DAVIS-layout pickle).

Real frames of held-out videos are moved by known camera and layer motions
(bootstap/data/labeled/real_texture.py), so the tracks are exact. Clip i uses seed i (with ``--seed``
as the base seed), so the set is reproducible. The footage is read in place and never copied
into the repository; the pickle goes under outputs/ (git-ignored).

  python scripts/make_real_texture_set.py --videos /data/videos/backpack.mp4 /data/videos/apple.mp4 --num 20
  python -c "from bootstap.data.labeled.tapvid import load_tapvid; print(len(load_tapvid('outputs/real_texture/real_texture.pkl')))"

Camera nuisances (``--nuisance``, augment.nuisance at the set's size, drawn from their own seed so the
geometry and tracks are those of the clean set): clean, blur (motion blur of the camera path), noise,
jpeg, drift (exposure and contrast drifting over the clip), all (every one of them, plus gamma and
white-balance drift).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bootstap.data.labeled.real_texture import RealTextureConfig, clip_stats, load_frame_pool, make_real_texture_clip  # noqa: E402
from bootstap.data.labeled.tapvid import write_tapvid_pickle  # noqa: E402
from bootstap.evaluation.conditions import MOTION_BLUR, NUISANCES  # noqa: E402
from augment import sample_nuisance  # noqa: E402

import numpy as np  # noqa: E402

def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--videos", nargs="+", required=True,
                   help="held-out videos (relative paths are from the repo root)")
    p.add_argument("--out", default="outputs/real_texture/real_texture.pkl", help="output pickle (repo-relative)")
    p.add_argument("--num", type=int, default=20, help="clips")
    p.add_argument("--length", type=int, default=24, help="frames per clip")
    p.add_argument("--size", type=int, nargs=2, default=(256, 256), metavar=("H", "W"))
    p.add_argument("--points", type=int, default=128, help="tracks per clip")
    p.add_argument("--layers", type=int, nargs=2, default=(1, 3), metavar=("LO", "HI"),
                   help="pasted layers per clip, drawn in [LO, HI]")
    p.add_argument("--motion-scale", type=float, default=1.0)
    p.add_argument("--affine-camera", action="store_true", help="no perspective tilt of the background")
    p.add_argument("--frames-per-video", type=int, default=16, help="evenly spaced frames sampled per video")
    p.add_argument("--max-side", type=int, default=960, help="cap on the sampled frames' longer side")
    p.add_argument("--seed", type=int, default=0, help="base seed (clip i uses seed i on top of it)")
    p.add_argument("--nuisance", choices=sorted(NUISANCES), default="clean",
                   help="camera conditions of the clips (see the module docstring)")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    cv2.setNumThreads(1)
    videos = [p if p.is_absolute() else REPO / p for p in map(Path, args.videos)]
    missing = [str(p) for p in videos if not p.is_file()]
    if missing:
        print(f"error: held-out video(s) not found: {', '.join(missing)} (pass --videos PATH ...)", file=sys.stderr)
        return 2
    cfg = RealTextureConfig(size=tuple(args.size), length=args.length, num_layers=tuple(args.layers),
                            num_points=args.points, motion_scale=args.motion_scale,
                            projective_camera=not args.affine_camera, seed=args.seed,
                            motion_blur=args.nuisance in MOTION_BLUR)
    t0 = time.time()
    try:
        pool, groups = load_frame_pool(videos, args.frames_per_video, args.max_side)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    clips = [make_real_texture_clip(pool, cfg, i, groups=groups, name=f"real_texture_{i:04d}") for i in range(args.num)]
    nuisance = NUISANCES[args.nuisance]
    if nuisance.enabled:
        for i, c in enumerate(clips):
            rng = np.random.default_rng([args.seed, i, 4099])  # the nuisance stream, apart from the geometry's
            c.video = sample_nuisance(rng, nuisance, len(c.video)).render(c.video)
    out = Path(args.out) if Path(args.out).is_absolute() else REPO / args.out
    write_tapvid_pickle(out, clips, layout="davis")
    s = clip_stats(clips)
    per_video = ", ".join(f"{p.name}: {groups.count(g)}" for g, p in enumerate(videos))
    print(f"frame pool: {len(pool)} frames ({per_video})")
    print(f"wrote {out} ({out.stat().st_size / 2**20:.1f} MiB) in {time.time() - t0:.1f} s")
    print(f"nuisance: {args.nuisance}")
    print(f"clips: {s['clips']}  frames: {cfg.length}x{cfg.size[0]}x{cfg.size[1]}  layers: {args.layers[0]}-{args.layers[1]}"
          f"  points: {s['points']} ({s['points'] / max(s['clips'], 1):.1f}/clip)")
    print(f"visible fraction: {s['visible_fraction']:.3f}  mean motion: {s['mean_motion_px']:.2f} px/frame"
          f"  (p95 {s['p95_motion_px']:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
