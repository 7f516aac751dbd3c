"""Training checkpoints: atomic per-step directories with a completion marker, keep-last-k.

Layout: <run>/checkpoints/step-0000120/{state.pt, config.yaml, meta.json, COMPLETE}. A
checkpoint is written under a temporary name, fsynced, marked complete and only then
renamed into place, so a crash in the middle of a save leaves the previous one selected.
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
from pathlib import Path
from typing import Any

import torch

log = logging.getLogger(__name__)

MARKER = "COMPLETE"
_NAME = re.compile(r"^step-(\d{7,})$")


def step_dir(root: Path, step: int) -> Path:
    return Path(root) / f"step-{step:07d}"


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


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
        with open(tmp / "state.pt", "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        for name, text in (("config.yaml", config_yaml), ("meta.json", json.dumps(meta, indent=2, default=str))):
            with open(tmp / name, "w") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
        with open(tmp / MARKER, "w") as f:
            f.write(f"{step}\n")
            f.flush()
            os.fsync(f.fileno())
        _fsync_dir(tmp)
        trash = None
        if final.exists():  # move the old copy aside first: there is always a complete one on disk
            trash = root / f".trash-{final.name}-{os.getpid()}"
            os.rename(final, trash)
        os.rename(tmp, final)
        _fsync_dir(root)
        if trash is not None:
            shutil.rmtree(trash, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    prune(root, keep)
    return final


def prune(root: Path, keep: int) -> None:
    found = complete_checkpoints(root)
    for _, p in found[:-keep] if keep > 0 else []:
        shutil.rmtree(p, ignore_errors=True)
    for p in Path(root).glob(".tmp-step-*"):
        if p.name.rsplit("-", 1)[-1] != str(os.getpid()):
            shutil.rmtree(p, ignore_errors=True)  # left behind by a crashed process


def load(path: Path) -> dict[str, Any]:
    path = Path(path)
    if not (path / MARKER).is_file():
        raise ValueError(f"{path}: not a complete checkpoint (no {MARKER} marker)")
    try:
        return torch.load(path / "state.pt", map_location="cpu", weights_only=False)
    except Exception as e:
        raise ValueError(f"{path / 'state.pt'}: unreadable checkpoint ({type(e).__name__}: {e})") from None
