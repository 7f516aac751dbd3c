"""The training loop: the cadence of steps, logs, evaluation, checkpoints, and the final export.

Shared by `bootstap train` (BootsTAP finetuning) and `bootstap pretrain` (supervised,
synthetic only). The objects come from `bootstap.train.run.build`, the step math from
`bootstap.train.step`; a run checkpoint is the `TrainState`'s parts plus the per-rank data
feed and RNG, written and restored by `bootstap.train.run.checkpointing`. Whatever ends the loop
(the step budget, `trainer.stop_after`, SIGTERM/SIGUSR1), the run leaves through one exit:
save if the last step is unsaved, export only when every step is done, close, shut down.
"""

from __future__ import annotations

import dataclasses
import logging
import random
import signal
import time
from pathlib import Path

import numpy as np
import torch

from bootstap.train.run.evaluator import TrainingEvaluator, has_eval_sets
from bootstap.train.run.audit import build_audit
from bootstap.runtime import dist, sharding, threads
from bootstap.runtime.faults import kill_point
from bootstap.runtime.metric_log import MetricLogger
from bootstap.train.run import checkpointing as ckpt
from bootstap.train.run.build import autocast_dtype, build_state, pick_device
from bootstap.train.feed.device_views import render_student_views
from bootstap.train.feed.loader import build_feed
from bootstap.train.state import RngState, digest
from bootstap.train.step import StepConfig, train_step
from bootstap.train.train_config import TrainConf, validate
from model.checkpoint import export_all
from model.files import remove_stale_temp_files

log = logging.getLogger("bootstap")


class _Stop:
    """SIGTERM / SIGUSR1 (preemption): finish the step, save, exit cleanly.

    SIGUSR2 joins them only when a Python handler for it is installed already: submitit's (the Hydra
    submitit launcher has SLURM send USR2 `signal_delay_s` before the time limit), which requeues the job
    and exits at once. Here the step is saved first, then `after_save` runs that handler, so the requeued
    job loses no step. `close` puts the previous handlers back."""

    def __init__(self):
        self.requested = None
        self._previous: dict[signal.Signals, object] = {}
        usr2 = signal.getsignal(signal.SIGUSR2)
        for sig in (signal.SIGTERM, signal.SIGUSR1) + ((signal.SIGUSR2,) if callable(usr2) else ()):
            try:
                self._previous[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread
                pass

    def _handle(self, signum, frame):
        self.requested = signal.Signals(signum).name

    def after_save(self) -> None:
        """A SIGUSR2 goes on to the handler it displaced (submitit: requeue the job, exit)."""
        handler = self._previous.get(signal.SIGUSR2)
        if self.requested == "SIGUSR2" and callable(handler):
            log.warning("SIGUSR2: handing over to the handler installed before training (%s)",
                        getattr(handler, "__qualname__", handler))
            handler(signal.SIGUSR2, None)

    def close(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


def clean_run_dir(run_dir: Path, keep: int) -> None:
    """Remove what a killed process left behind (temp and trash directories, half-written files)
    and the checkpoints beyond `keep` (a kill between a save's rename and its pruning)."""
    root = run_dir / "checkpoints"
    removed = ckpt.clean(root)
    for folder in (root / "best", run_dir / "export", run_dir):
        removed += remove_stale_temp_files(folder)
    if removed:
        log.info("removed %d leftover(s) of an interrupted process: %s", len(removed),
                 ", ".join(str(p.relative_to(run_dir)) for p in removed))
    ckpt.prune(root, keep)


def train(cfg: TrainConf, run_dir: Path, config_yaml: str) -> dict:
    """Run (or resume) training in `run_dir`. Returns the last logged metrics."""
    device = pick_device(cfg.trainer.device)
    info = dist.init(cfg.dist.backend, device.type, cfg.dist.timeout_min)
    try:
        return _train(cfg, Path(run_dir), config_yaml, device, info)
    finally:
        dist.shutdown()


def _train(cfg: TrainConf, run_dir: Path, config_yaml: str, device: torch.device, info: dist.DistInfo) -> dict:
    validate(cfg, info.world_size)
    t = cfg.trainer
    threads.apply(t.threads, cfg.data.prefetch, cfg.data.num_workers)  # logs the choice (bootstap/runtime/threads.py)
    ckpt_root = run_dir / "checkpoints"
    seed_everything(t.seed)
    state, source = build_state(cfg, info, device)
    core = sharding.unwrap(state.student)
    amp = autocast_dtype(t.precision, device, getattr(core, "width", None))
    log.info("trainer.precision=%s: %s", t.precision, "bf16 autocast" if amp is not None else "fp32")
    scfg = StepConfig.from_conf(cfg, amp)
    per_rank = cfg.data.batch_size // info.world_size
    n_real = round(per_rank * cfg.data.real_ratio) if cfg.mode == "finetune" else 0
    # every rank gets the same data seed: the sources split their items by (rank, worker) index,
    # and the BatchMaker mixes the rank into its own augmentation generator
    feed = build_feed(cfg.data, cfg.augment, core.image_size, n_real, per_rank - n_real, cfg.data.seed,
                      info.rank, info.world_size, cfg.optim.accum_steps,  # in this process or data.num_workers
                      refine_side=cfg.pseudo_label.refine.size if cfg.pseudo_label.refine.enabled else 0)
    rank_parts = {"data": feed, "rng": RngState(state.generator)}

    if info.is_main:
        clean_run_dir(run_dir, t.keep_last)
    dist.barrier()
    latest = ckpt.latest(ckpt_root)
    if latest is not None:
        ckpt.restore(ckpt.load(latest), state.parts(), rank_parts, info.rank, info.world_size, where=latest)
        log.info("resumed from %s (step %d)", latest, state.step)

    logger = MetricLogger(run_dir, t.steps, info.is_main, cfg.logging.tensorboard, resume_step=state.step)
    stop = _Stop()
    has_sets = has_eval_sets(cfg)
    evaluator = TrainingEvaluator(cfg, core.image_size, device, run_dir) if has_sets and info.is_main else None
    auditor = build_audit(cfg, core.image_size) if info.is_main else None
    has_sets = has_sets or bool(cfg.data.audit)
    meta = {"code_version": ckpt.code_version(), "model_source": source, "world_size": info.world_size}
    saved = state.step if latest is not None else None

    def save() -> None:
        nonlocal saved
        parts = ckpt.gather(state.parts(), rank_parts)  # collectives: every rank takes part, rank 0 receives
        digests = dist.all_gather_object(digest(parts["teacher"]) if parts["teacher"] else "sharded")
        if info.enabled and not cfg.dist.fsdp and len(set(digests)) != 1:  # DDP: identical without communication
            raise RuntimeError(f"step {state.step}: EMA teachers differ across ranks: {digests}")
        if info.is_main:
            ckpt.save(ckpt_root, state.step, {"model_config": dataclasses.asdict(core.config), **parts}, config_yaml,
                      {"step": state.step, **meta, "teacher_digests": digests}, keep=t.keep_last)
        dist.barrier()
        saved = state.step

    start, last, reason = state.step, {}, None  # reason: why the loop ended early (None: every step done)
    try:
        while state.step < t.steps:
            if t.stop_after is not None and state.step - start >= t.stop_after:
                reason = f"trainer.stop_after={t.stop_after} reached"
                break
            t0 = time.perf_counter()
            micro, skipped = feed.next(state.step)
            micro = [render_student_views(b.to(device), cfg.augment.device) for b in micro]  # augment.device=cpu: as is
            t_data = time.perf_counter() - t0
            metrics = train_step(state, micro, scfg)
            metrics["data_skipped"] = float(skipped)
            t_step = time.perf_counter() - t0
            last = metrics = dist.mean_across_ranks(metrics)
            done = state.step == t.steps
            if state.step % cfg.logging.log_every == 0 or done:
                logger.log(state.step, metrics, t_step, t_data, cfg.data.batch_size * cfg.optim.accum_steps)
                kill_point("logged", state.step)
            if cfg.logging.panel_every and state.step % cfg.logging.panel_every == 0:
                _panel(state, core, micro[0], logger, run_dir, info.rank)
            # eval.every=0: once, at the last step (before its checkpoint, so a restart never redoes it)
            if has_sets and (state.step % cfg.eval.every == 0 if cfg.eval.every else done):
                plain = sharding.plain_model(state.teacher.module, info.rank)  # a collective under FSDP
                if evaluator is not None:
                    evaluator.run(plain, state.step, logger)
                if auditor is not None:
                    logger.log_eval(state.step, auditor.run(plain, sharding.plain_model(core, info.rank)))
            if dist.any_rank(stop.requested is not None):  # every rank saves and exits together
                reason = f"{stop.requested or 'stop signal (another rank)'} received"
                break
            if state.step % t.checkpoint_every == 0:
                save()
        feed.close()
        if saved != state.step:
            save()
        if reason is not None:
            log.warning("%s: saved step %d, exiting; rerun to continue", reason, state.step)
            stop.after_save()
        else:
            final = sharding.plain_model(state.teacher.module, info.rank)  # a collective under FSDP
            if info.is_main:
                export_meta = {"steps": state.step, "code_version": meta["code_version"], "init": source,
                               "mode": cfg.mode}
                export_all(final, run_dir / "export", export_meta, before_replace=lambda p: kill_point("export", p.name))
                log.info("exported the teacher to %s", run_dir / "export")
    finally:
        feed.close()
        logger.close()
        stop.close()
    return last


def _panel(state, core, batch, logger: MetricLogger, run_dir: Path, rank: int) -> None:
    from bootstap.train.run.panel import write_panel

    teacher, student = sharding.plain_model(state.teacher.module, rank), sharding.plain_model(core, rank)
    if rank == 0:
        write_panel(run_dir / "panels" / f"step-{state.step:07d}.png", teacher, student, batch, logger, state.step)
