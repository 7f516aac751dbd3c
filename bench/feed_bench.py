"""Feeding a GPU (issue 15 §5): the data path's clips/s against what one GPU consumes at TAPNext-B.

    python bench/feed_bench.py                 # FLOPs; real stream x {T24, T48} x {0, 1, 2 workers} x augment.device
    python bench/feed_bench.py --short         # the same, fewer clips (a few minutes on a busy 2-core machine)
    python bench/feed_bench.py --gpu-render    # CUDA only: the student-view render on the GPU (bench/gpu_feed.sh)
    python bench/feed_bench.py --json out.json --videos DIR --workers 0 1 2 4

FLOPs: `torch.utils.flop_counter.FlopCounterMode` over a TAPNext-B built under `FakeTensorMode` (no
memory, no arithmetic: shapes only; attention through the math SDPA backend so that its matmuls are
counted, which makes the forward equal bench/costs.forward_flops exactly), batch 1, 256x256, Q=256,
bf16 autocast, at each T: the teacher
forward (no_grad; the recipe's cycle filter runs it twice) and the student forward + backward with
the per-layer loss heads and activation checkpointing (conf/model/tapnext_b.yaml), so the backward
recomputes the forward. T=2, 4, 8 are counted too to show the count is linear in T.
GPU clips/s = 0.4 x peak / FLOPs per clip; cores per GPU = GPU clips/s / (data clips/s of one core).

Data rows: the trainer's feed (`bootstap.train.feed.loader.build_feed`) making steps of one real clip
(decode at data.max_side=480, teacher resize, student view) or one synthetic clip (the generator at
256x256 + model-size targets). workers=0 is the training process itself; workers=k is data.num_workers=k
(torchdata's StatefulDataLoader over per-worker batch makers, each source split by worker, 2 steps
ahead), timed after every worker has delivered its first batch.
augment.device=cuda rows time the CPU share only (decode + teacher resize + source crop); the
render itself runs on the GPU and is measured by --gpu-render. Inputs: `--videos DIR` (.mp4), else
five 640x480 synthetic mp4s (bench/data_bench.make_videos). One torch/cv2 thread per process.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

import data_bench  # noqa: E402
from costs import forward_flops  # noqa: E402

from augment import AugmentConfig  # noqa: E402
from bootstap.train.feed.loader import build_feed  # noqa: E402
from bootstap.train.train_config import DataConf  # noqa: E402

B = dict(width=768, lru=768, heads=12, depth=12, Q=256, image=256)
PEAK_TFLOPS = 989.0  # H100 SXM dense bf16
MFU = 0.4
IMAGE = (256, 256)


# ------------------------------------------------------------------------------------------ FLOPs
def count_flops(ts: list[int]) -> dict[int, dict[str, float]]:
    """{T: {teacher_fwd, student_train}} FLOPs of one clip, counted on fake tensors."""
    from torch._subclasses.fake_tensor import FakeTensorMode
    from torch.nn.attention import SDPBackend, sdpa_kernel
    from torch.utils.flop_counter import FlopCounterMode

    from model.tapnext import TAPNextConfig

    mode = FakeTensorMode(allow_non_fake_inputs=True)
    with mode:
        model = TAPNextConfig(use_checkpointing=True).build()
    out = {}
    for t in ts:  # the math SDPA backend: the counter sees attention's matmuls (it skips the fused CPU kernel)
        with mode, sdpa_kernel([SDPBackend.MATH]):
            video, q = torch.zeros(1, t, *IMAGE, 3), torch.zeros(1, B["Q"], 3)
            with FlopCounterMode(display=False) as fc:
                with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
                    model(video, q)
            fwd = fc.get_total_flops()
            with FlopCounterMode(display=False) as fc:
                with torch.autocast("cpu", dtype=torch.bfloat16):
                    res = model(video, q, return_intermediates=True)
                loss = sum(h.tracks.float().sum() + h.track_logits.float().sum() + h.visible_logits.float().sum()
                           for h in res[4]) + res[0].float().sum()
                loss.backward()
            out[t] = {"teacher_fwd": float(fwd), "student_train": float(fc.get_total_flops())}
    return out


def gpu_figures(fl: dict[str, float]) -> dict[str, float]:
    brief = fl["teacher_fwd"] + fl["student_train"]  # teacher forward + student forward/backward
    recipe = 2 * fl["teacher_fwd"] + fl["student_train"]  # + the cycle filter's reversed teacher pass
    rate = MFU * PEAK_TFLOPS * 1e12
    return {"flops_clip": brief, "flops_clip_recipe": recipe, "flops_syn_clip": fl["student_train"],
            "gpu_clips_per_s": rate / brief, "gpu_clips_per_s_recipe": rate / recipe,
            # data.real_ratio=0.5: per real clip one synthetic clip (student only) goes through the step too
            "gpu_real_clips_per_s_mixed": rate / (recipe + fl["student_train"])}


# ------------------------------------------------------------------------------------------ data
def _one_thread() -> None:
    import cv2

    cv2.setNumThreads(1)
    torch.set_num_threads(1)


def _feed(videos: Path | None, t: int, device: str, real: bool, workers: int):
    """The trainer's own feed (`bootstap.train.feed.loader.build_feed`): in this process for 0 workers, else
    torchdata's StatefulDataLoader over per-worker batch makers, 2 steps prepared ahead."""
    d = DataConf(real=[str(videos)] if real else [], clip_len=t, num_queries=B["Q"], num_workers=workers,
                 prefetch=2 if workers else 0)
    return build_feed(d, AugmentConfig(device=device), IMAGE, n_real=int(real), n_syn=int(not real), seed=0,
                      rank=0, world=1, accum=1)


def _cpu_seconds(pids: list[int]) -> float:
    """user + system CPU seconds of this process and of `pids` (/proc/PID/stat, Linux)."""
    total = time.process_time()
    tick = os.sysconf("SC_CLK_TCK")
    for pid in pids:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / tick  # utime, stime
    return total


def measure(videos, t: int, device: str, real: bool, workers: int, clips: int) -> dict:
    """Clips/s of `clips` batches after warm-up (workers: after each has delivered once), by the wall
    clock and per CPU-second of every process involved (the per-core rate, robust to a busy machine)."""
    feed, steps = _feed(videos, t, device, real, workers), iter(range(10**9))

    def it_next():  # as the trainer takes it: Batch.to scales the uint8 videos workers send (here on the CPU)
        (batch,), _ = feed.next(next(steps))
        return batch.to(torch.device("cpu"))

    for _ in range(max(workers, 1)):
        it_next()
    pids = [w.pid for w in feed._it._workers] if workers else []
    t0, c0 = time.perf_counter(), _cpu_seconds(pids)
    for _ in range(clips):
        b = it_next()
    dt, cpu = time.perf_counter() - t0, _cpu_seconds(pids) - c0
    feed.close()
    shape = b.real.teacher_video.shape if real else b.syn.video.shape
    return {"stream": "real" if real else "generator", "T": t, "augment_device": device if real else "-",
            "workers": workers, "clips": clips, "clips_per_s": clips / dt, "ms_per_clip": 1e3 * dt / clips,
            "clips_per_core_s": clips / cpu, "shape": "x".join(map(str, shape))}


def gpu_render(videos, clips: int, device: str = "cuda") -> list[dict]:
    """The device share of augment.device=cuda: render_student_views on `device`, per real clip."""
    from bootstap.train.feed.device_views import render_student_views

    dev = torch.device(device)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    rows = []
    for t in (24, 48):
        feed = _feed(videos, t, "cuda", True, workers=0)
        batches = [feed.next(k)[0][0] for k in range(clips)]
        for b in batches[:2]:
            render_student_views(b.to(dev), device)
        sync()
        t0 = time.perf_counter()
        for b in batches:
            render_student_views(b.to(dev), device)
        sync()
        dt = time.perf_counter() - t0
        rows.append({"T": t, "gpu_render_clips_per_s": clips / dt, "ms_per_clip": 1e3 * dt / clips,
                     "device": torch.cuda.get_device_name() if dev.type == "cuda" else "cpu"})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--videos", type=Path, default=None, help="folder of .mp4 footage (default: synthetic mp4s)")
    ap.add_argument("--short", action="store_true", help="fewer clips per row")
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--frames", type=int, nargs="+", default=[24, 48])
    ap.add_argument("--gpu-render", action="store_true", help="CUDA: time the device render (bench/gpu_feed.sh)")
    ap.add_argument("--skip-flops", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.gpu_render and not torch.cuda.is_available():
        print("feed_bench --gpu-render: no CUDA device here", file=sys.stderr)
        return 2
    _one_thread()
    clips = 4 if args.short else 12
    out: dict = {"machine": {"nproc": os.cpu_count(), "loadavg": os.getloadavg(),
                             "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "torch": torch.__version__}}
    with tempfile.TemporaryDirectory() as tmp:
        data_bench.REAL = args.videos
        vids = data_bench.make_videos(Path(tmp))
        folder = vids[0].parent
        if args.gpu_render:
            out["gpu_render"] = gpu_render(folder, clips)
            print(json.dumps(out["gpu_render"], indent=1))
            return 0
        if not args.skip_flops:
            fl = count_flops(sorted({2, 4, 8, *args.frames}))
            out["flops"] = {t: {**v, **gpu_figures(v)} for t, v in fl.items()}
            lin = {t: v["student_train"] / t for t, v in fl.items()}
            out["flops_linear_in_T"] = max(lin.values()) / min(lin.values()) - 1  # 0 = exactly linear
            out["analytic_forward"] = {t: forward_flops({**B}, t) for t in fl}
            out["counted_vs_analytic_forward"] = max(abs(fl[t]["teacher_fwd"] / out["analytic_forward"][t] - 1) for t in fl)
        rows = []
        for t in args.frames:
            for w in args.workers:
                for dev in ("cpu", "cuda"):
                    rows.append(measure(folder, t, dev, True, w, clips))
                    print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
            rows.append(measure(folder, t, "cpu", False, 0, clips))
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
        out["data"] = rows
    report(out, args.frames)
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


def report(out: dict, frames: list[int]) -> None:
    m = out["machine"]
    print(f"{m['date']}, nproc {m['nproc']}, loadavg {tuple(round(x, 1) for x in m['loadavg'])}, torch {m['torch']}")
    if "flops" in out:
        print(f"FLOPs per clip, TAPNext-B 256x256 Q256 (linear in T within {out['flops_linear_in_T']:.1e}; counted "
              f"forward = analytic within {out['counted_vs_analytic_forward']:.1e}):")
        print("| T | teacher fwd TF | student fwd+bwd TF | teacher+student TF | GPU clips/s at 40% of 989 | "
              "recipe (2 teacher passes) TF, clips/s | real clips/s with 1:1 synthetic |")
        print("|---|---|---|---|---|---|---|")
        for t in frames:
            f = out["flops"][t]
            print(f"| {t} | {f['teacher_fwd'] / 1e12:.2f} | {f['student_train'] / 1e12:.2f} | {f['flops_clip'] / 1e12:.2f} | "
                  f"{f['gpu_clips_per_s']:.2f} | {f['flops_clip_recipe'] / 1e12:.2f}, {f['gpu_clips_per_s_recipe']:.2f} | "
                  f"{f['gpu_real_clips_per_s_mixed']:.2f} |")
    print("| stream | T | augment.device | workers | clips/s (wall) | ms/clip (wall) | clips per core-second | "
          "cores per GPU (teacher+student) | cores per GPU (recipe, 1:1 synthetic) |")
    print("|---|---|---|---|---|---|---|---|---|")
    syn = {r["T"]: r["clips_per_core_s"] for r in out["data"] if r["stream"] == "generator"}
    for r in out["data"]:
        cores = recipe = ""
        if "flops" in out:
            f = out["flops"][r["T"]]
            cores = f"{f['gpu_clips_per_s'] / r['clips_per_core_s']:.1f}"
            if r["stream"] == "real" and r["T"] in syn:  # per real clip, one generator clip on the CPU too
                n = f["gpu_real_clips_per_s_mixed"]
                recipe = f"{n / r['clips_per_core_s'] + n / syn[r['T']]:.1f}"
        print(f"| {r['stream']} | {r['T']} | {r['augment_device']} | {r['workers']} | {r['clips_per_s']:.2f} | "
              f"{r['ms_per_clip']:.0f} | {r['clips_per_core_s']:.2f} | {cores} | {recipe} |")


if __name__ == "__main__":
    raise SystemExit(main())
