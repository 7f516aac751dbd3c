"""torch.compile for TAPNext: the inductor options per device, the availability check, the eager fallback.

    student = compile_module(student, device)           # a wrapper (state-dict keys get `_orig_mod.`)
    compile_in_place(teacher.module, device)            # nn.Module.compile: keys unchanged

What the options buy (bench/train_bench.py, bench/RESULTS.md): with inductor's defaults on the CPU, the
backward of the RG-LRU gates and the causal conv became one kernel that fused a dozen column reductions
(the gate biases, the four conv taps) with the pointwise chain feeding them, recomputing that chain in
every reduction loop: a third of the compiled step, which made compile slower than eager (0.86x).
`realize_opcount_threshold` makes inductor store such a chain once instead of inlining it into each
consumer, and a horizontal-fusion size of 1 keeps independent reductions in loops of their own.

Clip lengths: dynamo compiles the first shape it sees statically and, on a second distinct clip length,
once more with the length dynamic (automatic dynamic shapes), so a curriculum over lengths costs at most
two compilations per graph; `compiled_graphs` counts them.
"""

from __future__ import annotations

import logging
import os
import shutil

import torch
from torch import nn

log = logging.getLogger(__name__)

CPU_OPTIONS = {"realize_opcount_threshold": 4, "cpp.max_horizontal_fusion_size": 1}


def options_for(device: torch.device) -> dict:
    """The inductor options for `device`, less any this torch does not have (older releases lack some)."""
    if device.type != "cpu":
        return {}
    from torch._inductor import config

    known = {}
    for key, value in CPU_OPTIONS.items():
        obj = config
        *path, last = key.split(".")
        for part in path:
            obj = getattr(obj, part, None)
        if obj is not None and hasattr(obj, last):
            known[key] = value
        else:
            log.info("inductor option %s is not in this torch; compiling without it", key)
    return known


def unavailable(device: torch.device) -> str | None:
    """Why torch.compile cannot run on `device` here (None: it can): inductor needs a C++ compiler on the
    CPU and Triton on CUDA."""
    if device.type == "cpu":
        cxx = os.environ.get("CXX")
        if not (cxx and shutil.which(cxx)) and not any(shutil.which(c) for c in ("g++", "c++", "clang++")):
            return "no C++ compiler on PATH (inductor needs g++ or clang++; set CXX)"
        return None
    if device.type == "cuda":
        try:
            import triton  # noqa: F401
        except ImportError:
            return "triton is not installed (inductor needs it on CUDA)"
        return None
    return f"inductor does not support device {device.type!r}"


def compile_module(module: nn.Module, device: torch.device, what: str = "model") -> nn.Module:
    """`torch.compile(module)` with this device's options, or `module` itself with one warning line when
    compile cannot run here."""
    reason = unavailable(device)
    if reason:
        log.warning("trainer.compile: %s; the %s runs eager", reason, what)
        return module
    return torch.compile(module, options=options_for(device))


def compile_in_place(module: nn.Module, device: torch.device, what: str = "model") -> bool:
    """`module.compile(...)` (parameters and state-dict keys unchanged); False, with one warning line, when
    compile cannot run here."""
    reason = unavailable(device)
    if reason:
        log.warning("trainer.compile: %s; the %s runs eager", reason, what)
        return False
    module.compile(options=options_for(device))
    return True


def compiled_graphs() -> int:
    """Graphs dynamo compiled so far in this process (its `unique_graphs` counter)."""
    from torch._dynamo.utils import counters

    return int(counters["stats"].get("unique_graphs", 0))


__all__ = ["CPU_OPTIONS", "options_for", "unavailable", "compile_module", "compile_in_place", "compiled_graphs"]
