"""What long clips cost in training: a whole training step (forward, per-layer loss, backward, AdamW, EMA) at
the bundled size on clips of 24 to 192 frames, back-propagated through the whole clip or in windows that
carry the recurrent state (`trainer.tbptt_window`), with time per step and peak memory, in one run.

Each setting runs in its own process (peak RSS is per process); settings alternate over the repetitions so
the machine's drift hits them alike. Synthetic input (random frames and tracks): the cost does not depend
on the pixels.

    python bench/tbptt_bench.py --threads 1 --reps 2 --json bench/tbptt.json
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "bench"))

SETTINGS = [(24, 0), (96, 0), (96, 24), (192, 24), (48, 0), (48, 24)]  # (frames, window); 192 whole does not fit 24 GiB


def one(frames: int, window: int, steps: int, batch: int, queries: int, threads: int) -> dict:
    import torch

    from bootstap.train.feed.batch_types import Batch, SynBatch
    from bootstap.train.run.build import build_optimizer
    from bootstap.train.state import TrainState
    from bootstap.train.step import StepConfig, train_step
    from bootstap.train.teacher import EmaTeacher
    from bootstap.train.train_config import OptimConf
    from model.weights import load_model

    torch.set_num_threads(threads)
    model, _ = load_model("bundled:ego-robust")
    h, w = model.image_size
    g = torch.Generator().manual_seed(0)
    video = torch.rand(batch, frames, h, w, 3, generator=g) * 2 - 1
    qp = torch.cat([torch.zeros(batch, queries, 1), torch.rand(batch, queries, 2, generator=g) * h], -1)
    tracks = (qp[:, None, :, 1:] + torch.randn(batch, frames, queries, 2, generator=g).cumsum(1) * 0.3).clamp(0, h - 1)
    b = Batch(syn=SynBatch(video=video, query_points=qp, tracks_yx=tracks,
                           visible=torch.ones(batch, frames, queries, dtype=torch.bool), weight=torch.ones(batch, queries)))
    state = TrainState(model, EmaTeacher(model), build_optimizer(model, 1e-4, 0.01), torch.Generator().manual_seed(0))
    cfg = StepConfig(total_steps=steps + 1, optim=OptimConf(lr=1e-4, warmup_steps=0), num_queries=queries,
                     tbptt_window=window)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    train_step(state, [b], cfg)  # warm-up
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        train_step(state, [b], cfg)
        times.append(time.perf_counter() - t0)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"frames": frames, "window": window, "step_s": statistics.median(times), "peak_rss_mib": peak / 1024,
            "model_loaded_rss_mib": base / 1024}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--reps", type=int, default=2, help="processes per setting (alternating)")
    p.add_argument("--steps", type=int, default=2, help="timed steps per process")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--queries", type=int, default=64)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--one", nargs=2, type=int, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.one:
        print(json.dumps(one(*args.one, args.steps, args.batch, args.queries, args.threads)))
        return 0
    from costs import machine_info

    rows: dict[tuple[int, int], list[dict]] = {s: [] for s in SETTINGS}
    for _ in range(args.reps):
        for frames, window in SETTINGS:
            cmd = [sys.executable, __file__, "--one", str(frames), str(window), "--steps", str(args.steps),
                   "--threads", str(args.threads), "--batch", str(args.batch), "--queries", str(args.queries)]
            out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
            rows[(frames, window)].append(json.loads(out.strip().splitlines()[-1]))
    base = statistics.median(r["step_s"] for r in rows[(24, 0)])
    print(f"{machine_info()}\nbundled size, batch {args.batch} x {args.queries} queries, {args.threads} thread(s)\n")
    print("| frames | back-propagation | s / step | × the 24-frame step | peak RSS (MiB) |\n|---|---|---|---|---|")
    result = []
    for (frames, window), rs in rows.items():
        s = statistics.median(r["step_s"] for r in rs)
        mem = max(r["peak_rss_mib"] for r in rs)
        how = "whole clip" if not window else f"windows of {window}"
        print(f"| {frames} | {how} | {s:.2f} | {s / base:.2f} | {mem:.0f} |")
        result.append({"frames": frames, "window": window, "step_s": s, "peak_rss_mib": mem})
    if args.json:
        args.json.write_text(json.dumps({"machine": machine_info(), "rows": result}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
