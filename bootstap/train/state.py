"""What a training run is made of between two steps: student, teacher, optimizer, counters, RNG.

`TrainState` is what `train_step` advances. Its `state_dict()` / `load_state_dict()` are
the run checkpoint's replicated parts (identical on every rank, written by rank 0); the RNG
is a per-rank part (`RngState`), like the data stream's state. `bootstap.train.run.checkpointing`
saves and restores any dict of such parts without knowing what they are.

    state = TrainState(student, EmaTeacher(student), optimizer, generator)
    sd = state.state_dict()  # {"student", "teacher", "optimizer", "counters"}; a collective under FSDP
"""

from __future__ import annotations

import dataclasses
import hashlib
import random
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from bootstap.runtime import sharding
from bootstap.train.teacher import EmaTeacher


class Stateful(Protocol):
    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


class ModuleState:
    """A (possibly FSDP-sharded) module as full CPU tensors: gathered on save, re-sharded on load."""

    def __init__(self, module: nn.Module):
        self.module = module

    def state_dict(self) -> dict[str, torch.Tensor]:
        return sharding.full_state_dict(self.module)  # under FSDP: every rank calls, rank 0 receives

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        sharding.load_full_state_dict(self.module, state)


class OptimizerState:
    def __init__(self, module: nn.Module, optimizer: torch.optim.Optimizer):
        self.module, self.optimizer = module, optimizer

    def state_dict(self) -> dict[str, Any]:
        return sharding.optimizer_state_dict(self.module, self.optimizer)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        sharding.load_optimizer_state_dict(self.module, self.optimizer, state)


@dataclasses.dataclass
class TrainState:
    student: nn.Module  # the module the step calls: possibly DDP / FSDP / torch.compile wrapped
    teacher: EmaTeacher | None  # None for supervised pretraining without an EMA
    optimizer: torch.optim.Optimizer
    generator: torch.Generator  # pseudo-label randomness (queries, re-sampling)
    step: int = 0
    nonfinite_in_row: int = 0
    nonfinite_total: int = 0

    _COUNTERS = ("step", "nonfinite_in_row", "nonfinite_total")

    def parts(self) -> dict[str, Stateful]:
        """The replicated parts, in the order every rank gathers them (collectives under FSDP)."""
        core = sharding.unwrap(self.student)
        parts: dict[str, Stateful] = {"student": ModuleState(core)}
        if self.teacher is not None:
            parts["teacher"] = ModuleState(self.teacher.module)
        parts["optimizer"] = OptimizerState(core, self.optimizer)
        parts["counters"] = _Counters(self)
        return parts

    def state_dict(self) -> dict[str, Any]:
        return {name: part.state_dict() for name, part in self.parts().items()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name, part in self.parts().items():
            part.load_state_dict(state[name])


class _Counters:
    def __init__(self, state: TrainState):
        self.state = state

    def state_dict(self) -> dict[str, int]:
        return {k: getattr(self.state, k) for k in TrainState._COUNTERS}

    def load_state_dict(self, counters: dict[str, int]) -> None:
        for k in TrainState._COUNTERS:
            setattr(self.state, k, int(counters.get(k, 0)))


class RngState:
    """This process's random streams: torch, numpy, python, CUDA, and the step's own generator."""

    def __init__(self, generator: torch.Generator):
        self.generator = generator

    def state_dict(self) -> dict[str, Any]:
        return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate(),
                "generator": self.generator.get_state(),
                "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        torch.set_rng_state(state["torch"])
        np.random.set_state(state["numpy"])
        random.setstate(state["python"])
        self.generator.set_state(state["generator"])
        if state.get("cuda") is not None and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(state["cuda"])


def digest(state_dict: dict[str, torch.Tensor]) -> str:
    """A short hash of a state dict's values (ranks compare their teachers with it)."""
    h = hashlib.sha256()
    for k in sorted(state_dict):
        h.update(state_dict[k].detach().cpu().numpy().tobytes())
    return h.hexdigest()[:16]
