"""Clips per second per data worker, for every data source (one process, 1 cv2/torch thread).

    python bench/data_bench.py            # table
    python bench/data_bench.py --json     # one JSON object per row, then nothing else

Inputs: the .mp4 files of `--videos DIR` when given, else five synthetic mp4s. Image folders (png, jpg), tar shards (via `bootstap ingest`) and an
MCAP file (ROS 2 sensor_msgs/CompressedImage, JPEG) are made from the same frames in a temp
folder before timing. Real-video rows cut T=48 clips capped at max_side=256; the generator rows
render at the stated size. The first clip of each source (probing, indexing) is timed apart
("first_s") and not counted in the rate. PyAV keeps its default decoder threading.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import cv2

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bootstap.data.labeled.synthetic import SyntheticConfig, SyntheticRealSource, SyntheticSource, generate_video, target_domain_config  # noqa: E402
from bootstap.data.core.types import ClipSampling  # noqa: E402
from bootstap.data.media.video import VideoClipSource  # noqa: E402
from bootstap.data.media.video_streams import read_video  # noqa: E402

REAL: Path | None = None  # --videos
T, SIDE = 48, 256


def single_thread() -> None:
    cv2.setNumThreads(1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def make_videos(tmp: Path) -> list[Path]:
    """The real footage, or five 640x480 synthetic mp4s of 120 frames when it is absent."""
    real = sorted(REAL.glob("*.mp4")) if REAL is not None and REAL.is_dir() else []
    if real:
        return real
    import av

    out = []
    for i in range(5):
        frames = generate_video(target_domain_config(480, 640, 120, motion_blur=False), [9, i])
        path = tmp / f"synthetic_{i}.mp4"
        with av.open(str(path), "w") as c:
            s = c.add_stream("libx264", rate=30)
            s.width, s.height, s.pix_fmt = 640, 480, "yuv420p"
            for f in frames:
                for p in s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                    c.mux(p)
            for p in s.encode():
                c.mux(p)
        out.append(path)
    return out


def make_folders(videos: list[Path], tmp: Path, ext: str) -> Path:
    root = tmp / f"frames_{ext}"
    for v in videos:
        frames, _ = read_video(v)
        d = root / v.stem
        d.mkdir(parents=True)
        for i, f in enumerate(frames):
            cv2.imwrite(str(d / f"{i:05d}.{ext}"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    return root


def make_shards(videos: list[Path], tmp: Path) -> Path | None:
    if importlib.util.find_spec("bootstap.data.store.shards") is None or importlib.util.find_spec("bootstap.data.intake.ingest") is None:
        return None
    from bootstap.data.intake.ingest import main as ingest

    out = tmp / "shards"
    with contextlib.redirect_stdout(sys.stderr):  # keep stdout clean for --json
            rc = ingest([*map(str, videos), "--out", str(out), "--clip-len", str(T), "--max-side", str(SIDE),
                     "--clips-per-shard", "4", "--workers", "1"])
    return out if rc == 0 and any(out.glob("*.tar")) else None


def make_mcap(videos: list[Path], tmp: Path) -> Path | None:
    if importlib.util.find_spec("bootstap.data.robot.mcap_source") is None:
        return None
    try:
        from mcap_ros2.writer import Writer
    except ImportError:
        return None
    sep = "=" * 80 + "\n"
    msgdef = ("std_msgs/Header header\nstring format\nuint8[] data\n" + sep + "MSG: std_msgs/Header\n"
              "builtin_interfaces/Time stamp\nstring frame_id\n" + sep + "MSG: builtin_interfaces/Time\n"
              "int32 sec\nuint32 nanosec\n")
    path = tmp / "cameras.mcap"
    t0 = 1_700_000_000 * 10**9
    with open(path, "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef("sensor_msgs/msg/CompressedImage", msgdef)
        for k, v in enumerate(videos):
            frames, ts = read_video(v)
            for i, (fr, t) in enumerate(zip(frames, ts)):
                ok, buf = cv2.imencode(".jpg", cv2.cvtColor(fr, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
                ns = t0 + int(round(t * 1e9))
                msg = {"header": {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": f"cam{k}"},
                       "format": "jpeg", "data": buf.tobytes()}
                w.write_message(f"/cam{k}/image/compressed", schema, msg, log_time=ns, publish_time=ns, sequence=i)
        w.finish()
    return path


def measure(name: str, build: Callable[[], Any], seconds: float, min_clips: int) -> dict[str, Any]:
    src = build()
    it = iter(src)
    t0 = time.perf_counter()
    first = next(it)
    first_s = time.perf_counter() - t0
    n, t1 = 0, time.perf_counter()
    while n < min_clips or time.perf_counter() - t1 < seconds:
        clip = next(it)
        n += 1
    dt = time.perf_counter() - t1
    video = getattr(clip, "frames", None)
    video = clip.video if video is None else video
    return {"source": name, "clips_per_s": n / dt, "frames_per_s": n * video.shape[0] / dt, "ms_per_clip": 1e3 * dt / n,
            "first_s": first_s, "clips": n, "shape": "x".join(map(str, video.shape)),
            "skipped": getattr(src, "skips").total if hasattr(src, "skips") else 0, "_first": first is not None}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--videos", type=Path, default=None, help="folder of real .mp4 footage (default: synthetic mp4s)")
    ap.add_argument("--json", action="store_true", help="print JSON lines instead of a table")
    ap.add_argument("--seconds", type=float, default=4.0, help="timing window per source (default 4 s)")
    ap.add_argument("--min-clips", type=int, default=3, help="clips timed at least (default 3)")
    args = ap.parse_args(argv)
    global REAL
    REAL = args.videos
    single_thread()
    s48 = ClipSampling(length=T, max_side=SIDE)
    rows = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        videos = make_videos(tmp)
        png, jpg = make_folders(videos, tmp, "png"), make_folders(videos, tmp, "jpg")
        shards, mcap = make_shards(videos, tmp), make_mcap(videos, tmp)
        benches: list[tuple[str, Callable[[], Any]]] = [
            ("video files (T48, <=256)", lambda: VideoClipSource(videos, s48)),
            ("video files (T48 @10fps, <=256)", lambda: VideoClipSource(videos, ClipSampling(length=T, fps=10, max_side=SIDE))),
            ("image folders png (T48, <=256)", lambda: VideoClipSource(png, s48)),
            ("image folders jpg (T48, <=256)", lambda: VideoClipSource(jpg, s48)),
            ("generator 64x64 T16", lambda: SyntheticSource(SyntheticConfig(height=64, width=64, length=16))),
            ("generator 256x256 T24", lambda: SyntheticSource(SyntheticConfig(length=24))),
            ("generator 256x256 T48", lambda: SyntheticSource(SyntheticConfig(length=48))),
            ("generator 256x256 T48 blur", lambda: SyntheticSource(SyntheticConfig(length=48, motion_blur=True))),
            ("target-domain real 256x256 T48", lambda: SyntheticRealSource(target_domain_config(256, 256, 48))),
        ]
        if shards is not None:
            from bootstap.data.store.shards import ShardClipSource

            benches.append(("tar shards (T48, <=256)", lambda: ShardClipSource(str(shards), ClipSampling(length=T))))
        if mcap is not None:
            from bootstap.data.robot.mcap_source import McapClipSource

            benches.append(("MCAP JPEG topics (T48, <=256)", lambda: McapClipSource(str(mcap), sampling=s48)))
        for name, build in benches:
            try:
                row = measure(name, build, args.seconds, args.min_clips)
            except Exception as e:  # a bench row must not hide the others
                row = {"source": name, "error": f"{type(e).__name__}: {e}"}
            row.pop("_first", None)
            rows.append(row)
            if args.json:
                print(json.dumps(row), flush=True)
    if not args.json:
        print(f"inputs: {'real footage ' + str(REAL.resolve()) if REAL is not None and REAL.is_dir() else 'synthetic mp4s'}; one process, 1 thread")
        print(f"{'source':34s} {'clips/s':>8s} {'frames/s':>9s} {'ms/clip':>8s} {'first s':>8s}  shape")
        for r in rows:
            if "error" in r:
                print(f"{r['source']:34s} ERROR {r['error']}")
            else:
                print(f"{r['source']:34s} {r['clips_per_s']:8.2f} {r['frames_per_s']:9.0f} {r['ms_per_clip']:8.1f} "
                      f"{r['first_s']:8.2f}  {r['shape']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
