"""Helpers for the trainer tests: run the real CLI (this checkout's code) on a tiny model."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CONF = REPO / "conf"
TINY_OVERRIDES = ["experiment=debug", "eval=none"]


def cli_env(**extra: str) -> dict[str, str]:
    """The environment of a CLI subprocess: one thread, and this checkout first on the path."""
    path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH", "")) if p)
    return dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=path, **extra)


def run_cli(args, cwd, timeout=300, **env):
    return subprocess.run([sys.executable, "-m", "bootstap.cli", *args], cwd=cwd, env=cli_env(**env),
                          capture_output=True, text=True, timeout=timeout)


def free_port() -> int:
    """A TCP port nothing listens on now (fixed ports clash when two suites run at once)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def torchrun(args, cwd, port, timeout=600):
    return subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2",
                           f"--master_port={port}", "-m", "bootstap.cli", "train", *args], cwd=cwd, env=cli_env(),
                          capture_output=True, text=True, timeout=timeout)


def rows(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def losses(run_dir: Path) -> list[float]:
    return [r["loss"] for r in rows(run_dir) if "loss" in r]


def wait_for_rows(run_dir: Path, n: int, timeout: float, poll: float = 0.05) -> bool:
    """Wait until the run's metrics.jsonl has `n` rows (a training that is under way); False on timeout."""
    import time

    metrics = Path(run_dir) / "metrics.jsonl"
    deadline = time.time() + timeout
    while time.time() < deadline:
        if metrics.is_file() and metrics.read_text().count("\n") >= n:
            return True
        time.sleep(poll)
    return False
