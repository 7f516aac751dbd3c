"""Batches made in DataLoader worker processes, resumable exactly (`data.num_workers` > 0).

Each of a rank's N workers owns a `BatchMaker` whose sources resolve their reader slot
``rank * N + worker`` inside the worker (`partition.py`, through ``get_worker_info``), and
makes the steps ``start + w, start + w + N, ...``; torchdata's `StatefulDataLoader` hands them
out round-robin, in order. A step's micro-batches are thus a function of (seed, rank, N, step,
that worker's data state), whatever the other workers do.

Resume: the loader runs with ``snapshot_every_n_steps=1``, so every batch comes with its
worker's state (the dataset's `state_dict` after making it), and the loader's `state_dict` is
taken on the consumer side: the state of the last batch handed out per worker and which
worker is next. A checkpoint after step s therefore resumes at s + 1 however far the workers
had prepared ahead. The data stream depends on N (the split does), so a checkpoint resumes
only with the same `data.num_workers`.

Skipped items: each batch carries its worker's running skip count and the skip entries
(item, reason) new since its previous batch; the worker also logs them itself. An error in a
worker (e.g. `NoUsableData`) travels as an item and is raised again, unchanged, in the
training process, so a user error stays one line.

Stalls (`data.worker_timeout`, seconds; 0 = wait for ever): the training process waits at most that long for
the next step. When a worker produces nothing for that long (blocked in a decoder, or in a read from storage
that never answers), `next` raises `DataStall`, one line naming the worker and the input it last opened (each
worker copies the path it opens, `bootstap.data.core.reading`, into shared memory the training process reads).
The run stops (exit 2) rather than going on without that worker's input: its state is inside the blocked
process, so skipping the input could not be resumed exactly. Nothing is saved after the stall; the checkpoints of
the steps done stay, and rerunning the same command resumes from the last one. `close` then kills workers that
did not stop (they ignore SIGTERM, below), so none is left blocked behind the run.

Processes: workers are forked where the platform allows (they start in milliseconds and inherit
the logging set-up), after OpenCV is set to one thread (a forked pool deadlocks); they ignore
SIGTERM / SIGUSR1, which the training process handles (save, then shut the workers down).
"""

from __future__ import annotations

import dataclasses
import logging
import multiprocessing
import pickle
import signal
import traceback
import warnings
from typing import Any

import torch
from torch.utils.data import IterableDataset, get_worker_info
from torchdata.stateful_dataloader import StatefulDataLoader

from augment import AugmentConfig
from bootstap.data.core import reading
from bootstap.data.core.types import SkipLog
from bootstap.train.feed.batch_types import Batch
from bootstap.train.feed.batches import BatchMaker, Feed, check_num_workers
from bootstap.train.train_config import DataConf

log = logging.getLogger(__name__)

SLOT_BYTES = 512  # per worker: the path it last opened (UTF-8, NUL-terminated, cut to fit)


class DataStall(ValueError):
    """A data worker produced nothing for `data.worker_timeout` seconds; one line naming it and its input. A
    ValueError, which the CLI reports as a problem the user can fix: one line, exit 2."""


def _write_slot(buf, worker: int, path: str) -> None:
    data = path.encode("utf-8", "replace")[:SLOT_BYTES - 1] + b"\0"
    buf[worker * SLOT_BYTES:worker * SLOT_BYTES + len(data)] = data


def _read_slot(buf, worker: int) -> str:
    raw = bytes(buf[worker * SLOT_BYTES:(worker + 1) * SLOT_BYTES])
    return raw.split(b"\0", 1)[0].decode("utf-8", "replace")


@dataclasses.dataclass
class MakerSpec:
    """What a worker needs to build its own `BatchMaker` (picklable)."""

    data: DataConf
    augment: AugmentConfig
    image_size: tuple[int, int]
    n_real: int
    n_syn: int
    seed: int
    rank: int = 0
    world: int = 1
    refine_side: int = 0

    def build(self, worker: int | None = None) -> BatchMaker:
        return BatchMaker(self.data, self.augment, self.image_size, self.n_real, self.n_syn, self.seed, self.rank,
                          self.world, worker=worker, refine_side=self.refine_side)


@dataclasses.dataclass
class StepItem:
    """One step's micro-batches as a worker sends them."""

    step: int
    worker: int
    micro: list[Batch]
    skipped: int  # the worker's running total of skipped items (BatchMaker.skipped)
    new_skips: list[dict[str, str]]  # skip entries {item, reason} since the worker's previous item
    clips: list[str]  # the real clips of the step, "source@start" (diagnostics and tests)


@dataclasses.dataclass
class WorkerFailure:
    """An exception raised in a worker, sent as an item and raised again by the consumer."""

    error: BaseException
    worker: int
    trace: str


def skip_logs(maker: BatchMaker) -> list[SkipLog]:
    """The skip log of every source of a maker (each source of a RoundRobin separately)."""
    logs = []
    for source in (maker.real, maker.syn):
        for part in getattr(source, "sources", [source]) if source is not None else []:
            if getattr(part, "skips", None) is not None:
                logs.append(part.skips)
    return logs


def _portable(e: BaseException) -> BaseException:
    """`e` if it survives pickling (it crosses a process boundary), else a RuntimeError with its text."""
    try:
        pickle.loads(pickle.dumps(e))
        return e
    except Exception:
        return RuntimeError(f"{type(e).__name__}: {e}")


class StepDataset(IterableDataset):
    """The endless stream of steps of one worker; stateful (`state_dict` / `load_state_dict`).

    `start` (the first step of the run's first loader) must be set before the workers start.
    A worker state is ``{"fresh": True}`` until the worker has built its maker."""

    def __init__(self, spec: MakerSpec, accum: int):
        self.spec, self.accum = spec, accum
        self.start: int | None = None
        self.maker: BatchMaker | None = None
        self.pending: dict | None = None  # a loaded state, applied when the worker builds its maker
        self.next_step: int | None = None
        self.reported: list[int] = []  # skip entries already sent, per skip log
        self.reading = None  # shared bytes, SLOT_BYTES per worker: the path each worker last opened (WorkerFeed)

    def state_dict(self) -> dict:
        if self.maker is None:
            return self.pending or {"fresh": True}
        return {"maker": self.maker.state_dict(), "next_step": self.next_step, "reported": list(self.reported)}

    def load_state_dict(self, state: dict) -> None:
        self.pending = None if state.get("fresh") else state

    def _new_skips(self) -> list[dict[str, str]]:
        logs = skip_logs(self.maker)
        self.reported += [0] * (len(logs) - len(self.reported))
        new = []
        for i, sl in enumerate(logs):
            done = min(self.reported[i], len(sl.items))
            new += sl.items[done:]
            self.reported[i] = len(sl.items)
        return new

    def __iter__(self):
        info = get_worker_info()
        worker, count = (info.id, info.num_workers) if info is not None else (0, 1)
        if self.reading is not None and info is not None:
            reading.set_hook(lambda path: _write_slot(self.reading, worker, path))
        try:
            if self.maker is None:
                self.maker = self.spec.build(worker)
                self.maker.uint8_videos = True  # scaled to [-1, 1] by `Batch.to`, after the copy out of the worker
                if self.pending is not None:
                    self.maker.load_state_dict(self.pending["maker"])
                    self.next_step, self.reported = int(self.pending["next_step"]), list(self.pending["reported"])
                else:
                    if self.start is None:
                        raise RuntimeError("StepDataset.start is not set")
                    self.next_step = self.start + worker  # skips while building go with the first item
                self.pending = None
            while True:
                step = self.next_step
                self.maker.set_step(step)
                micro = [self.maker.next_batch() for _ in range(self.accum)]
                self.next_step = step + count
                yield StepItem(step, worker, micro, self.maker.skipped(), self._new_skips(),
                               list(self.maker.last_clips))
        except Exception as e:
            yield WorkerFailure(_portable(e), worker, traceback.format_exc())


def _as_is(item: Any) -> Any:
    return item


def _init_worker(worker_id: int) -> None:
    # a stop signal sent to the whole process group (SLURM preemption, a terminal) is the training
    # process's to handle: it saves and then shuts the workers down; a worker killed by it first
    # would end the run with "DataLoader worker exited unexpectedly" instead
    for sig in (signal.SIGTERM, signal.SIGUSR1):
        signal.signal(sig, signal.SIG_IGN)


def _one_opencv_thread() -> None:
    """OpenCV to one thread in this process, before forking: a forked child inherits OpenCV's thread pool
    without its threads, and changing the thread count there (or running a parallel loop on that pool)
    deadlocks. Set here, where the threads exist, the count is 1 in the workers and nothing waits on them."""
    try:
        import cv2
    except ImportError:  # OpenCV is optional for synthetic-only runs
        return
    if cv2.getNumThreads() != 1:
        log.info("OpenCV set to one thread before starting the data workers")
        cv2.setNumThreads(1)


def _context():
    """fork where the platform has it: a worker starts in milliseconds and inherits the logging set-up."""
    return multiprocessing.get_context("fork") if "fork" in multiprocessing.get_all_start_methods() else None


class WorkerFeed:
    """`Feed`'s contract (`next(step)`, `state_dict`, `load_state_dict`, `close`) over N worker processes."""

    def __init__(self, spec: MakerSpec, accum: int, num_workers: int, prefetch: int = 0, timeout: float = 0):
        if num_workers < 1:
            raise ValueError(f"WorkerFeed needs num_workers >= 1, got {num_workers}")
        self.num_workers, self.timeout, self.rank, self.world = num_workers, float(timeout), spec.rank, spec.world
        self.dataset = StepDataset(spec, accum)
        context = _context()
        self.dataset.reading = (context or multiprocessing.get_context()).RawArray("c", num_workers * SLOT_BYTES)
        # the loader draws its base seed from this generator, not from the global torch RNG (which
        # a resumed run restores from its checkpoint: a draw there would change the training stream)
        gen = torch.Generator().manual_seed(spec.seed * 1000 + spec.rank)
        with warnings.catch_warnings():  # torchdata 0.11 calls a deprecated torch.set_vital
            warnings.filterwarnings("ignore", message=".*set_vital.*")
            self.loader = StatefulDataLoader(self.dataset, batch_size=None, num_workers=num_workers,
                                             collate_fn=_as_is, prefetch_factor=max(1, prefetch),
                                             snapshot_every_n_steps=1, multiprocessing_context=context,
                                             worker_init_fn=_init_worker, generator=gen, timeout=self.timeout)
        self._it = None
        self.next_step: int | None = None
        self.worker_skipped = [0] * num_workers
        self.skips = SkipLog("data workers")  # every worker's skip entries, as relayed with the batches
        self._loaded: dict | None = None
        self._final: dict | None = None  # the state at close
        self._stalled: int | None = None  # the worker that stalled (`_stall`)

    def state_dict(self) -> dict:
        if self._final is not None:
            return self._final
        if self._it is None:
            return self._loaded or {"num_workers": self.num_workers, "start": None, "loader": None,
                                    "skipped": list(self.worker_skipped), "skips": self.skips.state_dict()}
        return {"num_workers": self.num_workers, "start": self.dataset.start, "loader": self.loader.state_dict(),
                "skipped": list(self.worker_skipped), "skips": self.skips.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        if self.next_step is not None:
            raise RuntimeError("WorkerFeed.load_state_dict after the first batch")
        check_num_workers(state, self.num_workers)
        self._loaded = state
        self.worker_skipped = [int(n) for n in state["skipped"]]
        self.skips.load_state_dict(state["skips"])

    def _start(self, step: int) -> None:
        loaded = self._loaded
        if loaded is not None and loaded["start"] is not None:
            self.dataset.start = int(loaded["start"])
            self.loader.load_state_dict(loaded["loader"])
        else:
            self.dataset.start = step
        self.next_step = step
        if self.loader.multiprocessing_context is not None and \
                self.loader.multiprocessing_context.get_start_method() == "fork":
            _one_opencv_thread()
        self._it = iter(self.loader)

    def next(self, step: int):
        """(micro-batches, skipped-item count of every worker together) for `step`."""
        if self.next_step is None:
            self._start(step)
        if step != self.next_step:
            raise RuntimeError(f"WorkerFeed: asked for step {step}, the next one is {self.next_step}")
        try:
            item = next(self._it)
        except RuntimeError as e:  # the loader's own words for an expired `timeout`
            if self.timeout and str(e).startswith("DataLoader timed out"):
                raise self._stall(step) from None
            raise
        if isinstance(item, WorkerFailure):
            log.debug("data worker %d failed:\n%s", item.worker, item.trace)
            item.error.add_note(f"(in data worker {item.worker}; its traceback:\n{item.trace})")
            raise item.error
        if item.step != step:
            raise RuntimeError(f"data worker {item.worker} made step {item.step}, the run is at step {step}")
        self.worker_skipped[item.worker] = item.skipped
        for entry in item.new_skips:  # the worker has logged them; here they are counted
            self.skips.counts[entry["reason"]] += 1
            self.skips.items.append(entry)
        self.last_clips = item.clips
        self.next_step += 1
        return item.micro, sum(self.worker_skipped)

    def _stall(self, step: int) -> DataStall:
        worker = (step - self.dataset.start) % self.num_workers  # worker w makes the steps start + w + kN
        path = _read_slot(self.dataset.reading, worker)
        who = f"data worker {worker}" + (f" of rank {self.rank}" if self.world > 1 else "")
        what = f"last opened {path}" if path else "it has opened no input yet"
        t = f"{self.timeout:g}"
        log.debug("%s stalled at step %d", who, step)
        self._stalled = worker
        return DataStall(f"{who} produced nothing for {t} s (data.worker_timeout={t}; {what}); stopping; the "
                         "last checkpoint is kept: fix or remove that input, or raise data.worker_timeout, and rerun "
                         "the same command to resume")

    def close(self) -> None:
        if self._it is None or self._final is not None:
            return
        self._final = self.state_dict()
        workers = list(getattr(self._it, "_workers", []))
        if self._stalled is not None and self._stalled < len(workers):
            # it cannot answer the stop request: killed first, not after the shutdown's wait (5 s). Its pid leaves
            # the loader's SIGCHLD watch before, or its death would raise "worker killed" in this process
            from torch.utils.data import _utils

            if getattr(self._it, "_worker_pids_set", False):
                _utils.signal_handling._remove_worker_pids(id(self._it))
                self._it._worker_pids_set = False
            workers[self._stalled].kill()
            workers[self._stalled].join(5)
        self._it._shutdown_workers()  # asks each worker to stop and waits a few seconds; then SIGTERM
        self._it = None
        for w in workers:  # a worker blocked in a read ignores both (it ignores SIGTERM: `_init_worker`)
            if w.is_alive():
                log.debug("data worker pid %d did not stop; killing it", w.pid)
                w.kill()
                w.join(5)


def build_feed(d: DataConf, aug: AugmentConfig, image_size: tuple[int, int], n_real: int, n_syn: int, seed: int,
               rank: int, world: int, accum: int, refine_side: int = 0):
    """`Feed` (in this process, `data.num_workers=0`) or `WorkerFeed` (`data.num_workers` processes).
    refine_side > 0: real clips carry their clean frames at that long side (pseudo_label.refine)."""
    if d.num_workers == 0:
        return Feed(BatchMaker(d, aug, image_size, n_real, n_syn, seed, rank, world, refine_side=refine_side),
                    accum, d.prefetch)
    spec = MakerSpec(d, aug, tuple(image_size), n_real, n_syn, seed, rank, world, refine_side)
    return WorkerFeed(spec, accum, d.num_workers, d.prefetch, d.worker_timeout)


__all__ = ["DataStall", "MakerSpec", "StepDataset", "WorkerFeed", "build_feed"]
