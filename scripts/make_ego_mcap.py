#!/usr/bin/env python
"""Write an MCAP robot log of real frames seen through a moving camera (ROS 2 CompressedImage, JPEG).

Each camera topic holds one camera-only real-texture clip (`bootstap/data/labeled/real_texture.py` with no layers):
a real photograph of one of ``--videos`` under a smooth pan / roll / zoom / tilt path, i.e. what a
wrist or head camera sees moving through a static scene. It feeds `bootstap train 'data.real=[log.mcap]'`
in the adaptation experiment, so the MCAP path is part of it. The footage is read in place; the log
goes where ``--out`` says (outputs/ is git-ignored).

  python scripts/make_ego_mcap.py --videos /data/a.mp4 /data/b.mp4 --out outputs/ego/ego.mcap

``--nuisance NAME`` records the clips as a camera with those conditions would (bootstap.evaluation.conditions:
drift, noise, JPEG, motion blur, ...). Beside the log, ``<log>.truth.npz`` holds its hidden ground truth
(bootstap.train.run.audit.Truth): per topic the homographies that take the scene plane to each frame, so the
exact track of any point is known. The trainer reads it only for the pseudo-label audit (data.audit), never
for a loss.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from augment import sample_nuisance  # noqa: E402
from bootstap.data.labeled.real_texture import RealTextureConfig, build_real_scene, load_frame_pool, render_scene, to_uint8  # noqa: E402
from bootstap.evaluation.conditions import MOTION_BLUR, NUISANCES  # noqa: E402
from bootstap.train.run.audit import Truth  # noqa: E402

HEADER = ("================================================================================\n"
          "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
          "================================================================================\n"
          "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n")
COMPRESSED = "std_msgs/Header header\nstring format\nuint8[] data\n" + HEADER
NS = 1_000_000_000


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--videos", nargs="+", required=True, help="videos whose frames become the scenes")
    p.add_argument("--out", required=True, help="output .mcap")
    p.add_argument("--cameras", type=int, default=4, help="camera topics /camera_<i>/image_raw/compressed, one sweep each")
    p.add_argument("--frames", type=int, default=96, help="frames per camera")
    p.add_argument("--size", type=int, nargs=2, default=(240, 320), metavar=("H", "W"))
    p.add_argument("--fps", type=float, default=15.0)
    p.add_argument("--seed", type=int, default=100)
    p.add_argument("--nuisance", choices=sorted(NUISANCES), default="clean", help="camera conditions of the recording")
    p.add_argument("--motion-scale", type=float, default=1.0)
    p.add_argument("--quality", type=int, default=90, help="JPEG quality of the messages")
    args = p.parse_args(argv)
    from mcap_ros2.writer import Writer

    missing = [v for v in args.videos if not Path(v).is_file()]
    if missing:
        print(f"make_ego_mcap: not found: {', '.join(missing)}", file=sys.stderr)
        return 2
    pool, groups = load_frame_pool(args.videos, frames_per_video=8, max_side=640)
    cfg = RealTextureConfig(size=tuple(args.size), length=args.frames, num_layers=0, num_points=8, seed=args.seed,
                            motion_scale=args.motion_scale, motion_blur=args.nuisance in MOTION_BLUR)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    t0, dt, n = 1_700_000_000 * NS, int(NS / args.fps), 0
    scenes = [build_real_scene(pool, cfg, r, groups=groups) for r in range(args.cameras)]
    videos = [to_uint8(render_scene(scene, cfg)) for scene in scenes]
    nuisance = NUISANCES[args.nuisance]
    if nuisance.enabled:  # one stream per camera, apart from the geometry's
        videos = [sample_nuisance(np.random.default_rng([args.seed, r, 4099]), nuisance, len(v)).render(v)
                  for r, v in enumerate(videos)]
    topics = [f"/camera_{cam}/image_raw/compressed" for cam in range(args.cameras)]
    with open(out, "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED)
        for k in range(args.frames):  # interleaved by time, as a recorder writes them
            t = t0 + k * dt
            for cam, video in enumerate(videos):
                ok, jpg = cv2.imencode(".jpg", np.ascontiguousarray(video[k][..., ::-1]),
                                       [cv2.IMWRITE_JPEG_QUALITY, args.quality])
                if not ok:
                    raise RuntimeError("JPEG encoding failed")
                msg = {"header": {"stamp": {"sec": t // NS, "nanosec": t % NS}, "frame_id": f"camera_{cam}"},
                       "format": "jpeg", "data": jpg.tobytes()}
                w.write_message(topics[cam], schema, msg, log_time=t, publish_time=t, sequence=n)
                n += 1
        w.finish()
    frames = np.arange(args.frames, dtype=np.float64)
    truth = Truth(log=out.name, size=tuple(args.size), topics=topics,
                  homographies=[scene.background.matrices(frames) for scene in scenes])
    truth.save(Truth.path_for(out))
    print(f"wrote {out}: {args.cameras} camera topics x {args.frames} frames ({args.size[1]}x{args.size[0]}, "
          f"{args.fps:g} fps, {args.nuisance}); ground truth {Truth.path_for(out).name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
