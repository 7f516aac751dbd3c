"""What the full-resolution refinement (model.refine) costs, beside the same work without it, in one run.

- train: whole training steps of `experiment=finetune_ego augment=camera` (the bundled size: 64², width 128,
  2 real + 2 synthetic clips of 16 frames, 32 queries) with `pseudo_label.refine.kind=zncc`, and inside them
  the time spent in the refinement (`refine_tracks`, timed where it runs); the same steps without it, with
  the forward-backward check (`pseudo_label.fb_max=4`) and with the learned verifier (`pseudo_label.verifier`) beside.
- feed: a real batch made with and without the clean frames at 256 (the data side's time and the bytes added).
- track: `Tracker` online per frame, 64 points on a 368x480 video, with and without `refine="zncc"`, and with
  the refinement whose matches stay inside the frame (`min_overlap=None`) and with unsmoothed frames (`smooth=0`).
- command: the whole `bootstap track` (decode, track, write its four outputs) per frame, with and without --refine.

Variants alternate within each measure, so the machine's drift hits them alike; ratios come from one run.

    python bench/refine_bench.py --reps 10 --threads 1 --json bench/refine.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))
from costs import machine_info  # noqa: E402


def write_video(path: Path, t: int, h: int, w: int, seed: int = 0) -> None:
    """A textured plane under a slow camera pan and zoom, as mp4."""
    import av
    import cv2

    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.uniform(0, 255, (h * 2, w * 2, 3)).astype(np.float32), (0, 0), 3.0)
    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=15)
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        for i in range(t):
            z = 1.0 + 0.004 * i
            m = np.float32([[z, 0, -w / 2 + 1.3 * i], [0, z, -h / 2 + 0.7 * i]])
            f = cv2.warpAffine(tex, m, (w, h)).clip(0, 255).astype(np.uint8)
            for p in s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)


VARIANTS = {"none": ("none",), "zncc": ("zncc",), "zncc+fb": ("zncc", "pseudo_label.fb_max=4"),
            "zncc+verifier": ("zncc", "pseudo_label.verifier=bundled")}


def compose(video: Path, refine: str, *extra: str):
    from hydra import compose as hydra_compose, initialize_config_dir
    from omegaconf import OmegaConf

    from bootstap.train.train_config import register

    register()
    with initialize_config_dir(version_base="1.3", config_dir=str(REPO / "conf")):
        return OmegaConf.to_object(hydra_compose("train", [
            "experiment=finetune_ego", "model.checkpoint=bundled:ego-small", "augment=camera",
            f"data.real=[{video}]", f"pseudo_label.refine.kind={refine}", "pseudo_label.cycle_filter=false", *extra]))


class Timed:
    """Wraps refine_tracks where the pseudo-labels reach it (model.refine.tracking: refine_model_tracks, and the
    forward-backward check's chain) and adds up its time."""

    def __init__(self):
        import model.refine.tracking as z

        self.z, self.orig, self.total = z, z.refine_tracks, 0.0

        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return self.orig(*a, **k)
            finally:
                self.total += time.perf_counter() - t0

        z.refine_tracks = timed


def bench_train(video: Path, reps: int) -> dict:
    from bootstap.runtime.dist import DistInfo
    from bootstap.train.feed.batches import BatchMaker
    from bootstap.train.run.build import build_state
    from bootstap.train.step import StepConfig, train_step

    cfgs = {r: compose(video, *v) for r, v in VARIANTS.items()}
    state, _ = build_state(cfgs["zncc"], DistInfo(), torch.device("cpu"))
    size = state.student.image_size
    makers = {r: BatchMaker(cfgs[r].data, cfgs[r].augment, size, 2, 2, seed=0,
                            refine_side=256 if r != "none" else 0) for r in cfgs}
    steps = {r: StepConfig.from_conf(cfgs[r]) for r in cfgs}
    timer = Timed()
    out = {r: [] for r in cfgs}
    feed = {r: [] for r in cfgs}
    inside: dict[str, list[float]] = {}
    for i in range(reps + 1):
        for r in cfgs:
            t0 = time.perf_counter()
            batch = makers[r].next_batch()
            t1 = time.perf_counter()
            timer.total = 0.0
            train_step(state, [batch], steps[r])
            t2 = time.perf_counter()
            if i:  # the first round warms up
                out[r].append(t2 - t1)
                feed[r].append(t1 - t0)
                if r != "none":
                    inside.setdefault(r, []).append(timer.total)
    rb = makers["zncc"].next_batch().real
    med = {r: statistics.median(v) for r, v in out.items()}
    return {"step_s": med, "refine_s": {r: statistics.median(v) for r, v in inside.items()},
            "refine_share_of_step": {r: statistics.median(v) / med[r] for r, v in inside.items()},
            "step_ratio": {r: med[r] / med["none"] for r in inside},
            "feed_s": {r: statistics.median(v) for r, v in feed.items()},
            "refine_frames_bytes_per_clip": int(rb.refine_frames[0].numel()), "refine_frames_shape": list(rb.refine_frames.shape),
            "teacher_video_bytes_per_clip_uint8": int(rb.teacher_video[0].numel())}


def bench_track(video: Path, reps: int) -> dict:
    from model.tracker import Tracker, iter_video_frames
    from model.weights import load_model

    frames = np.stack(list(iter_video_frames(video)))
    model, _ = load_model("bundled:ego-robust")
    h, w = frames.shape[1:3]
    gy, gx = np.meshgrid(np.linspace(20, h - 20, 8), np.linspace(20, w - 20, 8), indexing="ij")
    q = np.stack([np.zeros(64), gx.ravel(), gy.ravel()], 1).astype(np.float32)
    from model.refine import RefineConfig

    # zncc-inside: the refinement whose matches stay inside the frame (min_overlap=None, before session 12);
    # zncc-unsmoothed: frames not smoothed before matching (smooth=0, before session 13)
    trackers = {"none": Tracker(model), "zncc": Tracker(model, refine="zncc"),
                "zncc-inside": Tracker(model, refine=RefineConfig(kind="zncc", min_overlap=None)),
                "zncc-unsmoothed": Tracker(model, refine=RefineConfig(kind="zncc", smooth=0.0))}
    times = {r: [] for r in trackers}
    for i in range(reps + 1):
        for r, tr in (trackers.items() if i % 2 else reversed(trackers.items())):  # ABBA: no order bias
            t0 = time.perf_counter()
            tr.track(frames, q, online=True)
            if i:
                times[r].append((time.perf_counter() - t0) / len(frames))
    med = {r: statistics.median(v) for r, v in times.items()}
    return {"ms_per_frame": {r: 1000 * v for r, v in med.items()}, "ratio": med["zncc"] / med["none"],
            "ratio_inside": med["zncc-inside"] / med["none"], "ratio_unsmoothed": med["zncc-unsmoothed"] / med["none"],
            "frames": len(frames), "size_hw": [h, w], "points": 64}


def bench_command(video: Path, reps: int) -> dict:
    """`bootstap track VIDEO` against `bootstap track VIDEO --refine`, in this process (no start-up): decoding,
    tracking the default grid online, and writing the npz, JSON, overlay video and contact sheet; per frame."""
    import contextlib
    import io

    from bootstap.cli.video.track_cmd import main as track_main
    from model.tracker import iter_video_frames

    n = sum(1 for _ in iter_video_frames(video))
    times = {"none": [], "zncc": []}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(reps + 1):
            for r in (times if i % 2 else reversed(times)):
                argv = [str(video), "--out", str(Path(tmp) / r)] + (["--refine"] if r == "zncc" else [])
                t0 = time.perf_counter()
                with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
                    assert track_main(argv) == 0, f"bootstap track {' '.join(argv)} failed"
                if i:
                    times[r].append((time.perf_counter() - t0) / n)
    med = {r: statistics.median(v) for r, v in times.items()}
    return {"ms_per_frame": {r: 1000 * v for r, v in med.items()}, "ratio": med["zncc"] / med["none"], "frames": n}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--reps", type=int, default=8)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--only", choices=["train", "track"], default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    res = {"machine": machine_info(), "threads": args.threads, "reps": args.reps}
    with tempfile.TemporaryDirectory() as tmp:
        clip = Path(tmp) / "plane_240x320.mp4"
        write_video(clip, 64, 240, 320)
        if args.only in (None, "train"):
            res["train"] = bench_train(clip, args.reps)
            print(json.dumps(res["train"], indent=1), flush=True)
        if args.only in (None, "track"):
            long = Path(tmp) / "plane_368x480.mp4"
            write_video(long, 48, 368, 480, seed=1)
            res["track"] = bench_track(long, max(2, args.reps // 2))
            print(json.dumps(res["track"], indent=1), flush=True)
            res["command"] = bench_command(long, max(2, args.reps // 2))
            print(json.dumps(res["command"], indent=1), flush=True)
    if args.json:
        args.json.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
