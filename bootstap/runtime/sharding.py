"""Data parallelism: DDP (default) or FSDP (`dist.fsdp=true`, for models that do not fit a device).

Under FSDP the student and the EMA teacher are sharded the same way (every TRecViT block, then the
root), so the EMA update is shard-local with no communication (`EmaTeacher.update` works on local
shards). Checkpoints always hold full, unsharded state dicts (gathered collectively on save and
re-sharded on load), so a run saved under FSDP loads anywhere, exports like any other, and resumes.
"""

from __future__ import annotations

import torch
from torch import nn


def wrap(student: nn.Module, teacher: nn.Module, enabled: bool, fsdp: bool, device: torch.device,
         local_rank: int) -> nn.Module:
    """The module the step calls. The teacher was copied from the student before this."""
    if not enabled:
        return student
    if fsdp:
        from torch.distributed.fsdp import fully_shard

        for model in (student, teacher):
            for blk in model.blocks:
                fully_shard(blk)
            fully_shard(model)
        return student
    from torch.nn.parallel import DistributedDataParallel as DDP

    # the only buffer is the fixed sincos table: nothing to broadcast
    return DDP(student, device_ids=[local_rank] if device.type == "cuda" else None, broadcast_buffers=False)


def unwrap(model):
    """The TAPNext inside DDP / torch.compile wrappers (`bare`), or a TypeError."""
    core = bare(model)
    if not hasattr(core, "image_size"):
        raise TypeError(f"{type(core).__name__} is not a TAPNext (no image_size)")
    return core


def is_sharded(model: nn.Module) -> bool:
    return any(hasattr(p, "to_local") for p in model.parameters())


WRAPPER_PREFIXES = ("_orig_mod.", "module.")  # torch.compile's and DDP's


def bare(model: nn.Module) -> nn.Module:
    """`model` without its torch.compile / DDP wrappers, so that saved keys are the model's own whichever
    way a run wraps it (a compiled run resumed eager, a DDP run resumed in one process)."""
    from torch.nn.parallel import DistributedDataParallel as DDP

    while True:
        inner = getattr(model, "_orig_mod", None) or (model.module if isinstance(model, DDP) else None)
        if inner is None:
            return model
        model = inner


def own_keys(sd: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Keys saved through a wrapper before `bare` existed, without its prefixes."""
    out = {}
    for k, v in sd.items():
        while k.startswith(WRAPPER_PREFIXES):
            k = k.split(".", 1)[1]
        out[k] = v
    return out


def full_state_dict(model: nn.Module) -> dict[str, torch.Tensor]:
    """Plain tensors on the CPU under the model's own keys (a collective under FSDP: every rank must call it)."""
    model = bare(model)
    if not is_sharded(model):
        return {k: v.detach().cpu() for k, v in model.state_dict().items()}
    from torch.distributed.checkpoint.state_dict import StateDictOptions, get_model_state_dict

    return get_model_state_dict(model, options=StateDictOptions(full_state_dict=True, cpu_offload=True,
                                                                broadcast_from_rank0=False))


def load_full_state_dict(model: nn.Module, sd: dict[str, torch.Tensor]) -> None:
    model, sd = bare(model), own_keys(sd)
    if not is_sharded(model):
        model.load_state_dict(sd)
        return
    from torch.distributed.checkpoint.state_dict import StateDictOptions, set_model_state_dict

    set_model_state_dict(model, sd, options=StateDictOptions(full_state_dict=True))


def optimizer_state_dict(model: nn.Module, opt: torch.optim.Optimizer) -> dict:
    if not is_sharded(model):
        return opt.state_dict()
    from torch.distributed.checkpoint.state_dict import StateDictOptions, get_optimizer_state_dict

    return get_optimizer_state_dict(model, opt, options=StateDictOptions(full_state_dict=True, cpu_offload=True))


def load_optimizer_state_dict(model: nn.Module, opt: torch.optim.Optimizer, sd: dict) -> None:
    if not is_sharded(model):
        opt.load_state_dict(sd)
        return
    from torch.distributed.checkpoint.state_dict import StateDictOptions, set_optimizer_state_dict

    set_optimizer_state_dict(model, opt, sd, options=StateDictOptions(full_state_dict=True))


def local(p: torch.Tensor) -> torch.Tensor:
    """A parameter's local shard (the tensor itself when not sharded)."""
    return p.to_local() if hasattr(p, "to_local") else p


def plain_model(model: nn.Module, rank: int) -> nn.Module | None:
    """The model itself when it is not sharded; else (a collective) an unsharded copy on rank 0
    and None elsewhere, for rank-0 evaluation, panels and export."""
    if not is_sharded(model):
        return model
    sd = full_state_dict(model)
    if rank != 0:
        return None
    plain = type(model)(**{**model.config.__dict__, "use_checkpointing": False})
    plain.load_state_dict(sd)
    return plain.eval()
