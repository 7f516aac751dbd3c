"""Typed configuration for `bootstap train` / `bootstap pretrain`.

Each Hydra group has a dataclass schema registered in the ConfigStore, so a misspelt key
or a wrong type fails when the config is composed, before any work starts. Cross-field
checks (`validate`) run at start-up with messages saying what to change. Below the CLI
edge only these dataclasses travel (no DictConfig).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from augment.config import AugmentConfig
from augment.nuisance import NuisanceConfig
from bootstap.data.core import remote
from bootstap.data.core.inputs import KINDS, InputError, classify, classify_lenient, expand
from bootstap.train.losses import LossWeights
from bootstap.train.pseudo_labels import PseudoLabelConfig


@dataclass
class ModelConf:
    # any file model.load_checkpoint reads, or bundled:NAME (model/weights/NAME.pt); null = bundled small model (conf/model/small.yaml); required (???)
    # so that a preset for weights you download yourself (conf/model/tapnext_b.yaml) asks for the path
    checkpoint: Optional[str] = MISSING
    random_init: bool = False  # ignore checkpoints: a new model of the size below (smoke tests, scratch runs)
    # size of a randomly initialised model (random_init, or no checkpoint given and none bundled)
    image_size: List[int] = field(default_factory=lambda: [64, 64])
    width: int = 128
    depth: int = 4
    num_heads: int = 4
    lru_width: int = 256
    use_checkpointing: bool = False  # activation checkpointing of every block
    forget_gate_clip: Optional[List[float]] = None  # e.g. [0.0, 0.1] for long videos (paper §4)
    broadcast_query: bool = False  # query features on every frame after the query (method §H.1)
    pos_init: str = "normal"  # new models: image_pos_emb init normal | sincos (aligned with the query PE)


@dataclass
class DataConf:
    # video files/folders, shard globs (*.tar), MCAP files; required (???) so that a preset without paths
    # (conf/data/real_videos.yaml) asks for them; conf/data/default.yaml sets [] (the built-in stand-in)
    real: List[str] = MISSING
    topics: Optional[List[str]] = None  # MCAP topics (names or globs); null = every camera topic
    held_out: List[str] = field(default_factory=list)  # real videos kept out of training, for label-free eval
    synthetic: str = "generator"  # generator | realtex | kubric:<root> | tapvid:<pickle>
    texture_videos: List[str] = field(default_factory=list)  # data.synthetic=realtex: any input data.real takes
    real_ratio: float = 0.5  # share of each batch that is real (pseudo-labelled) clips
    batch_size: int = 2  # clips per step (all ranks together), real + synthetic
    num_queries: int = 32  # queries per clip (teacher queries on the real stream)
    clip_len: int = 16  # frames per real clip
    syn_clip_len: Optional[int] = None  # frames per synthetic clip (null = clip_len)
    stride: int = 1
    fps: Optional[float] = None
    max_side: Optional[int] = 480  # decode cap for real video (longer side)
    pad_short: bool = False
    prefetch: int = 0  # steps of batches prepared ahead in a background thread (0 = inline); resume stays exact
    # re-read shard manifests / folders / globs in data.real every N steps (0 = off): new shards join
    # (`bootstap ingest --watch`; rules in bootstap/data/store/shard_order.py); resume stays exact
    refresh_every: int = 0
    # worker processes making the batches (bootstap/train/feed/loader.py; 0 = in the training process); each worker
    # reads its own share of the inputs and prepares max(1, prefetch) steps ahead; a checkpoint resumes only
    # with the same value (the data split depends on it)
    num_workers: int = 0
    # seconds the training process waits for a data worker's next step (data.num_workers > 0; 0 = for ever): a worker
    # that produces nothing for that long (a read that never returns) stops the run with exit 2 and one line naming
    # it and the input it last opened; the checkpoints stay, rerun to resume. Generous, since a worker's first step
    # also scans its inputs. With num_workers=0 a blocked read is not interrupted (object reads end by data.storage)
    worker_timeout: float = 600.0
    seed: int = 0
    generator: Dict[str, Any] = field(default_factory=dict)  # SyntheticConfig overrides
    # synthetic-stream curriculum: [{until: STEP, <SyntheticConfig overrides, e.g. length, motion_scale>}, ...];
    # stage i applies while step < until_i (the last stage also after its `until`)
    curriculum: List[Dict[str, Any]] = field(default_factory=list)
    target_generator: Dict[str, Any] = field(default_factory=dict)  # stand-in real stream when data.real is empty
    # camera nuisances on the supervised clips (generator, realtex, ...): blur, noise, colour, JPEG and changes
    # over the clip (augment.nuisance; the labels are exact, nothing moves); all off by default
    syn_nuisance: NuisanceConfig = field(default_factory=NuisanceConfig)
    # hidden ground truth of the real stream (`<log>.truth.npz` sidecars, scripts/make_ego_mcap.py): never a loss;
    # each eval period logs the pseudo-label audit (audit/* keys, bootstap/train/run/audit.py) on audit_clips fixed clips
    audit: List[str] = field(default_factory=list)
    audit_clips: int = 4
    # how URL inputs (s3://, gs://, https://, ...) are opened; credentials only from the environment
    storage: remote.StorageConf = field(default_factory=remote.StorageConf)


@dataclass
class OptimConf:
    lr: float = 1e-4
    weight_decay: float = 0.01
    betas: List[float] = field(default_factory=lambda: [0.9, 0.999])
    eps: float = 1e-8
    warmup_steps: int = 100
    final_lr_ratio: float = 0.0
    grad_clip: float = 1.0
    accum_steps: int = 1
    decay_norm_and_bias: bool = False


@dataclass
class EmaConf:
    momentum: float = 0.99  # at step 0
    final_momentum: float = 0.99  # at the last step (cosine ramp in between)


@dataclass
class LossConf(LossWeights):
    real_weight: float = 1.0  # lambda for the pseudo-labelled stream
    syn_weight: float = 1.0


@dataclass
class DistConf:
    backend: str = "auto"  # auto (nccl on CUDA, gloo on CPU) | nccl | gloo
    fsdp: bool = False
    timeout_min: int = 30


@dataclass
class LoggingConf:
    log_every: int = 1
    tensorboard: bool = True
    panel_every: int = 0  # teacher-vs-student panel PNG every N steps (0 = off)


@dataclass
class TrainerConf:
    steps: int = 30
    device: str = "auto"  # auto | cpu | cuda
    precision: str = "auto"  # auto (bf16 on CUDA, and on CPUs with native bf16 from width 128; else fp32) | fp32 | bf16
    checkpoint_every: int = 10
    keep_last: int = 2
    max_nonfinite: int = 5
    seed: int = 0
    compile: str = "auto"  # auto (CUDA: on; CPU: on for runs of >= 2000 steps) | true | false (bootstap/train/run/build.py)
    threads: int = 0  # torch intra-op threads; 0 = the free cores (bootstap/runtime/threads.py), or OMP_NUM_THREADS
    init_checkpoint_required: bool = False  # fail instead of falling back to a random model
    stop_after: Optional[int] = None  # save and exit after this many steps in this process (time-sliced runs)
    # frames per back-propagation window on longer clips, the recurrent state carried across (truncated BPTT:
    # memory of one window, labels of the whole clip); 0 = back-propagate through the whole clip
    tbptt_window: int = 0


@dataclass
class EvalConf:
    every: int = 0  # steps between evaluations (0 = only at the end when sets are configured)
    labeled: Optional[str] = "generator"  # generator | TAP-Vid pickle | null
    num_videos: int = 4
    # frames per evaluation clip (generator validation clips, held-out real clips); independent of data.clip_len,
    # so that runs with different training clips are scored on the same clips (bootstap eval's generator uses 24)
    clip_len: int = 24
    query_mode: str = "first"
    unlabeled_clips: int = 2  # held-out real clips for the label-free metrics (data.held_out)
    num_queries: int = 32
    best_metric: Optional[str] = None  # e.g. eval/labeled/average_jaccard: keep checkpoints/best
    # reference trackers scored once on the same labeled clips, logged as eval/labeled/<name>/*: static | lk
    baselines: List[str] = field(default_factory=lambda: ["static"])
    best_mode: str = "max"
    # SyntheticConfig overrides of the generator's validation clips, over data.generator's: the main job scores
    # the bundled camera-motion model on camera-only clips (conf/eval/default.yaml), whatever the stream trains on
    generator: Dict[str, Any] = field(default_factory=dict)


@dataclass
class ExperimentConf:
    name: str = "default"
    notes: str = ""


@dataclass
class TrainConf:
    model: ModelConf = field(default_factory=ModelConf)
    data: DataConf = field(default_factory=DataConf)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    optim: OptimConf = field(default_factory=OptimConf)
    ema: EmaConf = field(default_factory=EmaConf)
    loss: LossConf = field(default_factory=LossConf)
    pseudo_label: PseudoLabelConfig = field(default_factory=PseudoLabelConfig)
    dist: DistConf = field(default_factory=DistConf)
    logging: LoggingConf = field(default_factory=LoggingConf)
    trainer: TrainerConf = field(default_factory=TrainerConf)
    eval: EvalConf = field(default_factory=EvalConf)
    experiment: ExperimentConf = field(default_factory=ExperimentConf)
    mode: str = "finetune"  # finetune (BootsTAP) | pretrain (supervised synthetic only)


GROUPS = {
    "model": ModelConf, "data": DataConf, "augment": AugmentConfig, "optim": OptimConf, "ema": EmaConf,
    "loss": LossConf, "pseudo_label": PseudoLabelConfig, "dist": DistConf, "logging": LoggingConf,
    "trainer": TrainerConf, "eval": EvalConf, "experiment": ExperimentConf,
}


def register() -> None:
    cs = ConfigStore.instance()
    cs.store(name="train_schema", node=TrainConf)
    for group, schema in GROUPS.items():
        cs.store(group=group, name=f"{group}_schema", node=schema)


class ConfigError(ValueError):
    pass


def compile_setting(value) -> bool | str | None:
    """trainer.compile as True, False or "auto"; None for anything else. A YAML/CLI `true` arrives as a bool
    or, through the str field, as "True"."""
    text = str(value).strip().lower()
    return {"true": True, "false": False, "auto": "auto"}.get(text)


def validate(cfg: TrainConf, world_size: int = 1) -> None:
    """Cross-field checks with a message saying what to change."""
    d, t, o = cfg.data, cfg.trainer, cfg.optim
    if cfg.mode not in ("finetune", "pretrain"):
        raise ConfigError(f"mode must be finetune or pretrain, got {cfg.mode!r}")
    if d.batch_size % world_size:
        raise ConfigError(f"data.batch_size={d.batch_size} is not divisible by the world size {world_size}; "
                          f"set data.batch_size to a multiple of {world_size}")
    if not 0.0 <= d.real_ratio <= 1.0:
        raise ConfigError(f"data.real_ratio must lie in [0, 1], got {d.real_ratio}")
    if d.clip_len < 2 or (d.syn_clip_len is not None and d.syn_clip_len < 2):
        raise ConfigError("data.clip_len and data.syn_clip_len must be >= 2 frames")
    if d.prefetch < 0:
        raise ConfigError(f"data.prefetch must be >= 0, got {d.prefetch}")
    if d.refresh_every < 0:
        raise ConfigError(f"data.refresh_every must be >= 0 (0 = off), got {d.refresh_every}")
    if d.refresh_every and not any(i.kind == "shards" for i in classify(d.real, what="data.real")):
        raise ConfigError("data.refresh_every re-reads tar shards (an ingest folder, its manifest.json or a *.tar glob); "
                          "data.real has none (set data.refresh_every=0)")
    if d.num_workers < 0:
        raise ConfigError(f"data.num_workers must be >= 0, got {d.num_workers}")
    if d.worker_timeout < 0:
        raise ConfigError(f"data.worker_timeout must be >= 0 (0 = off), got {d.worker_timeout:g}")
    if d.num_queries < 1:
        raise ConfigError(f"data.num_queries must be >= 1, got {d.num_queries}")
    n_points = d.generator.get("num_points")
    if n_points is not None and d.num_queries > n_points:
        raise ConfigError(f"data.num_queries={d.num_queries} exceeds the generator's num_points={n_points}; "
                          "lower data.num_queries or raise data.generator.num_points")
    if d.curriculum and d.synthetic not in ("generator", "realtex"):
        raise ConfigError("data.curriculum drives the built-in generator (or realtex:); it does nothing with "
                          f"data.synthetic={d.synthetic!r} (drop the curriculum)")
    prev = -1
    for i, stage in enumerate(d.curriculum):
        if "until" not in stage or int(stage["until"]) <= prev:
            raise ConfigError(f"data.curriculum[{i}] needs an increasing integer 'until' step, got {stage}")
        prev = int(stage["until"])
    remote.configure(d.storage)  # before anything reads a URL (this process and the ones it starts)
    for key, specs in (("data.real", d.real), ("data.held_out", d.held_out), ("data.texture_videos", d.texture_videos)):
        try:
            classify_lenient(specs, kinds=KINDS, what=key)
        except InputError as e:
            raise ConfigError(str(e)) from None
    if d.synthetic == "realtex":
        if not d.texture_videos:
            raise ConfigError("data.synthetic=realtex needs data.texture_videos=[VIDEO_OR_FOLDER, ...]")
    elif d.synthetic != "generator":
        kind, _, path = d.synthetic.partition(":")
        if kind not in ("kubric", "tapvid") or not path:
            raise ConfigError("data.synthetic must be generator, realtex, kubric:<root> or tapvid:<pickle>, "
                              f"got {d.synthetic!r}")
        if not os.path.exists(path):
            raise ConfigError(f"data.synthetic path {path!r} does not exist")
    if cfg.model.random_init and cfg.model.checkpoint:
        raise ConfigError("model.random_init=true and model.checkpoint are exclusive; drop one")
    if cfg.model.checkpoint:
        from model.weights import resolve

        try:
            path = resolve(cfg.model.checkpoint)
        except FileNotFoundError as e:
            raise ConfigError(str(e)) from None
        if not Path(path).is_file():
            raise ConfigError(f"model.checkpoint {cfg.model.checkpoint!r} does not exist")
    if compile_setting(t.compile) is None:
        raise ConfigError(f"trainer.compile must be auto, true or false, got {t.compile!r}")
    if cfg.dist.fsdp and compile_setting(t.compile) is True:
        raise ConfigError("dist.fsdp=true with trainer.compile=true is untested; drop one")
    if t.steps < 1:
        raise ConfigError(f"trainer.steps must be >= 1, got {t.steps}")
    if t.tbptt_window < 0 or t.tbptt_window == 1:
        raise ConfigError(f"trainer.tbptt_window must be 0 (the whole clip) or >= 2 frames, got {t.tbptt_window}")
    if o.warmup_steps >= t.steps and t.steps > 1:
        raise ConfigError(f"optim.warmup_steps={o.warmup_steps} must be below trainer.steps={t.steps}")
    if o.accum_steps < 1 or o.lr <= 0:
        raise ConfigError("optim.accum_steps must be >= 1 and optim.lr > 0")
    for name in ("momentum", "final_momentum"):
        if not 0.0 <= getattr(cfg.ema, name) <= 1.0:
            raise ConfigError(f"ema.{name} must lie in [0, 1], got {getattr(cfg.ema, name)}")
    if t.keep_last < 1 or t.checkpoint_every < 1:
        raise ConfigError("trainer.keep_last and trainer.checkpoint_every must be >= 1")
    if t.precision not in ("auto", "fp32", "bf16") or t.device not in ("auto", "cpu", "cuda"):
        raise ConfigError("trainer.precision must be auto|fp32|bf16 and trainer.device auto|cpu|cuda")
    if cfg.eval.labeled not in (None, "generator") and not expand(cfg.eval.labeled):
        raise ConfigError(f"eval.labeled={cfg.eval.labeled!r} does not exist (a TAP-Vid pickle, 'generator' or null)")
    bad = sorted(set(cfg.eval.baselines) - {"static", "lk"})
    if bad:
        raise ConfigError(f"eval.baselines: unknown {', '.join(bad)} (known: static, lk)")
    if cfg.eval.clip_len < 2:
        raise ConfigError(f"eval.clip_len must be >= 2 frames, got {cfg.eval.clip_len}")
    if cfg.eval.query_mode not in ("first", "strided") or cfg.eval.best_mode not in ("max", "min"):
        raise ConfigError("eval.query_mode must be first|strided and eval.best_mode max|min")
    if cfg.mode == "finetune" and d.real_ratio == 0.0:
        raise ConfigError("mode=finetune with data.real_ratio=0 trains no real data; use `bootstap pretrain`")
    per_rank = d.batch_size // world_size
    real = round(per_rank * d.real_ratio) if cfg.mode == "finetune" else 0
    if cfg.mode == "finetune" and real == 0:
        raise ConfigError(f"data.real_ratio={d.real_ratio} gives no real clip per rank (batch {per_rank}); "
                          "raise data.batch_size or data.real_ratio")
