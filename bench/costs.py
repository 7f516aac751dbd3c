"""What the model costs and what the machine offers: analytic TAPNext FLOPs, matmul and copy ceilings."""

from __future__ import annotations

import contextlib
import os
import platform
import re
import time
from pathlib import Path

import torch

PATCH = 8


# ---------------------------------------------------------------------------------------------- FLOPs
def forward_flops(c: dict[str, int], t: int, head_sets: int = 1) -> float:
    """Analytic multiply-add FLOPs (x2) of one forward over `t` frames; elementwise ops ignored.

    Per frame: tokens N = (H/8)(W/8) + Q, patches P = (H/8)(W/8). Per layer, every token goes
    through these linears (parameter count, W = width, L = lru_width, H = heads):
        SSM   linear_x, linear_y, linear_out      3·W·L
              block-diagonal input + a gates      2·L·L/H
              GeGLU up (2 x W->4W), down (4W->W)  8W² + 4W²
        ViT   qkv 3W², out W², MLP W->4W->W 8W²   12W²
    so linear FLOPs = 2·N·(3WL + 2L²/H + 24W²), plus attention QKᵀ and AV = 4·N²·W.
    Heads per prediction set and frame: 2·Q·[(W·256 + 256·256 + 256·512) + (W·256 + 256·256 + 256·1)].
    Patch embedding: 2·P·(3·8·8·W).
    forward = t · (depth · layer + head_sets · heads + patch).
    Checked against `torch.utils.flop_counter.FlopCounterMode` on ours' forward (tiny, small): the
    counts agree once the attention term is removed (the counter does not count CPU fused SDPA).
    """
    w, L, h, d, q = c["width"], c["lru"], c["heads"], c["depth"], c["Q"]
    p = (c["image"] // PATCH) ** 2
    n = p + q
    layer = 2 * n * (3 * w * L + 2 * L * L / h + 24 * w * w) + 4 * n * n * w
    heads = 2 * q * ((w * 256 + 256 * 256 + 256 * 512) + (w * 256 + 256 * 256 + 256 * 1))
    patch = 2 * p * (3 * PATCH * PATCH * w)
    return float(t * (d * layer + head_sets * heads + patch))


def train_flops(c: dict[str, int], t: int, per_layer: bool, checkpointing: bool) -> float:
    """Backward ≈ 2x forward; activation checkpointing recomputes the forward once more.

    Ours trains on depth + 1 prediction sets (every block + the final), the official on one."""
    f = forward_flops(c, t, head_sets=c["depth"] + 1 if per_layer else 1)
    return f * (4.0 if checkpointing else 3.0)


# ------------------------------------------------------------------------------------------- machine
def machine_info() -> dict:
    cpu, cpu_id, isa = "unknown", None, None
    with contextlib.suppress(OSError):
        info = Path("/proc/cpuinfo").read_text()
        m = re.search(r"model name\s*:\s*(.*)", info)
        cpu = m.group(1).strip() if m else cpu
        # one brand name covers several generations ("AMD EPYC"): family / model / stepping tell them apart
        ids = [re.search(rf"^{k}\s*:\s*(\S+)", info, re.M) for k in ("cpu family", "model", "stepping")]
        cpu_id = "/".join(i.group(1) for i in ids) if all(ids) else None
        flags = re.search(r"^flags\s*:\s*(.*)$", info, re.M)
        have = set(flags.group(1).split()) if flags else set()
        isa = [f for f in ("avx2", "avx512f", "avx512_bf16", "amx_bf16") if f in have]
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    return {"nproc": os.cpu_count(), "cpu": cpu, "cpu_family_model_stepping": cpu_id, "isa": isa,
            "torch": torch.__version__, "python": platform.python_version(),
            "threads": torch.get_num_threads(), "mkldnn": torch.backends.mkldnn.is_available(),
            "loadavg_at_start": load, "date": time.strftime("%Y-%m-%d %H:%M:%S %Z")}


def _best_seconds(fn, reps: int) -> float:
    fn()
    best = float("inf")
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def measure_ceilings(n: int = 2048, reps: int = 3, copy_mib: int = 256) -> dict:
    """Best-of-reps fp32 and bf16 n x n @ n x n matmul GFLOP/s and large-tensor clone GB/s (read+write)."""
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(n, n, generator=g), torch.randn(n, n, generator=g)
    fp32 = 2 * n**3 / _best_seconds(lambda: torch.mm(a, b), reps) / 1e9
    ab, bb = a.bfloat16(), b.bfloat16()
    bf16 = 2 * n**3 / _best_seconds(lambda: torch.mm(ab, bb), reps) / 1e9
    del a, b, ab, bb
    x = torch.ones(copy_mib * 1024 * 1024 // 4)
    copy = 2 * x.numel() * 4 / _best_seconds(lambda: x.clone(), reps) / 1e9
    del x
    return {"matmul_n": n, "fp32_gflops": fp32, "bf16_gflops": bf16, "copy_mib": copy_mib, "copy_gbps": copy}


# ------------------------------------------------------------------------------------------- models
