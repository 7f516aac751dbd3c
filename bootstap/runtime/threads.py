"""The intra-op thread count of a training process, chosen from the cores it can actually use.

torch's default is one OpenMP thread per core of the machine. On a machine that is already
busy that is the worst choice: every parallel region waits at a barrier for a thread the OS has
descheduled, and steps get 4-30x slower (bench/RESULTS.md, "Threads"). So, unless the user
chose (`trainer.threads=N`, or OMP_NUM_THREADS in the environment):

  cores  = the CPUs this process may run on (sched_getaffinity), capped by a cgroup CPU quota,
           shared among the ranks of a node (LOCAL_WORLD_SIZE);
  free   = cores minus the load of other processes (the 1-minute load average at start-up);
  threads = free, minus one for the prefetch thread when there is one (data.prefetch > 0), or minus
            one per data worker process (data.num_workers > 0), when more than one core is free;
            at least 1.

OpenCV (decoding, resizing, augmentation warps) gets one thread when the data is prepared in
the background or the cores are shared, so that it does not fight torch for them. The choice
is made once, at start-up, and logged.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger("bootstap")


@dataclass
class ThreadChoice:
    torch_threads: int
    opencv_threads: int | None  # None: OpenCV's default left alone
    reason: str

    def describe(self) -> str:
        cv = "default" if self.opencv_threads is None else str(self.opencv_threads)
        return f"threads: torch {self.torch_threads} intra-op, OpenCV {cv} ({self.reason})"


def cgroup_cpu_limit() -> float | None:
    """CPUs allowed by a cgroup quota (v2 cpu.max or v1 cfs_quota_us / cfs_period_us), or None."""
    try:
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()[:2]
        return None if quota == "max" else int(quota) / int(period)
    except (OSError, ValueError):
        pass
    try:
        quota = int(Path("/sys/fs/cgroup/cpu/cpu.cfs_quota_us").read_text())
        period = int(Path("/sys/fs/cgroup/cpu/cpu.cfs_period_us").read_text())
        return quota / period if quota > 0 and period > 0 else None
    except (OSError, ValueError):
        return None


def available_cores() -> int:
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        cores = os.cpu_count() or 1
    limit = cgroup_cpu_limit()
    if limit is not None:
        cores = min(cores, max(1, math.ceil(limit)))
    return max(1, cores)


def other_load() -> float:
    """Runnable tasks of other processes, from the 1-minute load average (0 where unknown)."""
    try:
        return max(0.0, os.getloadavg()[0])
    except (AttributeError, OSError):
        return 0.0


def choose(requested: int, prefetch: int, cores: int | None = None, load: float | None = None,
           env: dict | None = None, workers: int = 0) -> ThreadChoice:
    """The thread counts for `trainer.threads=requested` (0 = choose), `data.prefetch=prefetch` and
    `data.num_workers=workers`."""
    env = os.environ if env is None else env
    if requested > 0:
        return ThreadChoice(requested, None, "trainer.threads")
    if env.get("OMP_NUM_THREADS", "").strip().isdigit():
        return ThreadChoice(max(1, int(env["OMP_NUM_THREADS"])), None, "OMP_NUM_THREADS")
    cores = available_cores() if cores is None else cores
    local_ranks = int(env.get("LOCAL_WORLD_SIZE", "1") or 1)  # torchrun: the ranks of a node share its cores
    cores = max(1, cores // max(1, local_ranks))
    load = other_load() if load is None else load
    busy = min(cores - 1, int(round(load)))
    free = cores - busy
    helpers = workers if workers > 0 else (1 if prefetch > 0 else 0)  # worker processes, else the prefetch thread
    threads = max(1, free - helpers) if helpers and free > 1 else free
    shared = helpers > 0 or busy > 0
    parts = [f"{cores} core{'s' * (cores != 1)} available", f"load {load:.1f}"]
    if helpers and free > 1:
        parts.append(f"{free - threads} left for the data worker(s)" if workers else "1 left for the prefetch thread")
    return ThreadChoice(max(1, threads), 1 if shared else None, ", ".join(parts) + "; trainer.threads=N to choose")


def apply(requested: int, prefetch: int, workers: int = 0) -> ThreadChoice:
    """Choose, set torch's (and OpenCV's) thread counts, log one line; the choice."""
    import torch

    choice = choose(requested, prefetch, workers=workers)
    torch.set_num_threads(choice.torch_threads)
    if choice.opencv_threads is not None:
        try:
            import cv2

            cv2.setNumThreads(choice.opencv_threads)
        except ImportError:
            pass
    log.info(choice.describe())
    return choice
