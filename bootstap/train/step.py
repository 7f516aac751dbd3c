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

from bootstap.runtime.sharding import unwrap
from bootstap.train.feed.batch_types import Batch
from bootstap.train.losses import supervised_targets, tracking_loss
from bootstap.train.pseudo_labels import PseudoLabelConfig, make_pseudo_labels
from bootstap.train.schedules import cosine_ramp, warmup_cosine
from bootstap.train.state import TrainState
from bootstap.train.teacher import EmaTeacher
from bootstap.train.train_config import EmaConf, LossConf, OptimConf, TrainConf


@dataclasses.dataclass
class StepConfig:
    """The step's settings: the typed config sections themselves, plus what the loop derives."""

    total_steps: int
    optim: OptimConf = dataclasses.field(default_factory=OptimConf)
    ema: EmaConf = dataclasses.field(default_factory=EmaConf)
    loss: LossConf = dataclasses.field(default_factory=LossConf)
    pseudo_label: PseudoLabelConfig = dataclasses.field(default_factory=PseudoLabelConfig)
    num_queries: int = 32  # teacher queries per real clip (data.num_queries)
    max_nonfinite: int = 5
    autocast_dtype: torch.dtype | None = None

    @classmethod
    def from_conf(cls, cfg: TrainConf, autocast_dtype: torch.dtype | None = None) -> "StepConfig":
        return cls(total_steps=cfg.trainer.steps, optim=cfg.optim, ema=cfg.ema, loss=cfg.loss,
                   pseudo_label=cfg.pseudo_label, num_queries=cfg.data.num_queries,
                   max_nonfinite=cfg.trainer.max_nonfinite, autocast_dtype=autocast_dtype)

    def lr_at(self, step: int) -> float:
        o = self.optim
        return warmup_cosine(step, self.total_steps, o.lr, o.warmup_steps, o.final_lr_ratio)

    def momentum_at(self, step: int) -> float:
        return cosine_ramp(step, self.total_steps, self.ema.momentum, self.ema.final_momentum)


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
        total = total + cfg.loss.syn_weight * terms["loss"]
        for k, v in terms.items():
            metrics.setdefault(f"syn/{k}", []).append(float(v.detach()))
    if batch.real is not None and state.teacher is not None:
        r = batch.real
        teacher_fn = lambda v, q: _teacher_call(state.teacher, v, q, cfg.autocast_dtype)  # noqa: E731
        pl = make_pseudo_labels(teacher_fn, r.teacher_video, r.matrices, tuple(r.student_video.shape[2:4]),
                                cfg.num_queries, cfg.pseudo_label, state.generator, bs, r.weight, nb[0],
                                r.frame_valid, r.refine_frames, r.refine_hw)
        with _autocast(dev, cfg.autocast_dtype):
            out = state.student(r.student_video, pl.query_points, return_intermediates=cfg.loss.per_layer)
        terms = tracking_loss(out, pl.targets, nb, bs, cfg.loss)
        total = total + cfg.loss.real_weight * terms["loss"]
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
    norm = torch.nn.utils.clip_grad_norm_(params, cfg.optim.grad_clip if cfg.optim.grad_clip > 0 else math.inf)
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


__all__ = ["StepConfig", "NonFiniteError", "train_step"]
