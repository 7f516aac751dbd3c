"""Per-frame online latency: the exported ONNX step in onnxruntime vs PyTorch eager and torch.compile.

    python bench/onnx_bench.py                              # tiny and small, 1 thread, CPU clock, 5 reps
    python bench/onnx_bench.py --opsets 18,20 --reps 7 --json out.json   # + an opset-20 graph column
    python bench/onnx_bench.py --threads 2 --clock wall     # only on an otherwise idle machine

Configs (batch 1, fp32):
  tiny   the test model: 32x32, width 32, depth 2, 2 heads, LRU 32, random weights, Q 16
  small  the bundled model's size (64x64, width 128, depth 4, 4 heads, LRU 256), the weights of
         model/weights/small-synthetic.pt when present (else random), Q 32

What is timed, per frame (all three produce the graph's outputs: tracks, visibility logits and the
§A.8 certainty, from a uint8 frame):
  eager     `TAPNext.forward` with the online state (as `model.Tracker`), + uint8 -> [-1, 1] and
            `tracker_certainty`
  compiled  the same with `torch.compile(model)` (as `Tracker(compile=True)`); the warm-up pass
            compiles it (the step index changes each frame, so it recompiles once, dynamic)
  onnx      `model.onnx_export.OnnxOnlineTracker` on the graph of `export_online` (dynamo exporter,
            opset 18 unless --opsets), onnxruntime CPUExecutionProvider (default graph
            optimisations), intra-op threads = torch threads

Each repetition runs `--frames` frames per implementation, alternating the implementations (eager,
compiled, onnx, eager, ...), and takes the median ms/frame over frames 1..T-1; reported is the
median over repetitions, and ratios are from the same run only. The default clock is the thread's
CPU time (`time.thread_time`) with one thread everywhere: on a 2-core machine shared with other
jobs, wall time measures the scheduler (2 threads stalled single frames for 100x their time).
Before timing, each implementation's outputs are checked against eager over the whole clip
(tracks within 1e-3 px).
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout, installed or not

from model import TAPNext  # noqa: E402
from model.heads import tracker_certainty  # noqa: E402
from model.onnx_export import CERTAINTY_RADIUS, DEFAULT_OPSET, OnnxOnlineTracker, export_online  # noqa: E402

CONFIGS = {
    "tiny": dict(image_size=(32, 32), width=32, num_heads=2, lru_width=32, depth=2, Q=16),
    "small": dict(image_size=(64, 64), width=128, num_heads=4, lru_width=256, depth=4, Q=32),
}
ATOL_PX = 1e-3
CLOCKS = {"cpu": time.thread_time, "wall": time.perf_counter}
clock = time.thread_time  # set by --clock


def build(name: str) -> tuple[TAPNext, str]:
    c = {k: v for k, v in CONFIGS[name].items() if k != "Q"}
    if name == "small":
        from model.weights import SMALL_SYNTHETIC, load_model

        if SMALL_SYNTHETIC.is_file():
            return load_model()[0].eval(), SMALL_SYNTHETIC.name
    torch.manual_seed(0)
    return TAPNext(**c).eval(), "random"


def inputs(model: TAPNext, q: int, t: int, seed: int = 0):
    """uint8 frames [T, H, W, 3] and queries (t, x, y) [Q, 3]: a quarter of them start at later frames."""
    rng = np.random.default_rng(seed)
    h, w = model.image_size
    frames = rng.integers(0, 256, (t, h, w, 3), dtype=np.uint8)
    tq = np.where(np.arange(q) % 4 == 3, rng.integers(1, t, q), 0)
    return frames, np.stack([tq, rng.uniform(0, w, q), rng.uniform(0, h, q)], -1).astype(np.float32)


class TorchStep:
    """PyTorch online step (eager or compiled model) with the graph's pre/post-processing."""

    def __init__(self, model: TAPNext, compiled: bool):
        self.model, self.fn = model, (torch.compile(model) if compiled else model)

    def run(self, frames: np.ndarray, queries_txy: np.ndarray):
        qp = torch.from_numpy(queries_txy[:, [0, 2, 1]])[None]
        times, outs, state = [], [], None
        with torch.inference_mode():
            for f in frames:
                t0 = clock()
                video = torch.from_numpy(f).float().div_(127.5).sub_(1.0)[None, None]
                tracks, logits, vis, state = self.fn(video, qp if state is None else None, state)
                cert = tracker_certainty(tracks / tracks.new_tensor(self.model.bin_size), logits, CERTAINTY_RADIUS,
                                         self.model.num_bins[0])
                out = (tracks[0, 0].flip(-1).numpy(), vis[0, 0, :, 0].numpy(), cert[0, 0, :, 0].numpy())
                times.append(clock() - t0)
                outs.append(out)
        return times, outs


class OnnxStep:
    def __init__(self, path: Path, threads: int):
        self.runner = OnnxOnlineTracker(path, threads=threads)

    def run(self, frames: np.ndarray, queries_txy: np.ndarray):
        self.runner.start(queries_txy)
        times, outs = [], []
        for f in frames:
            t0 = clock()
            tr, vis, cert = self.runner(f)
            times.append(clock() - t0)
            outs.append((tr[0], vis[0], cert[0]))
        return times, outs


def max_diff(a, b) -> dict[str, float]:
    return {k: float(max(np.abs(x[i] - y[i]).max() for x, y in zip(a, b)))
            for i, k in enumerate(("tracks_px", "visible_logits", "certainty"))}


def bench_config(name: str, args, log=print) -> dict:
    model, weights = build(name)
    q = args.queries or CONFIGS[name]["Q"]
    frames, queries = inputs(model, q, args.frames)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        impls = {"eager": TorchStep(model, False), "compiled": TorchStep(model, True)}
        export_s = {}
        for i, opset in enumerate(args.opsets):
            t0 = time.perf_counter()
            path = export_online(model, Path(d) / f"{name}_{opset}.onnx", opset=opset)
            export_s[opset] = time.perf_counter() - t0
            impls["onnx" if i == 0 else f"onnx_opset{opset}"] = OnnxStep(path, torch.get_num_threads())
        # warm-up (compiles) + correctness against eager
        ref = None
        checks, warm_s = {}, {}
        for k, impl in impls.items():
            t0 = time.perf_counter()
            _, outs = impl.run(frames, queries)
            warm_s[k] = time.perf_counter() - t0
            if ref is None:
                ref = outs
            else:
                checks[k] = max_diff(outs, ref)
                if checks[k]["tracks_px"] > ATOL_PX:
                    raise AssertionError(f"{name}: {k} tracks differ from eager by {checks[k]['tracks_px']:.2e} px")
        per_rep = {k: [] for k in impls}
        for _ in range(args.reps):
            for k, impl in impls.items():
                times, _ = impl.run(frames, queries)
                per_rep[k].append(statistics.median(times[1:]))
    ms = {k: 1e3 * statistics.median(v) for k, v in per_rep.items()}
    row = dict(config=name, weights=weights, clock=args.clock, opsets=args.opsets, image=list(model.image_size),
               width=model.width, depth=len(model.blocks), heads=CONFIGS[name]["num_heads"],
               lru=model.config.lru_width, Q=q,
               T=args.frames, ms_per_frame=ms, raw_s=per_rep, checks=checks, export_s=export_s, warmup_s=warm_s,
               ratios={f"{a}/{b}": ms[a] / ms[b] for a, b in [("eager", "onnx"), ("compiled", "onnx"),
                                                                 ("eager", "compiled")] + [("onnx", k) for k in ms
                                                                                         if k.startswith("onnx_")]})
    log(f"{name}: " + ", ".join(f"{k} {v:.2f} ms" for k, v in ms.items()) + " | "
        + ", ".join(f"{k} {v:.2f}x" for k, v in row["ratios"].items()) + " | export "
        + ", ".join(f"opset {k} {v:.1f} s" for k, v in export_s.items()) + " | checks "
        + "; ".join(f"{k}: " + ", ".join(f"{m} {v:.1e}" for m, v in c.items()) for k, c in checks.items()))
    return row


def table(rows: list[dict]) -> str:
    extra = [k for k in rows[0]["ms_per_frame"] if k.startswith("onnx_")]
    head = (["config", "image", "W/D/heads/L", "Q", "eager ms/frame", "compiled ms/frame",
             f"onnxruntime ms/frame (opset {rows[0]['opsets'][0]})"] + [f"{k} ms/frame" for k in extra]
            + ["eager/onnx", "compiled/onnx", "max track diff onnx vs eager (px)"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        m, ra = r["ms_per_frame"], r["ratios"]
        cells = [r["config"], str(r["image"][0]), f"{r['width']}/{r['depth']}/{r['heads']}/{r['lru']}", str(r["Q"])]
        cells += [f"{m[k]:.2f}" for k in ["eager", "compiled", "onnx", *extra]]
        cells += [f"{ra['eager/onnx']:.2f}x", f"{ra['compiled/onnx']:.2f}x", f"{r['checks']['onnx']['tracks_px']:.1e}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--configs", default="tiny,small")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--queries", type=int, default=0, help="override each config's query count")
    ap.add_argument("--threads", type=int, default=1,
                    help="torch and onnxruntime intra-op threads (default 1: on a 2-core machine shared with other "
                         "jobs, 2 threads stall for up to 100x a frame's time)")
    ap.add_argument("--opsets", default=str(DEFAULT_OPSET),
                    help="comma list: the first is the 'onnx' column, the others add onnx_opsetN columns")
    ap.add_argument("--clock", choices=tuple(CLOCKS), default="cpu",
                    help="cpu: the thread's CPU time per frame (default; with 1 thread it does not count the time "
                         "other jobs on the machine hold the core), wall: perf_counter")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    global clock
    clock = CLOCKS[args.clock]
    args.opsets = [int(o) for o in args.opsets.split(",")]
    if args.clock == "cpu" and args.threads != 1:
        ap.error("--clock cpu measures one thread; use --threads 1 or --clock wall")
    torch.set_num_threads(args.threads)
    import onnxruntime

    print(f"torch {torch.__version__}, onnxruntime {onnxruntime.__version__}, {args.threads} thread(s), "
          f"opsets {args.opsets}, batch 1, fp32, {args.clock} clock")
    rows = [bench_config(n, args) for n in args.configs.split(",")]
    print(table(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
