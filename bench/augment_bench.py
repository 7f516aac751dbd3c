"""Throughput of the student-view augmentation: 480x854 -> 256x256 warp + JPEG, T=48 frames.

    python bench/augment_bench.py [--clips 5] [--json]

CPU paths run with cv2 and torch limited to one thread, so the numbers are frames per second
per core. Paths: numpy/cv2 (the data-loader pipeline: ViewPipeline.apply), torch on CPU
(warp_video_torch + torchvision JPEG), and CUDA (batched warp_video_torch + nvjpeg) when
available. Each clip gets a fresh random view (default AugmentConfig), as in training.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout, installed or not
import augment as A  # noqa: E402

IN_SIZE = (480, 854)
T = 48


def make_video(rng: np.random.Generator) -> np.ndarray:
    """A natural-ish clip: smooth colour fields plus texture (JPEG cost depends on content)."""
    h, w = IN_SIZE
    low = rng.random((T, h // 16, w // 16, 3)).astype(np.float32)
    frames = np.stack([cv2.resize(f, (w, h), interpolation=cv2.INTER_CUBIC) for f in low]) * 200
    frames += rng.random((T, h, w, 3)).astype(np.float32) * 40
    return np.clip(frames, 0, 255).astype(np.uint8)


def _time(fn, repeats: int) -> float:
    """Median seconds of fn() over repeats (after one warm-up call)."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def bench_numpy(video, params_list, repeats):
    pipe = A.ViewPipeline(A.AugmentConfig())
    it = iter(range(10**9))

    def warp():
        p = params_list[next(it) % len(params_list)]
        return A.warp_video(video, p.matrices, p.out_size)

    view = warp()
    q = params_list[0].jpeg_quality
    t_warp = _time(warp, repeats)
    t_jpeg = _time(lambda: A.jpeg(view, q), repeats)
    t_all = _time(lambda: pipe.apply(video, params_list[next(it) % len(params_list)]), repeats)
    return t_warp, t_jpeg, t_all


def bench_torch(video, params_list, repeats, device, batch=1):
    vt = torch.from_numpy(video).to(device)
    if batch > 1:
        vt = vt[None].expand(batch, *vt.shape).contiguous()
    it = iter(range(10**9))
    sync = torch.cuda.synchronize if device == "cuda" else (lambda: None)

    def mats():
        ps = [params_list[next(it) % len(params_list)] for _ in range(batch)]
        m = np.stack([p.matrices for p in ps])
        return m if batch > 1 else m[0]

    def warp():
        out = A.warp_video_torch(vt, mats(), (256, 256))
        sync()
        return out

    view = warp().reshape(-1, 256, 256, 3)
    q = np.resize(params_list[0].jpeg_quality, len(view))

    def jpg():
        out = A.jpeg_torch(view, q)
        sync()
        return out

    def both():
        out = A.jpeg_torch(warp().reshape(-1, 256, 256, 3), q)
        sync()
        return out

    return _time(warp, repeats), _time(jpg, repeats), _time(both, repeats)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clips", type=int, default=5, help="timed repeats per measurement")
    ap.add_argument("--gpu-batch", type=int, default=8, help="clips per batched GPU call")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    args = ap.parse_args()

    cv2.setNumThreads(1)
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    video = make_video(rng)
    pipe = A.ViewPipeline(A.AugmentConfig())
    params_list = [pipe.sample(rng, IN_SIZE, T) for _ in range(16)]

    rows = []
    t = bench_numpy(video, params_list, args.clips)
    rows.append(("numpy/cv2, 1 thread", 1, t))
    t = bench_torch(video, params_list, args.clips, "cpu")
    rows.append(("torch CPU, 1 thread", 1, t))
    if torch.cuda.is_available():
        b = args.gpu_batch
        t = bench_torch(video, params_list, args.clips, "cuda", batch=b)
        rows.append((f"torch CUDA ({torch.cuda.get_device_name()}), batch {b}", b, t))

    results = [
        {
            "path": name,
            "frames": T * clips,
            "warp_fps": T * clips / tw,
            "jpeg_fps": T * clips / tj,
            "warp_jpeg_fps": T * clips / ta,
        }
        for name, clips, (tw, tj, ta) in rows
    ]
    if args.json:
        print(json.dumps({"in_size": IN_SIZE, "out_size": [256, 256], "T": T, "results": results}, indent=2))
        return
    print(f"480x854 -> 256x256, T={T}, default AugmentConfig views; frames/s (per core for CPU rows)")
    print(f"{'path':<48} {'warp':>9} {'jpeg':>9} {'warp+jpeg':>10}")
    for r in results:
        print(f"{r['path']:<48} {r['warp_fps']:>9.0f} {r['jpeg_fps']:>9.0f} {r['warp_jpeg_fps']:>10.0f}")


if __name__ == "__main__":
    main()
