"""From the typed config to the objects a run is made of: device, model, teacher, optimizer, state.

The teacher is copied from the student before any DDP/FSDP wrapping (style.md §7.5), and
the optimizer holds the student's parameters only.
"""

from __future__ import annotations

import logging

import torch
from torch import nn

from bootstap.runtime import sharding
from bootstap.runtime.dist import DistInfo
from bootstap.train.state import TrainState
from bootstap.train.teacher import EmaTeacher
from bootstap.train.train_config import TrainConf, compile_setting
from model.ops import compiling
from model.weights import DEFAULT, load_model

log = logging.getLogger("bootstap")


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("trainer.device=cuda but no CUDA device is available")
    return torch.device(name)


CPU_BF16_MIN_WIDTH = 128


def cpu_has_native_bf16() -> bool:
    """The CPU computes bf16 dot products natively (AVX512-BF16 or AMX): there bf16 matmuls run at 2.3-2.9x
    fp32 (bench/RESULTS.md); elsewhere they are emulated and slower."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line.split(":", 1)[1].split() for line in f if line.startswith("flags")), [])
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


def autocast_dtype(precision: str, device: torch.device, width: int | None = None) -> torch.dtype | None:
    """trainer.precision -> the autocast dtype (None: fp32). `auto`: bf16 on CUDA, and on a CPU with native
    bf16 for models of width >= `CPU_BF16_MIN_WIDTH` (the bundled size's step 1.45-1.58x faster, its
    200-step pretraining curve on fp32's: bench/RESULTS.md); fp32 otherwise. The teacher stays fp32 either
    way, the heads and the scan accumulate in fp32."""
    if precision == "bf16":
        return torch.bfloat16
    if precision != "auto":
        return None
    if device.type == "cuda":
        return torch.bfloat16
    if device.type == "cpu" and width is not None and width >= CPU_BF16_MIN_WIDTH and cpu_has_native_bf16():
        return torch.bfloat16
    return None


CPU_COMPILE_MIN_STEPS = 2000


def compile_decision(cfg: TrainConf, device: torch.device) -> tuple[bool, str]:
    """(compile?, why) for trainer.compile. `auto` compiles on CUDA, and on the CPU only for runs of at least
    `CPU_COMPILE_MIN_STEPS` steps: there the first step of each clip length pays ~1.5-2 min of compilation
    for ~0.1-0.15 s saved a step at the bundled size (bench/RESULTS.md), so shorter runs end sooner eager.
    FSDP runs stay eager under auto (compile with FSDP is untested here)."""
    setting = compile_setting(cfg.trainer.compile)
    if setting is True:
        return True, "trainer.compile=true"
    if setting is False:
        return False, "trainer.compile=false"
    if cfg.dist.fsdp:
        return False, "auto: FSDP runs eager"
    if device.type == "cuda":
        return True, "auto: CUDA"
    if cfg.trainer.steps >= CPU_COMPILE_MIN_STEPS:
        return True, f"auto: a CPU run of {cfg.trainer.steps} >= {CPU_COMPILE_MIN_STEPS} steps"
    return False, (f"auto: a CPU run of {cfg.trainer.steps} < {CPU_COMPILE_MIN_STEPS} steps, where compiling "
                   "costs more than it saves; trainer.compile=true forces it")


def build_model(cfg: TrainConf):
    """(student, description of where its weights came from)."""
    m = cfg.model
    overrides = dict(use_checkpointing=m.use_checkpointing, broadcast_query=m.broadcast_query,
                     forget_gate_clip=tuple(m.forget_gate_clip) if m.forget_gate_clip else None)
    size = dict(image_size=tuple(m.image_size), width=m.width, depth=m.depth, num_heads=m.num_heads,
                lru_width=m.lru_width, pos_init=m.pos_init)
    if m.random_init:
        from model.tapnext import TAPNextConfig

        return TAPNextConfig(**size, **overrides).build(), "random init (model.random_init)"
    if m.checkpoint is None and not DEFAULT.is_file():
        if cfg.trainer.init_checkpoint_required:
            raise ValueError(f"no model.checkpoint given and the bundled model {DEFAULT} is absent")
        overrides.update(size)
    return load_model(m.checkpoint, **overrides)


def build_optimizer(model: nn.Module, lr: float, weight_decay: float, betas=(0.9, 0.999), eps: float = 1e-8,
                    decay_norm_and_bias: bool = False) -> torch.optim.AdamW:
    """AdamW; by default no weight decay on norms, biases, tokens and 1-D parameters."""
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        (decay if decay_norm_and_bias or (p.ndim >= 2 and "token" not in name and "pos_emb" not in name) else no_decay).append(p)
    groups = [{"params": decay, "weight_decay": weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    return torch.optim.AdamW([g for g in groups if g["params"]], lr=lr, betas=tuple(betas), eps=eps,
                             foreach=True)


def build_state(cfg: TrainConf, info: DistInfo, device: torch.device) -> tuple[TrainState, str]:
    """A fresh TrainState (step 0) on `device`, wrapped for DDP/FSDP/compile; and the model's source.

    The global RNGs must be seeded before: they initialise a random model."""
    student, source = build_model(cfg)
    student.to(device)
    log.info("model: %s (%s parameters, image %s)", source, f"{sum(p.numel() for p in student.parameters()):,}",
             student.image_size)
    teacher = EmaTeacher(student).to(device)  # before any DDP wrapping; pretraining keeps it too: it is exported
    wrapped = sharding.wrap(student, teacher.module, info.enabled, cfg.dist.fsdp, device, info.local_rank)
    use, why = compile_decision(cfg, device)
    log.info("trainer.compile: %s (%s)", "on" if use else "off", why)
    if use:
        wrapped = compiling.compile_module(wrapped, device, "student")
        compiling.compile_in_place(teacher.module, device, "teacher")  # its state-dict keys stay as they are
    o = cfg.optim
    opt = build_optimizer(student, o.lr, o.weight_decay, o.betas, o.eps, o.decay_norm_and_bias)
    gen = torch.Generator().manual_seed(cfg.trainer.seed * 1000 + info.rank)
    return TrainState(student=wrapped, teacher=teacher, optimizer=opt, generator=gen), source
