"""One optimizer step as a function of (state, batch): no filesystem, no logging sinks.

Teacher forward on the clean clip -> pseudo-labels mapped into the student's view ->
student forward/backward (per-layer loss) on the real and synthetic streams -> clip ->
AdamW -> EMA. A non-finite loss or gradient norm skips the optimizer step (counted), and
`max_nonfinite` in a row stop the run with an error naming the step.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math

import torch
from torch import nn

from bootstap.train.losses import LossWeights, Targets, supervised_targets, tracking_loss
from bootstap.train.pseudo_labels import PseudoLabelConfig, make_pseudo_labels
from bootstap.train.schedules import cosine_ramp, warmup_cosine
from bootstap.runtime.sharding import unwrap
from bootstap.train.teacher import EmaTeacher


@dataclasses.dataclass
class RealBatch:
    teacher_video: torch.Tensor  # [B, T, h, w, 3] in [-1, 1]: clean full frame at model size
    student_video: torch.Tensor  # [B, T, h, w, 3] in [-1, 1]: warped + corrupted view
    matrices: torch.Tensor  # [B, T, 3, 3]: teacher raster (x, y) -> student raster (x, y)
    weight: torch.Tensor  # [B]: 0 for a bad clip (kept in the batch so ranks stay in step)
    frame_valid: torch.Tensor  # bool [B, T]: False on padded frames (data.pad_short), never supervised


@dataclasses.dataclass
class SynBatch:
    video: torch.Tensor  # [B, T, h, w, 3] in [-1, 1]
    query_points: torch.Tensor  # [B, Q, 3] (t, y, x) model pixels
    tracks_yx: torch.Tensor  # [B, T, Q, 2] (y, x) model pixels
    visible: torch.Tensor  # [B, T, Q] bool
    weight: torch.Tensor  # [B, Q]


@dataclasses.dataclass
class Batch:
    real: RealBatch | None = None
    syn: SynBatch | None = None

    def to(self, device: torch.device) -> "Batch":
        def move(x):
            if x is None:
                return None
            return type(x)(**{k: v.to(device, non_blocking=True) for k, v in dataclasses.asdict(x).items()})

        return Batch(move(self.real), move(self.syn))


@dataclasses.dataclass
class StepConfig:
    total_steps: int
    lr: float
    warmup_steps: int = 0
    final_lr_ratio: float = 0.0
    grad_clip: float = 1.0
    momentum_start: float = 0.99
    momentum_end: float = 0.99
    num_queries: int = 32
    real_weight: float = 1.0
    syn_weight: float = 1.0
    loss: LossWeights = dataclasses.field(default_factory=LossWeights)
    pseudo_label: PseudoLabelConfig = dataclasses.field(default_factory=PseudoLabelConfig)
    autocast_dtype: torch.dtype | None = None
    max_nonfinite: int = 5

    def lr_at(self, step: int) -> float:
        return warmup_cosine(step, self.total_steps, self.lr, self.warmup_steps, self.final_lr_ratio)

    def momentum_at(self, step: int) -> float:
        return cosine_ramp(step, self.total_steps, self.momentum_start, self.momentum_end)


@dataclasses.dataclass
class TrainState:
    student: nn.Module  # possibly DDP-wrapped
    teacher: EmaTeacher | None  # None for supervised pretraining without an EMA
    optimizer: torch.optim.Optimizer
    generator: torch.Generator  # pseudo-label randomness (queries, re-sampling)
    step: int = 0
    nonfinite_in_row: int = 0
    nonfinite_total: int = 0


class NonFiniteError(RuntimeError):
    pass


def _autocast(device: torch.device, dtype: torch.dtype | None):
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device.type, dtype=dtype)


def _micro_loss(state: TrainState, batch: Batch, cfg: StepConfig, metrics: dict) -> torch.Tensor:
    core = unwrap(state.student)  # through DDP and torch.compile wrappers
    dev = next(core.parameters()).device
    total = torch.zeros((), device=dev)
    nb, bs = core.num_bins, core.bin_size
    if batch.syn is not None:
        s = batch.syn
        tgt = supervised_targets(s.query_points, s.tracks_yx, s.visible, s.weight)
        with _autocast(dev, cfg.autocast_dtype):
            out = state.student(s.video, s.query_points, return_intermediates=cfg.loss.per_layer)
        terms = tracking_loss(out, tgt, nb, bs, cfg.loss)
        total = total + cfg.syn_weight * terms["loss"]
        for k, v in terms.items():
            metrics.setdefault(f"syn/{k}", []).append(float(v.detach()))
    if batch.real is not None and state.teacher is not None:
        r = batch.real
        teacher_fn = lambda v, q: _teacher_call(state.teacher, v, q, cfg.autocast_dtype)  # noqa: E731
        pl = make_pseudo_labels(teacher_fn, r.teacher_video, r.matrices, tuple(r.student_video.shape[2:4]),
                                cfg.num_queries, cfg.pseudo_label, state.generator, bs, r.weight, nb[0],
                                r.frame_valid)
        with _autocast(dev, cfg.autocast_dtype):
            out = state.student(r.student_video, pl.query_points, return_intermediates=cfg.loss.per_layer)
        terms = tracking_loss(out, pl.targets, nb, bs, cfg.loss)
        total = total + cfg.real_weight * terms["loss"]
        for k, v in terms.items():
            metrics.setdefault(f"real/{k}", []).append(float(v.detach()))
        for k, v in pl.stats.items():
            metrics.setdefault(k, []).append(v)
    return total


def _teacher_call(teacher: EmaTeacher, video, queries, dtype):
    with torch.no_grad(), _autocast(video.device, dtype):
        return teacher(video, queries)


def train_step(state: TrainState, micro_batches: list[Batch], cfg: StepConfig) -> dict[str, float]:
    """One optimizer step over `micro_batches` (gradient accumulation). Returns scalar metrics."""
    student = state.student
    student.train()
    params = [p for p in student.parameters() if p.requires_grad]
    raw: dict[str, list[float]] = {}
    loss_sum = 0.0
    n = len(micro_batches)
    for i, mb in enumerate(micro_batches):
        sync = contextlib.nullcontext() if i == n - 1 or not hasattr(student, "no_sync") else student.no_sync()
        with sync:
            loss = _micro_loss(state, mb, cfg, raw) / n
            loss.backward()
        loss_sum += float(loss.detach())
    norm = torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip if cfg.grad_clip > 0 else math.inf)
    grad_norm = float(norm.full_tensor() if hasattr(norm, "full_tensor") else norm)  # DTensor under FSDP
    lr = cfg.lr_at(state.step)
    momentum = cfg.momentum_at(state.step)
    skipped = not (math.isfinite(loss_sum) and math.isfinite(grad_norm))
    if skipped:
        state.nonfinite_in_row += 1
        state.nonfinite_total += 1
        state.optimizer.zero_grad(set_to_none=True)
        if state.nonfinite_in_row >= cfg.max_nonfinite:
            raise NonFiniteError(
                f"step {state.step}: loss or gradient norm non-finite for {state.nonfinite_in_row} steps in a row "
                f"(loss {loss_sum}, grad norm {grad_norm}); lower optim.lr or check the data")
    else:
        state.nonfinite_in_row = 0
        for group in state.optimizer.param_groups:
            group["lr"] = lr * group.get("lr_scale", 1.0)
        state.optimizer.step()
        state.optimizer.zero_grad(set_to_none=True)
        if state.teacher is not None:
            state.teacher.update(student, momentum)
    state.step += 1
    metrics = {k: sum(v) / len(v) for k, v in raw.items()}
    metrics.update(loss=loss_sum, lr=lr, momentum=momentum, grad_norm=grad_norm, skipped=float(skipped),
                   nonfinite_total=float(state.nonfinite_total))
    return metrics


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


__all__ = ["Batch", "RealBatch", "SynBatch", "StepConfig", "TrainState", "Targets", "train_step", "build_optimizer",
           "NonFiniteError"]
