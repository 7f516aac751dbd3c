"""GPU benchmark (issue 8): TAPNext-B online FPS / latency and train-step MFU. CUDA only.

    python bench/gpu_bench.py [--frames 1000] [--queries 256 512 1024] [--compile] [--json out.json]

Online: a `--frames`-frame random clip at 256x256, all queries at the first call, then frame by
frame with the state (fp16 autocast like the official benchmark notebook, or bf16 with --bf16);
FPS = frames / total time from frame `--warmup` on, latency = the worst per-frame time
(torch.cuda.synchronize after every frame). The paper's table: 197 FPS and 5.05 ms at 256
queries on an H100 (with torch.compile).

Train step: student forward+backward with the per-layer loss at T=`--train-frames`, Q=256, batch
`--batch`, bf16 autocast, activation checkpointing on, with and without torch.compile; MFU =
analytic FLOPs (bench/model_bench.forward_flops) / time / the GPU's dense bf16 peak (`--peak-tflops`,
989 for an H100 SXM).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.model_bench import train_flops  # noqa: E402
from bootstap.train.losses import LossWeights, supervised_targets, tracking_loss  # noqa: E402
from model import TAPNext  # noqa: E402

B_CFG = dict(image=256, width=768, depth=12, heads=12, lru=768)


def online(model, frames: int, queries: int, dtype, warmup: int) -> dict:
    dev = "cuda"
    video = torch.rand(1, frames, 256, 256, 3, device=dev) * 2 - 1
    qp = torch.cat([torch.zeros(1, queries, 1, device=dev), torch.rand(1, queries, 2, device=dev) * 256], -1)
    times, state = [], None
    with torch.inference_mode(), torch.autocast("cuda", dtype=dtype):
        for t in range(frames):
            torch.cuda.synchronize()
            t0 = time.perf_counter()
            out = model(video[:, t:t + 1], qp if state is None else None, state)
            state = out[3]
            torch.cuda.synchronize()
            times.append(time.perf_counter() - t0)
    steady = times[warmup:]
    return {"queries": queries, "fps": len(steady) / sum(steady), "latency_ms": 1000 * max(steady),
            "median_ms": 1000 * sorted(steady)[len(steady) // 2]}


def train_step(model, batch: int, t: int, q: int, reps: int) -> float:
    dev = "cuda"
    video = torch.rand(batch, t, 256, 256, 3, device=dev) * 2 - 1
    qp = torch.cat([torch.zeros(batch, q, 1, device=dev), torch.rand(batch, q, 2, device=dev) * 256], -1)
    tracks = qp[:, None, :, 1:].expand(batch, t, q, 2).contiguous()
    tgt = supervised_targets(qp, tracks, torch.ones(batch, t, q, dtype=torch.bool, device=dev))
    base = getattr(model, "_orig_mod", model)
    times = []
    for _ in range(reps + 1):
        torch.cuda.synchronize()
        t0 = time.perf_counter()
        with torch.autocast("cuda", dtype=torch.bfloat16):
            out = model(video, qp, return_intermediates=True)
        loss = tracking_loss(out, tgt, base.num_bins, base.bin_size, LossWeights())["loss"]
        loss.backward()
        torch.cuda.synchronize()
        times.append(time.perf_counter() - t0)
    return sorted(times[1:])[len(times[1:]) // 2]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--queries", type=int, nargs="*", default=[256, 512, 1024])
    ap.add_argument("--bf16", action="store_true", help="bf16 autocast online (default fp16, as the official notebook)")
    ap.add_argument("--compile", action="store_true", help="torch.compile the online model too")
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--train-frames", type=int, default=24)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--peak-tflops", type=float, default=989.0)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    if not torch.cuda.is_available():
        print("gpu_bench: no CUDA device; this benchmark runs only on a GPU", file=sys.stderr)
        return 2
    torch.backends.cuda.matmul.allow_tf32 = True
    res = {"device": torch.cuda.get_device_name(), "online": [], "train": []}
    model = TAPNext(image_size=(256, 256)).cuda().eval()
    run = torch.compile(model) if args.compile else model
    dtype = torch.bfloat16 if args.bf16 else torch.float16
    for q in args.queries:
        r = online(run, args.frames, q, dtype, args.warmup)
        res["online"].append(r)
        print(f"online  Q={q:5d}  {r['fps']:7.1f} FPS  worst {r['latency_ms']:6.2f} ms  median {r['median_ms']:6.2f} ms",
              flush=True)
    c = dict(B_CFG, Q=256)
    flops = args.batch * train_flops(c, args.train_frames, per_layer=True, checkpointing=True)
    for compiled in (False, True):
        m = TAPNext(image_size=(256, 256), use_checkpointing=True).cuda().train()
        step_model = torch.compile(m) if compiled else m
        s = train_step(step_model, args.batch, args.train_frames, 256, args.reps)
        mfu = flops / s / (args.peak_tflops * 1e12)
        res["train"].append({"compile": compiled, "seconds": s, "tflops": flops / s / 1e12, "mfu": mfu})
        print(f"train   compile={compiled!s:5}  {s:7.3f} s/step  {flops / s / 1e12:6.1f} TFLOP/s  MFU {100 * mfu:5.1f} %",
              flush=True)
        del m, step_model
        torch.cuda.empty_cache()
    if args.json:
        args.json.write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
