"""Training logs: a progress line, metrics.jsonl and TensorBoard scalars (rank 0 only).

A run resumed from the checkpoint of step S forgets what was logged after S (the steps it
is about to redo): `metrics.jsonl` keeps its rows with step <= S (rewritten atomically) and
TensorBoard purges events from step S + 1 on (`SummaryWriter(purge_step=...)`), so each
logged step appears once whatever killed the previous process.
"""

from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path

from model.files import atomic_write
from bootstap.runtime.eval_line import format_eval_line

log = logging.getLogger("bootstap")

_SHOWN = ("loss", "syn/loss", "real/loss", "lr", "momentum", "keep_rate", "grad_norm")


class MetricLogger:
    def __init__(self, run_dir: Path, total_steps: int, enabled: bool = True, tensorboard: bool = True,
                 resume_step: int = 0):
        """`resume_step`: the step the run restarts from (0 for a new run); later rows are dropped."""
        self.enabled = enabled
        self.total = total_steps
        self.path = Path(run_dir) / "metrics.jsonl"
        self.tb = None
        self.t_start = time.perf_counter()
        self.first_step: int | None = None
        if enabled:
            dropped = truncate_jsonl(self.path, resume_step)
            if dropped:
                log.info("metrics.jsonl: dropped %d row(s) logged after step %d (redone by this run)", dropped,
                         resume_step)
        if enabled and tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter

                tb_dir = Path(run_dir) / "tensorboard"
                purge = resume_step + 1 if tb_dir.is_dir() else None  # hides older events at steps >= purge
                self.tb = SummaryWriter(str(tb_dir), purge_step=purge)
            except ImportError as e:  # tensorboard is a dependency; say so if it is missing
                log.warning("TensorBoard logging off: %s", e)

    def log(self, step: int, metrics: dict[str, float], step_time: float, data_time: float, clips: int) -> None:
        if not self.enabled:
            return
        if self.first_step is None:  # ETA from the steps of this process (resumed runs included)
            self.first_step, self.t_start = step, time.perf_counter() - step_time
        done = step - self.first_step + 1
        eta = (time.perf_counter() - self.t_start) / done * max(0, self.total - step)
        row = {"step": step, **{k: _clean(v) for k, v in metrics.items()}, "step_time": step_time,
               "data_time": data_time, "clips_per_s": clips / max(step_time, 1e-9), "time": time.time()}
        with open(self.path, "a") as f:
            f.write(json.dumps(row) + "\n")
        if self.tb is not None:
            for k, v in row.items():
                if k not in ("step", "time") and isinstance(v, (int, float)) and math.isfinite(v):
                    self.tb.add_scalar(k, v, step)
        shown = " ".join(f"{k}={metrics[k]:.4g}" for k in _SHOWN if k in metrics)
        log.info("step %d/%d %s data=%.2fs step=%.2fs clips/s=%.2f eta=%s", step, self.total, shown, data_time,
                 step_time, row["clips_per_s"], _hms(eta))

    def log_eval(self, step: int, metrics: dict[str, float]) -> None:
        if not self.enabled:
            return
        with open(self.path, "a") as f:
            f.write(json.dumps({"step": step, **{k: _clean(v) for k, v in metrics.items()}}) + "\n")
        if self.tb is not None:
            for k, v in metrics.items():
                if isinstance(v, (int, float)) and math.isfinite(v):
                    self.tb.add_scalar(k, v, step)
        log.info("%s", format_eval_line(step, metrics))  # AJ/δavg/OA ×100 beside the baselines

    def add_image(self, tag: str, image, step: int) -> None:
        if self.tb is not None:
            self.tb.add_image(tag, image, step, dataformats="HWC")

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def truncate_jsonl(path: Path, max_step: int) -> int:
    """Keep the rows of a metrics file with step <= `max_step` (and drop a torn last line).
    Rewrites the file atomically when anything goes; returns the number of rows dropped."""
    path = Path(path)
    if not path.is_file():
        return 0
    lines = path.read_text().splitlines(keepends=True)
    kept = []
    for line in lines:
        try:
            row = json.loads(line)
        except ValueError:  # a row torn by a kill mid-write
            continue
        if line.endswith("\n") and isinstance(row, dict) and row.get("step", 0) <= max_step:
            kept.append(line)
    if len(kept) == len(lines):
        return 0
    atomic_write(path, "".join(kept))
    return len(lines) - len(kept)


def _clean(v):
    return v if not isinstance(v, float) or math.isfinite(v) else str(v)


def _hms(s: float) -> str:
    s = int(s)
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"
