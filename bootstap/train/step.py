"""One optimizer step as a function of (state, batch): no filesystem, no logging sinks.

Teacher forward on the clean clip -> pseudo-labels mapped into the student's view ->
student forward/backward (per-layer loss) on the real and synthetic streams, whole or in
windows carrying the recurrent state (`train.windows`, trainer.tbptt_window) -> clip ->
AdamW -> EMA. A non-finite loss or gradient norm skips the optimizer step (counted), and
`max_nonfinite` in a row stop the run with an error naming the step.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
from typing import Callable, ContextManager

import torch

from bootstap.runtime.sharding import unwrap
from bootstap.train.feed.batch_types import Batch
from bootstap.train.losses import supervised_targets
from bootstap.train.pseudo_labels import PseudoLabelConfig, make_pseudo_labels
from bootstap.train.schedules import cosine_ramp, warmup_cosine
from bootstap.train.state import TrainState
from bootstap.train.teacher import EmaTeacher
from bootstap.train.train_config import EmaConf, LossConf, OptimConf, TrainConf
from bootstap.train.windows import stream_backward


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
    tbptt_window: int = 0  # frames per back-propagation window (trainer.tbptt_window; 0 = the whole clip)

    @classmethod
    def from_conf(cls, cfg: TrainConf, autocast_dtype: torch.dtype | None = None) -> "StepConfig":
        return cls(total_steps=cfg.trainer.steps, optim=cfg.optim, ema=cfg.ema, loss=cfg.loss,
                   pseudo_label=cfg.pseudo_label, num_queries=cfg.data.num_queries,
                   max_nonfinite=cfg.trainer.max_nonfinite, autocast_dtype=autocast_dtype,
                   tbptt_window=cfg.trainer.tbptt_window)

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


def _micro_backward(state: TrainState, batch: Batch, cfg: StepConfig, metrics: dict, scale: float,
                    sync: Callable[[bool], ContextManager], last_micro: bool) -> float:
    """Forward + backward (x scale) of one micro-batch's streams; returns its weighted loss (unscaled)."""
    core = unwrap(state.student)  # through DDP and torch.compile wrappers
    nb, bs = core.num_bins, core.bin_size
    autocast = functools.partial(_autocast, next(core.parameters()).device, cfg.autocast_dtype)
    streams = []
    if batch.syn is not None:
        s = batch.syn
        tgt = supervised_targets(s.query_points, s.tracks_yx, s.visible, s.weight)
        streams.append(("syn", cfg.loss.syn_weight, s.video, s.query_points, tgt))
    if batch.real is not None and state.teacher is not None:
        r = batch.real
        teacher_fn = lambda v, q: _teacher_call(state.teacher, v, q, cfg.autocast_dtype)  # noqa: E731
        pl = make_pseudo_labels(teacher_fn, r.teacher_video, r.matrices, tuple(r.student_video.shape[2:4]),
                                cfg.num_queries, cfg.pseudo_label, state.generator, bs, r.weight, nb[0],
                                r.frame_valid, r.refine_frames, r.refine_hw)  # the teacher sees the whole clip
        for k, v in pl.stats.items():
            metrics.setdefault(k, []).append(v)
        streams.append(("real", cfg.loss.real_weight, r.student_video, pl.query_points, pl.targets))
    total = 0.0
    for i, (name, weight, video, queries, tgt) in enumerate(streams):
        terms = stream_backward(state.student, video, queries, tgt, nb, bs, cfg.loss, scale * weight,
                                cfg.tbptt_window, autocast, sync, last_stream=last_micro and i == len(streams) - 1)
        total += weight * terms["loss"]
        for k, v in terms.items():
            metrics.setdefault(f"{name}/{k}", []).append(v)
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
    def sync(last: bool):  # only the step's last forward all-reduces the accumulated gradients
        return contextlib.nullcontext() if last or not hasattr(student, "no_sync") else student.no_sync()

    for i, mb in enumerate(micro_batches):
        loss_sum += _micro_backward(state, mb, cfg, raw, 1.0 / n, sync, last_micro=i == n - 1) / n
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
