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


def run_cli(args, cwd, timeout=300, **env) -> subprocess.CompletedProcess:
    """`bootstap ARGS` in this process, as `run_cli_process` would run it (cwd, one thread, the exit code,
    stdout and stderr; an exception that escapes the CLI is a traceback on stderr and exit code 1).
    A CLI process costs 5-7 s before it does anything here (torch, then torch._dynamo, which the first
    optimizer imports); this costs nothing of that. With environment variables (read at start-up, like the
    kill points of test_train_kill) it runs as a process. `timeout` applies to processes only."""
    if env:
        return run_cli_process(args, cwd, timeout, **env)
    return run_in_process(args, cwd)


def run_cli_process(args, cwd, timeout=300, **env) -> subprocess.CompletedProcess:
    """`python -m bootstap.cli ARGS` as a process: for what needs one (signals, resource limits, a kill)."""
    return subprocess.run([sys.executable, "-m", "bootstap.cli", *args], cwd=cwd, env=cli_env(**env),
                          capture_output=True, text=True, timeout=timeout)


def run_in_process(args, cwd) -> subprocess.CompletedProcess:
    import contextlib
    import signal
    import tempfile
    import traceback

    import torch

    from bootstap.cli import main as cli

    saved = {"cwd": os.getcwd(), "env": dict(os.environ), "argv": list(sys.argv), "threads": torch.get_num_threads(),
             "signals": {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT, signal.SIGUSR1)}}
    with tempfile.TemporaryDirectory() as tmp:
        paths = [os.path.join(tmp, "out"), os.path.join(tmp, "err")]
        # both the Python streams and fds 1 and 2 (os.write, forked data workers) land in the files
        streams = [open(p, "a", buffering=1, encoding="utf-8", errors="replace") for p in paths]
        fds = [os.dup(1), os.dup(2)]
        try:
            for f, fd in zip(streams, (1, 2)):
                f.flush()
                os.dup2(f.fileno(), fd)
            os.chdir(cwd)
            os.environ["OMP_NUM_THREADS"] = "1"
            with contextlib.redirect_stdout(streams[0]), contextlib.redirect_stderr(streams[1]):
                try:
                    rc = cli([str(a) for a in args])
                except SystemExit as e:
                    rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
                except Exception:  # what a process would print before exiting with 1
                    traceback.print_exc()
                    rc = 1
        finally:
            for f in streams:
                f.flush()
            for fd, old in zip((1, 2), fds):
                os.dup2(old, fd)
                os.close(old)
            for f in streams:
                f.close()
            os.chdir(saved["cwd"])
            os.environ.clear()
            os.environ.update(saved["env"])
            sys.argv = saved["argv"]
            torch.set_num_threads(saved["threads"])
            for s, h in saved["signals"].items():
                signal.signal(s, h)
        out, err = (Path(p).read_text(encoding="utf-8", errors="replace") for p in paths)
    return subprocess.CompletedProcess(["bootstap", *map(str, args)], rc, out, err)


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
