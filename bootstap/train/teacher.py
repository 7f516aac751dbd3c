"""The EMA teacher: a frozen copy of the student, always in eval mode, outside the optimizer.

Built from the student before any DDP/FSDP wrapping. The update is one foreach call per
optimizer step, theta_T <- m * theta_T + (1 - m) * theta_S, on float32 weights. Under DDP
every rank holds identical student weights after the optimizer step, so the teachers stay
identical with no communication.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from bootstap.runtime.sharding import local, unwrap


class EmaTeacher(nn.Module):
    def __init__(self, student: nn.Module):
        super().__init__()
        self.module = copy.deepcopy(student).float()
        self.module.requires_grad_(False)
        self.module.eval()

    def train(self, mode: bool = True) -> "EmaTeacher":  # the teacher never leaves eval mode
        super().train(False)
        self.module.eval()
        return self

    @torch.no_grad()
    def forward(self, *args, **kwargs):
        return self.module(*args, **kwargs)

    @torch.no_grad()
    def update(self, student: nn.Module, momentum: float) -> None:
        """EMA of the parameters; buffers (the fixed sincos table) are copied."""
        # local shards under FSDP (student and teacher are sharded alike): no communication. The
        # root of an FSDP module can stay unsharded after a forward without a backward: reshard first.
        for m in (self.module, unwrap(student)):
            if hasattr(m, "reshard"):
                m.reshard()
        t_params = [local(p) for p in self.module.parameters()]
        s_params = [local(p.detach()).float() for p in unwrap(student).parameters()]
        if len(t_params) != len(s_params):
            raise RuntimeError(f"teacher has {len(t_params)} parameter tensors, student {len(s_params)}")
        if momentum == 1.0:
            return
        torch._foreach_mul_(t_params, momentum)
        torch._foreach_add_(t_params, s_params, alpha=1.0 - momentum)
