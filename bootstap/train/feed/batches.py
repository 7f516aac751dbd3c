"""From data sources to training batches: the real (teacher/student) and synthetic streams.

Real clip -> teacher view (the whole frame resized to the model size) + student view
(`augment.ViewPipeline` on the source-resolution clip) + the matrices from teacher pixels to
student pixels. Synthetic clip -> video, queries and ground truth at the model size. Bad
clips (non-finite or malformed) get weight 0 and stay in the batch, so every rank takes the
same steps. Everything here is resumable through `state_dict` / `load_state_dict`.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import torch

from augment import AugmentConfig, ViewPipeline, sample_nuisance
from bootstap.train.train_config import DataConf
from bootstap.data.labeled.synthetic import SyntheticConfig, SyntheticRealSource, SyntheticSource, target_domain_config
from bootstap.data.sources import build_clip_source
from bootstap.data.core.types import ClipSampling, LabeledClip
from bootstap.train.feed.batch_types import Batch, RealBatch, SynBatch
from bootstap.train.feed.device_views import deferred_real_batch, prepare_real_deferred
from bootstap.train.run.checkpointing import ResumeError
from model.frames import queries_to_model, resize_frames, to_model_range, tracks_to_model
from model.refine import pad_views, refine_view

log = logging.getLogger(__name__)


def build_real_source(d: DataConf, image_size: tuple[int, int], seed: int, rank: int, world: int,
                      specs: list[str] | None = None):
    """The unlabeled stream: user video / shards / MCAP, or the built-in target-domain generator."""
    specs = list(d.real if specs is None else specs)
    kw = dict(seed=seed, rank=rank, world_size=world)
    if not specs:
        h, w = image_size
        cfg = target_domain_config(height=2 * h, width=2 * w, length=d.clip_len, **d.target_generator)
        return SyntheticRealSource(cfg, **kw)
    sampling = ClipSampling(length=d.clip_len, stride=d.stride, fps=d.fps, pad_short=d.pad_short,
                            max_side=d.max_side)
    return build_clip_source(specs, sampling, topics=d.topics, refresh_every=d.refresh_every, **kw)


def generator_config(d: DataConf, image_size: tuple[int, int], num_points: int) -> SyntheticConfig:
    h, w = image_size
    base = dict(height=h, width=w, length=d.syn_clip_len or d.clip_len, num_points=num_points)
    base.update(d.generator)
    return SyntheticConfig(**base)


def build_syn_source(d: DataConf, image_size: tuple[int, int], seed: int, rank: int, world: int):
    if d.synthetic == "generator":
        return SyntheticSource(generator_config(d, image_size, d.num_queries), seed=seed, rank=rank, world_size=world)
    if d.synthetic == "realtex":
        from bootstap.data.labeled.real_texture_source import RealTextureSource, realtex_config

        cfg = realtex_config(tuple(image_size), d.syn_clip_len or d.clip_len, d.num_queries, d.generator)
        return RealTextureSource(list(d.texture_videos), cfg, seed=seed, rank=rank, world_size=world)
    kind, _, path = d.synthetic.partition(":")
    if kind == "kubric":
        from bootstap.data.labeled.kubric import KubricSource

        return KubricSource(path, length=d.syn_clip_len or d.clip_len, num_points=d.num_queries,
                            size=tuple(image_size), seed=seed, rank=rank, world_size=world)
    from bootstap.data.labeled.tapvid import TapVidSource

    return TapVidSource(path, size=tuple(image_size), num_points=d.num_queries, length=d.syn_clip_len or d.clip_len,
                        seed=seed, rank=rank, world_size=world)


def prepare_real(frames: np.ndarray, image_size: tuple[int, int], pipeline: ViewPipeline,
                 rng: np.random.Generator, valid: np.ndarray | None = None, refine_side: int = 0) -> dict[str, np.ndarray]:
    """Teacher view, student view, teacher->student matrices and the real-frame mask of one clip; with
    refine_side > 0 also the clean gray frames the teacher's refinement matches on (`model.refine`)."""
    teacher = resize_frames(frames, image_size)
    view, params = pipeline(frames, rng)
    matrices = params.matrices_from(image_size)  # the teacher is the full-frame resize of the clip
    ok = np.isfinite(matrices).all() and view.shape[1:3] == tuple(image_size)
    if not ok:  # weight 0 and finite placeholders: the clip stays in the batch, nothing propagates
        matrices = np.broadcast_to(np.eye(3), matrices.shape).copy()
    frame_valid = np.ones(len(frames), bool) if valid is None else np.asarray(valid, bool)
    out = {"teacher": teacher, "student": view, "matrices": matrices.astype(np.float32), "weight": float(ok),
           "frame_valid": frame_valid}
    if refine_side:
        out["refine"] = refine_view(frames, refine_side)
    return out


def add_refine_views(batch: RealBatch, items: list[dict]) -> RealBatch:
    """The items' refinement frames, padded to one size, on the batch (when they were prepared)."""
    if items and "refine" in items[0]:
        batch.refine_frames, batch.refine_hw = pad_views([i["refine"] for i in items])
    return batch


def prepare_syn(clip: LabeledClip, image_size: tuple[int, int], num_queries: int) -> dict[str, np.ndarray]:
    """Model-size video and (t, y, x) queries / (y, x) tracks (model pixels), exactly `num_queries` of them."""
    src_size = clip.video.shape[1:3]
    video = resize_frames(clip.video, image_size)
    n = clip.tracks.shape[0]
    idx = np.arange(num_queries) % max(n, 1)
    weight = np.ones(num_queries, np.float32) if n else np.zeros(num_queries, np.float32)
    if n == 0:
        q = np.zeros((num_queries, 3), np.float32)
        yx = np.zeros((clip.video.shape[0], num_queries, 2), np.float32)
        vis = np.zeros((clip.video.shape[0], num_queries), bool)
    else:
        q = queries_to_model(clip.query_points[idx], src_size, image_size)
        yx = tracks_to_model(clip.tracks[idx], src_size, image_size).transpose(1, 0, 2)  # [T, Q, 2]
        vis = ~clip.occluded[idx].T
    bad = ~np.isfinite(yx).all() or ~np.isfinite(q).all()
    if bad:
        weight[:] = 0
        yx, q = np.nan_to_num(yx), np.nan_to_num(q)
    if n and len(np.unique(idx)) < num_queries:
        weight[len(np.unique(idx)):] = 0  # repeated (padding) queries do not count twice
    return {"video": video, "query_points": q.astype(np.float32), "tracks_yx": yx.astype(np.float32),
            "visible": vis, "weight": weight}


def _as_uint8(frames: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(frames, dtype=np.uint8))


class BatchMaker:
    """Draws per-rank batches: `real` real clips + `syn` synthetic clips each step."""

    def __init__(self, d: DataConf, aug: AugmentConfig, image_size: tuple[int, int], n_real: int, n_syn: int,
                 seed: int, rank: int = 0, world: int = 1, worker: int | None = None, refine_side: int = 0):
        self.image_size, self.n_real, self.n_syn = tuple(image_size), n_real, n_syn
        self.refine_side = refine_side  # > 0: real clips also carry their clean frames at that long side
        self.num_queries = d.num_queries
        self.pipeline = ViewPipeline(dataclasses.replace(aug, out_size=tuple(image_size)))
        self.defer_views = aug.device != "cpu"  # the training process renders them (train.device_views)
        self.real = build_real_source(d, image_size, seed, rank, world) if n_real else None
        self.syn = build_syn_source(d, image_size, seed, rank, world) if n_syn else None
        self._real_it = self._syn_it = None
        # augmentation stream; a DataLoader worker (bootstap/train/feed/loader.py) gets its own
        self.rng = np.random.default_rng([seed, rank, 17] if worker is None else [seed, rank, 17, worker])
        # nuisances of the supervised clips (data.syn_nuisance): a stream of their own, so turning them on
        # leaves every other draw as it was
        self.syn_nuisance = d.syn_nuisance if d.syn_nuisance.enabled else None
        self.nuisance_rng = np.random.default_rng([seed, rank, 29] if worker is None else [seed, rank, 29, worker])
        self.last_clips: list[str] = []  # "source@start" of the last batch's real clips
        self.bad_clips = 0
        self.uint8_videos = False  # True in data workers: videos stay uint8 until `Batch.to` (4x fewer bytes to send)
        self.curriculum = [dict(stage) for stage in d.curriculum]
        self.base_syn_cfg = getattr(self.syn, "cfg", None)
        self.stage = None

    def set_step(self, step: int) -> None:
        """Apply the curriculum stage of `step` to the generator and pass the step to the real source
        (shard refresh, `data.refresh_every`); both pure functions of the step."""
        if self.real is not None and hasattr(self.real, "set_step"):
            self.real.set_step(step)
        if not self.curriculum or self.base_syn_cfg is None:
            return
        stage = next((i for i, s in enumerate(self.curriculum) if step < int(s["until"])), len(self.curriculum) - 1)
        if stage != self.stage:
            overrides = {k: v for k, v in self.curriculum[stage].items() if k != "until"}
            self.syn.cfg = dataclasses.replace(self.base_syn_cfg, **overrides)
            self.stage = stage
            log.info("curriculum stage %d from step %d: %s", stage, step, overrides)

    def _next(self, which: str):
        it = getattr(self, f"_{which}_it")
        if it is None:
            it = iter(getattr(self, which))
            setattr(self, f"_{which}_it", it)
        return next(it)

    def next_batch(self) -> Batch:
        real = syn = None
        video = _as_uint8 if self.uint8_videos else to_model_range
        if self.n_real:
            clips = [self._next("real") for _ in range(self.n_real)]
            self.last_clips = [f"{c.source}@{c.start:g}" for c in clips]
            prep = prepare_real_deferred if self.defer_views else prepare_real
            items = [prep(c.frames, self.image_size, self.pipeline, self.rng, c.valid, self.refine_side) for c in clips]
            self.bad_clips += sum(1 for i in items if i["weight"] == 0)
            real = deferred_real_batch(items, self.image_size) if self.defer_views else RealBatch(
                teacher_video=video(np.stack([i["teacher"] for i in items])),
                student_video=video(np.stack([i["student"] for i in items])),
                matrices=torch.from_numpy(np.stack([i["matrices"] for i in items])),
                weight=torch.tensor([i["weight"] for i in items], dtype=torch.float32),
                frame_valid=torch.from_numpy(np.stack([i["frame_valid"] for i in items])))
            real = add_refine_views(real, items)  # deferred or not
        if self.n_syn:
            items = [prepare_syn(self._next("syn"), self.image_size, self.num_queries) for _ in range(self.n_syn)]
            if self.syn_nuisance is not None:
                for i in items:
                    i["video"] = sample_nuisance(self.nuisance_rng, self.syn_nuisance, len(i["video"])).render(i["video"])
            syn = SynBatch(
                video=video(np.stack([i["video"] for i in items])),
                query_points=torch.from_numpy(np.stack([i["query_points"] for i in items])),
                tracks_yx=torch.from_numpy(np.stack([i["tracks_yx"] for i in items])),
                visible=torch.from_numpy(np.stack([i["visible"] for i in items])),
                weight=torch.from_numpy(np.stack([i["weight"] for i in items])))
        return Batch(real, syn)

    def skipped(self) -> int:
        n = self.bad_clips
        for s in (self.real, self.syn):
            if s is not None and getattr(s, "skips", None) is not None:
                n += s.skips.total
        return n

    def state_dict(self) -> dict:
        return {"real": self.real.state_dict() if self.real else None,
                "syn": self.syn.state_dict() if self.syn else None,
                "rng": self.rng.bit_generator.state, "bad_clips": self.bad_clips,
                "nuisance_rng": self.nuisance_rng.bit_generator.state}

    def load_state_dict(self, state: dict) -> None:
        if self.real is not None and state.get("real") is not None:
            self.real.load_state_dict(state["real"])
        if self.syn is not None and state.get("syn") is not None:
            self.syn.load_state_dict(state["syn"])
        self.rng.bit_generator.state = state["rng"]
        if "nuisance_rng" in state:  # states written before data.syn_nuisance existed have none
            self.nuisance_rng.bit_generator.state = state["nuisance_rng"]
        self.bad_clips = int(state.get("bad_clips", 0))
        self._real_it = self._syn_it = None


def check_num_workers(state: dict, num_workers: int) -> None:
    """Refuse a data state taken with another `data.num_workers` (the split, hence the stream, depends on it)."""
    saved = int(state.get("num_workers", 0))  # a Feed's state (the maker's) has no such key
    if saved != num_workers:
        raise ResumeError(f"data.num_workers={num_workers}, but the checkpoint's data state was written with "
                          f"data.num_workers={saved}: resume with data.num_workers={saved}, or start a new "
                          "hydra.run.dir")


class Feed:
    """Batches for consecutive steps, optionally prepared `prefetch` steps ahead in a thread.

    A stateful part of the run checkpoint: `state_dict()` is the BatchMaker state *after* the
    last batch handed out (not after what was prefetched), so a checkpoint taken after step s
    resumes exactly at step s + 1. `load_state_dict` only before the first `next`.
    """

    def __init__(self, maker: BatchMaker, accum: int, prefetch: int = 0):
        self.maker, self.accum, self.prefetch = maker, accum, prefetch
        self.next_step: int | None = None  # set by the first `next`
        self.queue = None
        self._state: dict | None = None  # None: nothing handed out yet, the maker's own state is current

    def state_dict(self) -> dict:
        return self.maker.state_dict() if self._state is None else self._state

    def load_state_dict(self, state: dict) -> None:
        if self.next_step is not None:
            raise RuntimeError("Feed.load_state_dict after the first batch")
        check_num_workers(state, 0)
        self.maker.load_state_dict(state)

    def _start(self, step: int) -> None:
        self.next_step = step
        if self.prefetch > 0:
            import queue
            import threading

            self.queue = queue.Queue(maxsize=self.prefetch)
            self.stop = threading.Event()
            self.thread = threading.Thread(target=self._produce, args=(step,), daemon=True)
            self.thread.start()

    def _make(self, step: int):
        self.maker.set_step(step)
        micro = [self.maker.next_batch() for _ in range(self.accum)]
        return micro, self.maker.state_dict(), self.maker.skipped()

    def _produce(self, step: int) -> None:
        while not self.stop.is_set():
            try:
                item = self._make(step)
            except BaseException as e:  # handed to the training thread, which re-raises it
                self.queue.put(e)
                return
            self.queue.put(item)
            step += 1

    def next(self, step: int):
        """(micro-batches, skipped-item count) for `step` (consecutive steps from the first call)."""
        if self.next_step is None:
            self._start(step)
        if step != self.next_step:
            raise RuntimeError(f"Feed: asked for step {step}, the next one is {self.next_step}")
        item = self._make(step) if self.queue is None else self.queue.get()
        if isinstance(item, BaseException):
            raise item
        self.next_step += 1
        micro, self._state, skipped = item
        return micro, skipped

    def close(self) -> None:
        if self.queue is not None:
            self.stop.set()
            while self.thread.is_alive():
                try:
                    self.queue.get_nowait()
                except Exception:  # queue empty: the producer is between items
                    self.thread.join(timeout=0.1)
