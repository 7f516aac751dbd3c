"""Process-group setup from torchrun / SLURM environment variables, rank helpers."""

from __future__ import annotations

import dataclasses
import datetime
import os
from typing import Any

import torch
import torch.distributed as dist


@dataclasses.dataclass
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def env_info() -> DistInfo:
    """Rank and world size from torchrun (RANK/WORLD_SIZE/LOCAL_RANK) or SLURM (SLURM_PROCID/NTASKS)."""
    env = os.environ
    if "WORLD_SIZE" in env:
        return DistInfo(int(env.get("RANK", 0)), int(env["WORLD_SIZE"]), int(env.get("LOCAL_RANK", 0)))
    if "SLURM_NTASKS" in env and int(env["SLURM_NTASKS"]) > 1:
        return DistInfo(int(env["SLURM_PROCID"]), int(env["SLURM_NTASKS"]), int(env.get("SLURM_LOCALID", 0)))
    return DistInfo()


def init(backend: str = "auto", device_type: str = "cpu", timeout_min: int = 30) -> DistInfo:
    info = env_info()
    if info.enabled and not dist.is_initialized():
        if backend == "auto":
            backend = "nccl" if device_type == "cuda" else "gloo"
        if "MASTER_ADDR" not in os.environ:  # SLURM without torchrun: first node of the allocation
            os.environ.setdefault("MASTER_ADDR", os.environ.get("SLURM_LAUNCH_NODE_IPADDR", "127.0.0.1"))
            os.environ.setdefault("MASTER_PORT", "29500")
        os.environ.setdefault("RANK", str(info.rank))
        os.environ.setdefault("WORLD_SIZE", str(info.world_size))
        timeout = datetime.timedelta(minutes=timeout_min)
        dist.init_process_group(backend, timeout=timeout, **_attempt_store(info, timeout))
        if device_type == "cuda":
            torch.cuda.set_device(info.local_rank)
    return info


def _attempt_store(info: DistInfo, timeout: datetime.timedelta) -> dict[str, Any]:
    """Under torchrun, the env:// store with a prefix per restart of the worker group.

    The elastic agent serves one TCPStore for the whole job and its workers join it without a per-attempt
    prefix (torch 2.14), so a group restarted after a rank died read the dead group's keys: rank 0 dialled the
    old rank 1's gloo port and failed ("Connection refused"), and `--max-restarts` never recovered a run.
    Keys under `bootstap/attempt-<TORCHELASTIC_RESTART_COUNT>/` are this attempt's only.
    Elsewhere (SLURM without torchrun, one process): `{}`, torch's own env:// rendezvous."""
    attempt = os.environ.get("TORCHELASTIC_RESTART_COUNT")
    if attempt is None:
        return {}
    store, _, _ = next(dist.rendezvous("env://", info.rank, info.world_size, timeout=timeout))
    return {"store": dist.PrefixStore(f"bootstap/attempt-{attempt}", store), "rank": info.rank,
            "world_size": info.world_size}


def barrier() -> None:
    if dist.is_initialized():
        dist.barrier()


def mean_across_ranks(values: dict[str, float]) -> dict[str, float]:
    """Average scalar metrics over ranks (identity when not distributed)."""
    if not dist.is_initialized() or not values:
        return values
    keys = sorted(values)
    t = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64, device=_collective_device())
    dist.all_reduce(t)
    t /= dist.get_world_size()
    return dict(zip(keys, t.tolist()))


def _collective_device() -> torch.device:
    """NCCL reduces only CUDA tensors; gloo takes CPU ones."""
    if dist.get_backend() == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def any_rank(flag: bool) -> bool:
    """True on every rank when `flag` is true on any rank (so all ranks take the same branch)."""
    if not dist.is_initialized():
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=_collective_device())
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item() > 0)


def all_gather_object(obj: Any) -> list[Any]:
    """Every rank's `obj`, in rank order ([obj] when not distributed)."""
    if not dist.is_initialized():
        return [obj]
    out: list[Any] = [None] * dist.get_world_size()
    dist.all_gather_object(out, obj)
    return out


def shutdown() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()
