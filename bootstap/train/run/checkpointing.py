"""Run checkpoints: atomic per-step directories with a completion marker, keep-last-k.

Layout: <run>/checkpoints/step-0000120/{state.pt, config.yaml, meta.json, COMPLETE}. A
checkpoint is written under a temporary name, fsynced, marked complete and only then
renamed into place, so a crash in the middle of a save leaves the previous one selected.
Temporary and trash directories a killed process left behind are removed by `clean` and
`prune`.

`state.pt` is a dict of stateful parts (`gather` / `restore`): replicated parts (student,
teacher, optimizer, counters: one copy, from rank 0) and per-rank parts (data, rng: a list
indexed by rank, so each rank resumes its own stream).
"""

from __future__ import annotations

import io
import json
import logging
import os
import re
import shutil
import subprocess
from pathlib import Path
from typing import Any, Mapping

import torch

from bootstap.runtime import dist
from bootstap.runtime.faults import kill_point
from bootstap.train.state import Stateful
from model.files import durable_write, fsync_dir

log = logging.getLogger(__name__)


class ResumeError(ValueError):
    """A checkpoint this run cannot resume from (e.g. written at another world size)."""

MARKER = "COMPLETE"
_NAME = re.compile(r"^step-(\d{7,})$")


def step_dir(root: Path, step: int) -> Path:
    return Path(root) / f"step-{step:07d}"


def complete_checkpoints(root: Path) -> list[tuple[int, Path]]:
    root = Path(root)
    if not root.is_dir():
        return []
    found = []
    for p in root.iterdir():
        m = _NAME.match(p.name)
        if m and (p / MARKER).is_file():
            found.append((int(m.group(1)), p))
    return sorted(found)


def latest(root: Path) -> Path | None:
    found = complete_checkpoints(root)
    return found[-1][1] if found else None


def save(root: Path, step: int, state: dict[str, Any], config_yaml: str, meta: dict[str, Any], keep: int = 2) -> Path:
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    final = step_dir(root, step)
    tmp = root / f".tmp-{final.name}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        # serialised in memory, then written: a failing write is then the file system's OSError (WriteFailed,
        # naming the file), not the zip writer's "unexpected pos" RuntimeError
        buf = io.BytesIO()
        torch.save(state, buf)
        durable_write(tmp / "state.pt", buf.getbuffer())
        durable_write(tmp / "config.yaml", config_yaml)
        durable_write(tmp / "meta.json", json.dumps(meta, indent=2, default=str))
        kill_point("ckpt_before_marker", step)
        durable_write(tmp / MARKER, f"{step}\n")
        fsync_dir(tmp)
        kill_point("ckpt_before_rename", step)
        trash = None
        if final.exists():  # move the old copy aside first: there is always a complete one on disk
            trash = root / f".trash-{final.name}-{os.getpid()}"
            os.rename(final, trash)
        os.rename(tmp, final)
        fsync_dir(root)
        if trash is not None:
            shutil.rmtree(trash, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    kill_point("ckpt_before_prune", step)
    prune(root, keep)
    return final


def prune(root: Path, keep: int) -> None:
    """Keep the newest `keep` complete checkpoints; drop what crashed processes left behind."""
    found = complete_checkpoints(root)
    for _, p in found[:-keep] if keep > 0 else []:
        # out of the step-* names first (one atomic rename), so a kill mid-delete never leaves a folder that has
        # its marker but not its state; `clean` removes the trash at the next start
        trash = p.parent / f".trash-{p.name}-{os.getpid()}"
        os.rename(p, trash)
        shutil.rmtree(trash, ignore_errors=True)
    clean(root, all_processes=False)


def clean(root: Path, all_processes: bool = True) -> list[Path]:
    """Remove temporary (`.tmp-step-*`) and trash (`.trash-step-*`) directories: those of every
    process at start-up, only other processes' ones otherwise. Returns what was removed."""
    root = Path(root)
    removed = []
    for pattern in (".tmp-step-*", ".trash-step-*"):
        for p in root.glob(pattern):
            if all_processes or p.name.rsplit("-", 1)[-1] != str(os.getpid()):
                shutil.rmtree(p, ignore_errors=True)
                removed.append(p)
    return removed


def load(path: Path) -> dict[str, Any]:
    path = Path(path)
    if not (path / MARKER).is_file():
        raise ValueError(f"{path}: not a complete checkpoint (no {MARKER} marker)")
    try:
        state = torch.load(path / "state.pt", map_location="cpu", weights_only=False)
    except Exception as e:
        raise ValueError(f"{path / 'state.pt'}: unreadable checkpoint ({type(e).__name__}: {e})") from None
    if "counters" not in state and "step" in state:  # written before the counters were one part
        state["counters"] = {k: state.pop(k, 0) for k in ("step", "nonfinite_in_row", "nonfinite_total")}
    return state


def gather(parts: Mapping[str, Stateful], rank_parts: Mapping[str, Stateful]) -> dict[str, Any]:
    """The state dicts of `parts` (identical on every rank; full tensors on rank 0 under FSDP)
    and, under `rank_parts`' names, a list of every rank's state. Every rank must call it."""
    state = {name: part.state_dict() for name, part in parts.items()}
    per_rank = dist.all_gather_object({name: part.state_dict() for name, part in rank_parts.items()})
    state.update({name: [r[name] for r in per_rank] for name in rank_parts})
    return state


def restore(state: Mapping[str, Any], parts: Mapping[str, Stateful], rank_parts: Mapping[str, Stateful],
            rank: int, world_size: int, where: object = "the checkpoint") -> None:
    for name, part in rank_parts.items():
        if len(state[name]) != world_size:
            raise ResumeError(f"{where} was written by {len(state[name])} rank(s), this run has "
                              f"{world_size}: resume with the same world size, or start a new hydra.run.dir")
    for name, part in parts.items():
        part.load_state_dict(state[name])
    for name, part in rank_parts.items():
        part.load_state_dict(state[name][rank])


def code_version() -> str:
    """The git commit of the code (recorded with every checkpoint and export)."""
    try:
        root = Path(__file__).resolve().parents[2]
        return subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=5).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"
