"""The training loop: build, resume, step, and the cadence of logging, evaluation and checkpoints.

Shared by `bootstap train` (BootsTAP finetuning) and `bootstap pretrain` (supervised,
synthetic only). The step math lives in `bootstap.train.step`; this module owns I/O.
"""

from __future__ import annotations

import dataclasses
import logging
import random
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import torch

from bootstap.train import checkpointing as ckpt
from bootstap.runtime import dist, sharding, threads
from bootstap.train.batches import BatchMaker, Feed
from bootstap.train.train_config import ConfigError, TrainConf, validate
from bootstap.train.losses import LossWeights
from bootstap.train.step import StepConfig, TrainState, build_optimizer, train_step
from bootstap.train.teacher import EmaTeacher
from bootstap.runtime.metric_log import MetricLogger
from model.checkpoint import export_checkpoint
from model.weights import SMALL_SYNTHETIC, load_model

log = logging.getLogger("bootstap")


def code_version() -> str:
    try:
        root = Path(__file__).resolve().parents[2]
        return subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=5).stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def teacher_digest(state_dict: dict) -> str:
    import hashlib

    h = hashlib.sha256()
    for k in sorted(state_dict):
        h.update(state_dict[k].detach().cpu().numpy().tobytes())
    return h.hexdigest()[:16]


def pick_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("trainer.device=cuda but no CUDA device is available")
    return torch.device(name)


def autocast_dtype(precision: str, device: torch.device) -> torch.dtype | None:
    if precision == "bf16" or (precision == "auto" and device.type == "cuda"):
        return torch.bfloat16
    return None


def build_model(cfg: TrainConf):
    m = cfg.model
    overrides = dict(use_checkpointing=m.use_checkpointing, broadcast_query=m.broadcast_query,
                     forget_gate_clip=tuple(m.forget_gate_clip) if m.forget_gate_clip else None)
    size = dict(image_size=tuple(m.image_size), width=m.width, depth=m.depth, num_heads=m.num_heads,
                lru_width=m.lru_width, pos_init=m.pos_init)
    if m.random_init:
        from model.tapnext import TAPNextConfig

        return TAPNextConfig(**size, **overrides).build(), "random init (model.random_init)"
    if m.checkpoint is None and not SMALL_SYNTHETIC.is_file():
        if cfg.trainer.init_checkpoint_required:
            raise ValueError(f"no model.checkpoint given and the bundled model {SMALL_SYNTHETIC} is absent")
        overrides.update(size)
    return load_model(m.checkpoint, **overrides)


class _Stop:
    """SIGTERM / SIGUSR1 (preemption): finish the step, save, exit cleanly."""

    def __init__(self):
        self.requested = None
        for sig in (signal.SIGTERM, signal.SIGUSR1):
            try:
                signal.signal(sig, self._handle)
            except ValueError:  # not the main thread
                pass

    def _handle(self, signum, frame):
        self.requested = signal.Signals(signum).name


def _rng_state(gen: torch.Generator) -> dict:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate(),
            "generator": gen.get_state(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None}


def _set_rng_state(state: dict, gen: torch.Generator) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    gen.set_state(state["generator"])
    if state.get("cuda") is not None and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def step_config(cfg: TrainConf) -> StepConfig:
    loss = LossWeights(**{f.name: getattr(cfg.loss, f.name) for f in dataclasses.fields(LossWeights)})
    return StepConfig(total_steps=cfg.trainer.steps, lr=cfg.optim.lr, warmup_steps=cfg.optim.warmup_steps,
                      final_lr_ratio=cfg.optim.final_lr_ratio, grad_clip=cfg.optim.grad_clip,
                      momentum_start=cfg.ema.momentum, momentum_end=cfg.ema.final_momentum,
                      num_queries=cfg.data.num_queries, real_weight=cfg.loss.real_weight,
                      syn_weight=cfg.loss.syn_weight, loss=loss, pseudo_label=cfg.pseudo_label,
                      max_nonfinite=cfg.trainer.max_nonfinite)


def train(cfg: TrainConf, run_dir: Path, config_yaml: str) -> dict:
    """Run (or resume) training in `run_dir`. Returns the last logged metrics."""
    device = pick_device(cfg.trainer.device)
    info = dist.init(cfg.dist.backend, device.type, cfg.dist.timeout_min)
    validate(cfg, info.world_size)
    threads.apply(cfg.trainer.threads, cfg.data.prefetch)  # logs the choice (bootstap/runtime/threads.py)
    run_dir = Path(run_dir)
    ckpt_root = run_dir / "checkpoints"
    torch.manual_seed(cfg.trainer.seed)
    np.random.seed(cfg.trainer.seed)
    random.seed(cfg.trainer.seed)

    student, source = build_model(cfg)
    student.to(device)
    log.info("model: %s (%s parameters, image %s)", source, f"{sum(p.numel() for p in student.parameters()):,}",
             student.image_size)
    teacher = EmaTeacher(student).to(device)  # before any DDP wrapping
    wrapped = sharding.wrap(student, teacher.module, info.enabled, cfg.dist.fsdp, device, info.local_rank)
    if cfg.trainer.compile:
        wrapped = torch.compile(wrapped)
    opt = build_optimizer(student, cfg.optim.lr, cfg.optim.weight_decay, cfg.optim.betas, cfg.optim.eps,
                          cfg.optim.decay_norm_and_bias)
    gen = torch.Generator().manual_seed(cfg.trainer.seed * 1000 + info.rank)
    # pretraining keeps the EMA too: it is what gets exported
    state = TrainState(student=wrapped, teacher=teacher, optimizer=opt, generator=gen)
    scfg = step_config(cfg)
    scfg.autocast_dtype = autocast_dtype(cfg.trainer.precision, device)

    per_rank = cfg.data.batch_size // info.world_size
    n_real = round(per_rank * cfg.data.real_ratio) if cfg.mode == "finetune" else 0
    # every rank gets the same data seed: the sources split their items by (rank, worker) index,
    # and the BatchMaker mixes the rank into its own augmentation generator
    maker = BatchMaker(cfg.data, cfg.augment, student.image_size, n_real, per_rank - n_real,
                       cfg.data.seed, info.rank, info.world_size)

    latest = ckpt.latest(ckpt_root)
    if latest is not None:
        saved = ckpt.load(latest)
        sharding.load_full_state_dict(student, saved["student"])
        sharding.load_full_state_dict(teacher.module, saved["teacher"])
        sharding.load_optimizer_state_dict(student, opt, saved["optimizer"])
        state.step = saved["step"]
        state.nonfinite_total = saved.get("nonfinite_total", 0)
        state.nonfinite_in_row = saved.get("nonfinite_in_row", 0)
        if len(saved["data"]) != info.world_size:
            raise ConfigError(f"{latest} was written by {len(saved['data'])} rank(s), this run has "
                              f"{info.world_size}: resume with the same world size, or start a new hydra.run.dir")
        maker.load_state_dict(saved["data"][info.rank])
        _set_rng_state(saved["rng"][info.rank], gen)
        log.info("resumed from %s (step %d)", latest, state.step)

    logger = MetricLogger(run_dir, cfg.trainer.steps, info.is_main, cfg.logging.tensorboard)
    stop = _Stop()
    has_sets = bool(cfg.eval.labeled) or bool(cfg.data.held_out and cfg.eval.unlabeled_clips)
    evaluator = _Evaluator(cfg, student.image_size, device, run_dir) if has_sets and info.is_main else None
    last: dict = {}

    data_state = maker.state_dict()  # before the prefetch thread starts touching the maker
    feed = Feed(maker, state.step, cfg.optim.accum_steps, cfg.data.prefetch)

    def save() -> None:
        # full state dicts (collectives under FSDP: every rank takes part, rank 0 receives)
        student_sd, teacher_sd = sharding.full_state_dict(student), sharding.full_state_dict(teacher.module)
        opt_sd = sharding.optimizer_state_dict(student, opt)
        digests = [teacher_digest(teacher_sd)] if teacher_sd else ["sharded"]
        payload_data = [data_state]
        rngs = [_rng_state(gen)]
        if info.enabled:  # gather every rank's data and RNG state so each resumes its own stream
            gathered: list = [None] * info.world_size
            torch.distributed.all_gather_object(gathered, (payload_data[0], rngs[0], digests[0]))
            payload_data, rngs = [g[0] for g in gathered], [g[1] for g in gathered]
            digests = [g[2] for g in gathered]
            if not cfg.dist.fsdp and len(set(digests)) != 1:  # DDP: teachers stay identical without communication
                raise RuntimeError(f"step {state.step}: EMA teachers differ across ranks: {digests}")
        if info.is_main:
            ckpt.save(ckpt_root, state.step, {
                "model_config": dataclasses.asdict(student.config),
                "student": student_sd, "teacher": teacher_sd,
                "optimizer": opt_sd, "step": state.step, "data": payload_data, "rng": rngs,
                "nonfinite_total": state.nonfinite_total, "nonfinite_in_row": state.nonfinite_in_row,
            }, config_yaml, {"step": state.step, "code_version": code_version(), "model_source": source,
                             "world_size": info.world_size, "teacher_digests": digests},
                keep=cfg.trainer.keep_last)
        dist.barrier()

    start_step = state.step
    while state.step < cfg.trainer.steps:
        if cfg.trainer.stop_after is not None and state.step - start_step >= cfg.trainer.stop_after:
            save()
            log.info("trainer.stop_after=%d reached at step %d: saved; rerun to continue", cfg.trainer.stop_after,
                     state.step)
            feed.close()
            logger.close()
            return last
        t0 = time.perf_counter()
        micro, data_state, skipped = feed.next()
        micro = [b.to(device) for b in micro]
        t_data = time.perf_counter() - t0
        metrics = train_step(state, micro, scfg)
        metrics["data_skipped"] = float(skipped)
        t_step = time.perf_counter() - t0
        metrics = dist.mean_across_ranks(metrics)
        if state.step % cfg.logging.log_every == 0 or state.step == cfg.trainer.steps:
            logger.log(state.step, metrics, t_step, t_data, cfg.data.batch_size * cfg.optim.accum_steps)
        last = metrics
        if cfg.logging.panel_every and state.step % cfg.logging.panel_every == 0:
            from bootstap.train.panel import write_panel

            t_plain, s_plain = sharding.plain_model(teacher.module, info.rank), sharding.plain_model(student, info.rank)
            if info.is_main:
                write_panel(run_dir / "panels" / f"step-{state.step:07d}.png", t_plain, s_plain, micro[0], logger,
                            state.step)
        if has_sets and cfg.eval.every and state.step % cfg.eval.every == 0:
            plain = sharding.plain_model(teacher.module, info.rank)
            if evaluator is not None:
                evaluator.run(plain, state.step, logger, run_dir)
        stopping = dist.any_rank(stop.requested is not None)  # every rank saves and exits together
        if state.step % cfg.trainer.checkpoint_every == 0 or state.step == cfg.trainer.steps or stopping:
            save()
        if stopping:
            log.warning("%s received: saved step %d, exiting", stop.requested or "stop signal (another rank)",
                        state.step)
            feed.close()
            logger.close()
            return last

    feed.close()
    final = sharding.plain_model(teacher.module, info.rank)  # a collective under FSDP
    if info.is_main:
        if evaluator is not None and not cfg.eval.every:
            evaluator.run(final, state.step, logger, run_dir)
        export_dir = run_dir / "export"
        meta = {"steps": state.step, "code_version": code_version(), "init": source, "mode": cfg.mode}
        export_checkpoint(final, export_dir / "teacher.pt", "bootstap", meta)
        export_checkpoint(final, export_dir / "teacher_ckpt.npz", "npz")
        export_checkpoint(final, export_dir / "teacher_torch.pt", "torch")
        (export_dir / "README.txt").write_text(
            "teacher.pt: bootstap format (model.load_checkpoint / bootstap --checkpoint)\n"
            "teacher_ckpt.npz: official JAX layout (tapnext_torch_utils.restore_model_from_jax_checkpoint)\n"
            "teacher_torch.pt: official torch state dict (TAPNext(...).load_state_dict(strict=True))\n")
        log.info("exported the teacher to %s", export_dir)
    logger.close()
    return last


def build_eval_sets(cfg: TrainConf, image_size):
    """Labeled clips (generator validation split or a TAP-Vid pickle) and held-out real clips."""
    from bootstap.train.batches import build_real_source, generator_config
    from bootstap.data.synthetic import validation_set
    from bootstap.evaluation.hook import EvalSets, with_benchmark_queries

    labeled = unlabeled = None
    e = cfg.eval
    if e.labeled == "generator":
        gcfg = dataclasses.replace(generator_config(cfg.data, image_size, max(cfg.data.num_queries, 64)), length=e.clip_len)
        labeled = [with_benchmark_queries(c, e.query_mode) for c in validation_set(gcfg, e.num_videos)]
    elif e.labeled:
        import itertools

        from bootstap.data.tapvid import iter_tapvid

        labeled = list(itertools.islice(iter_tapvid(e.labeled, query_mode=e.query_mode), e.num_videos))
    if cfg.data.held_out and e.unlabeled_clips:
        source = build_real_source(dataclasses.replace(cfg.data, clip_len=e.clip_len), image_size, seed=cfg.trainer.seed, rank=0, world=1,
                                   specs=cfg.data.held_out)
        it = iter(source)
        unlabeled = [next(it) for _ in range(e.unlabeled_clips)]  # Clips: padded frames are dropped
    return EvalSets(labeled=labeled, unlabeled=unlabeled)


class _Evaluator:
    """Evaluation during training (labeled set and held-out real clips), keeps the best checkpoint."""

    def __init__(self, cfg: TrainConf, image_size, device, run_dir: Path):
        self.cfg, self.device = cfg, device
        self.sets = build_eval_sets(cfg, image_size)
        self.baselines: dict[str, float] | None = None
        self.best = None
        best_file = Path(run_dir) / "checkpoints" / "best" / "teacher.pt"
        if cfg.eval.best_metric and best_file.is_file():  # resumed: beat the stored best, not None
            from model.checkpoint import read_metadata

            self.best = read_metadata(best_file).get(cfg.eval.best_metric)

    def run(self, model, step: int, logger: MetricLogger, run_dir: Path) -> None:
        from bootstap.evaluation.hook import baseline_scalars, run_eval

        metrics = run_eval(model, self.sets, num_queries=self.cfg.eval.num_queries,
                           query_mode=self.cfg.eval.query_mode, device=self.device, seed=self.cfg.trainer.seed)
        if self.baselines is None:  # the reference trackers' scores on the same clips, once per run
            self.baselines = baseline_scalars(self.sets, self.cfg.eval.baselines, self.cfg.eval.query_mode)
        metrics.update(self.baselines)
        logger.log_eval(step, metrics)
        key = self.cfg.eval.best_metric
        if key and key in metrics:
            v = metrics[key]
            better = self.best is None or (v > self.best if self.cfg.eval.best_mode == "max" else v < self.best)
            if better:
                self.best = v
                # one atomic file: the metric travels in the checkpoint's meta
                export_checkpoint(model, run_dir / "checkpoints" / "best" / "teacher.pt", "bootstap",
                                  {"step": step, key: v})
