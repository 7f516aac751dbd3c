"""What bench/model_bench.py and bench/memory_bench.py share: the configurations, how each implementation is
built (ours, or the official module from a tapnet checkout), their inputs, the train/forward runner, and the
common command-line flags."""

from __future__ import annotations

import argparse
import contextlib
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout, installed or not

from bootstap.train.losses import LossWeights, supervised_targets, tracking_loss  # noqa: E402
from model import TAPNext  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from costs import PATCH  # noqa: E402

CONFIGS: dict[str, dict[str, int]] = {
    "tiny": dict(image=64, width=128, depth=4, heads=4, lru=128, T=16, Q=32),
    "small": dict(image=128, width=256, depth=6, heads=4, lru=256, T=16, Q=64),
    "S-256": dict(image=256, width=384, depth=12, heads=12, lru=768, T=8, Q=64),
}
ATOL = 1e-3  # ours vs official, float32 offline outputs
MIB = 1024.0 * 1024.0


def load_reference(path: str):
    root = Path(path).expanduser().resolve()
    if not (root / "tapnet" / "tapnext" / "tapnext_torch.py").is_file():
        raise SystemExit(f"--reference {path}: no tapnet/tapnext/tapnext_torch.py under it")
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    from tapnet.tapnext import tapnext_torch  # noqa: PLC0415

    return tapnext_torch


def model_kwargs(c: dict[str, int], checkpointing: bool) -> dict:
    return dict(image_size=(c["image"], c["image"]), width=c["width"], patch_size=(PATCH, PATCH),
                num_heads=c["heads"], lru_width=c["lru"], depth=c["depth"], use_checkpointing=checkpointing)


def build_ours(c: dict[str, int], checkpointing: bool, seed: int = 0) -> TAPNext:
    torch.manual_seed(seed)
    return TAPNext(**model_kwargs(c, checkpointing))


def build_official(ref, c: dict[str, int], checkpointing: bool, state_dict) -> torch.nn.Module:
    m = ref.TAPNext(**model_kwargs(c, checkpointing))
    m.load_state_dict(state_dict, strict=True)
    return m


def make_inputs(c: dict[str, int], seed: int = 0):
    """video [1,T,H,W,3] in [-1,1], queries [1,Q,3] (t,y,x) and random supervised targets."""
    g = torch.Generator().manual_seed(seed)
    t, q, s = c["T"], c["Q"], c["image"]
    video = torch.rand(1, t, s, s, 3, generator=g) * 2 - 1
    qp = torch.cat([torch.randint(0, t, (1, q, 1), generator=g).float(), torch.rand(1, q, 2, generator=g) * s], -1)
    yx = torch.rand(1, t, q, 2, generator=g) * s
    visible = torch.rand(1, t, q, generator=g) < 0.8
    return video, qp, supervised_targets(qp, yx, visible)


class Runner:
    """One implementation behind a common interface: outputs in model pixels, ours' units."""

    def __init__(self, impl: str, model: torch.nn.Module, bin_size: tuple[float, float], num_bins, bf16: bool):
        self.impl, self.model, self.bf16 = impl, model, bf16
        self.bin_size, self.num_bins = bin_size, num_bins
        self.weights = LossWeights()

    def autocast(self):
        return torch.autocast("cpu", dtype=torch.bfloat16) if self.bf16 else contextlib.nullcontext()

    def __call__(self, video, qp=None, state=None, intermediates=False):
        if self.impl == "ours":
            return self.model(video, qp, state, return_intermediates=intermediates)
        tracks, logits, vis, st = self.model(video, qp, state)
        return (tracks * tracks.new_tensor(self.bin_size), logits, vis, st)  # bins -> model pixels

    def train_step(self, video, qp, tgt, per_layer: bool = True) -> float:
        self.model.train()
        self.model.zero_grad(set_to_none=True)
        t0 = time.perf_counter()
        with self.autocast():
            out = self(video, qp, intermediates=per_layer)
            loss = tracking_loss(out, tgt, self.num_bins, self.bin_size, self.weights)["loss"]
        loss.backward()
        return time.perf_counter() - t0

    def offline(self, video, qp):
        self.model.eval()
        with torch.no_grad(), self.autocast():
            t0 = time.perf_counter()
            out = self(video, qp)
            return time.perf_counter() - t0, out

    def online(self, video, qp):
        """Median seconds per frame over frames 1..T-1, and the per-frame outputs (stacked on T)."""
        self.model.eval()
        times, outs = [], []
        with torch.no_grad(), self.autocast():
            state = None
            for t in range(video.shape[1]):
                t0 = time.perf_counter()
                out = self(video[:, t:t + 1], qp if state is None else None, state)
                times.append(time.perf_counter() - t0)
                state = out[3]
                outs.append(out[:3])
        stacked = tuple(torch.cat([o[i] for o in outs], dim=1) for i in range(3))
        return statistics.median(times[1:]) if len(times) > 1 else times[0], stacked


def add_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--configs", default=",".join(CONFIGS), help=f"comma list of {', '.join(CONFIGS)}")
    ap.add_argument("--reps", type=int, default=5, help="timed repetitions per implementation (median)")
    ap.add_argument("--threads", type=int, default=torch.get_num_threads(), help="torch intra-op threads")
    ap.add_argument("--bf16", action="store_true", help="add bf16-autocast rows")
    ap.add_argument("--reference", metavar="PATH", help="tapnet checkout root to compare against the official module")
    ap.add_argument("--checkpointing", action="store_true", help="use_checkpointing=True for both implementations")
    ap.add_argument("--memory-only", action="store_true", help="only the peak-RSS rows (no timing in this process)")
    ap.add_argument("--compile", action="store_true", help="add ours' online step through torch.compile")
    ap.add_argument("--no-memory", action="store_true", help="skip the peak-RSS subprocesses")
    ap.add_argument("--ceiling-n", type=int, default=2048, help="matmul size for the ceiling (default 2048)")
    ap.add_argument("--ceiling-reps", type=int, default=3, help="ceiling repetitions (best is kept)")
    ap.add_argument("--json", metavar="PATH", help="write all numbers to PATH")
