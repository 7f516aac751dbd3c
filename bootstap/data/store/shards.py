"""Tar shards in the WebDataset layout: one sample = ``KEY.mp4`` + ``KEY.json``.

Reading (`ShardClipSource`): shards are given as paths, folders, globs or brace patterns
(``data-{000..009}.tar``) and streamed sequentially (``tarfile`` mode ``r|*``, no seeking).
Members are grouped into samples by key (the member name up to the first dot of its basename),
as WebDataset does.

* Split across readers (`partition.py`, R = world_size * num_workers readers): with at least R
  shards, shard ``i`` (sorted by path; by index in the list in force) belongs to reader ``i % R``, which reads its shards in an
  order shuffled per epoch. With fewer shards, every reader reads every shard (same per-epoch
  order) and keeps the sample at global position ``p`` when ``p % R == r``; positions keep
  counting across epochs so that every reader gets samples even when there are fewer than R.
* A shuffle buffer of ``shuffle_buffer`` samples (still-compressed bytes) reorders each reader's
  stream; decoding happens after the buffer, only for samples that are yielded.
* Epochs repeat forever; shard order, buffer and random clip starts are seeded by
  (seed, epoch, reader), so an epoch is a deterministic sequence.
* A manifest (``manifest.json``, or a folder holding one) gives its shards in (added, name) order.
  ``refresh_every=N``: `set_step` re-reads the inputs at the first step it sees in each period of N steps
  (steps N, 2N, ... in one process; a DataLoader worker making every k-th step: its first in the period) and new shards
  join (current epoch or next: `shard_order.py`).
* Resume (exact, by replay): the state is (epoch, samples emitted so far in the epoch, global
  position at the epoch start). `load_state_dict` + iteration re-reads the epoch from its start
  and discards the first ``pos`` emitted samples without decoding them, so the next clips are
  identical to an uninterrupted run. Cost: re-reading (not decoding) that part of the epoch.

Writing (`ShardWriter`): samples go to a temporary ``.NAME.tar.<random>.tmp`` (`model.files.AtomicFile`), renamed to
``NAME.tar`` only when the shard is complete, so a crash never leaves a partial ``.tar``. A write that fails
(a full disk, a file-size limit) is `model.files.WriteFailed` naming the shard, and its temporary file is gone. An output URL
(``s3://bucket/prefix``) gets each shard as one complete upload (`remote.atomic_writer`); shards are read
from URLs as streams (`remote.open_read`).
"""

from __future__ import annotations

import io
import json
import logging
import os
import tarfile
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from bootstap.data.media import av_io

from bootstap.data.core import remote
from bootstap.data.store.manifest import list_shards
from bootstap.data.core.partition import SlotSource
from bootstap.data.store.shard_order import epoch_order, joined_order
from bootstap.data.core.sampling import cut_clip
from bootstap.data.core.types import Clip, ClipSampling, NoUsableData
from model.files import WriteFailed

log = logging.getLogger(__name__)

VIDEO_KEYS = ("mp4", "mov", "mkv", "webm", "avi")


def split_key(name: str) -> tuple[str, str]:
    """'dir/abc.x.json' -> ('dir/abc', 'x.json') (WebDataset keys end at the basename's first dot)."""
    d, base = os.path.split(name)
    stem, _, ext = base.partition(".")
    return (f"{d}/{stem}" if d else stem), ext.lower()


def iter_samples(path: str) -> Iterator[dict[str, Any]]:
    """Samples of one shard in file order: {'__key__': key, ext: bytes, ...}. On damage it yields
    the sample in progress (its members read so far) and then raises."""
    cur: dict[str, Any] | None = None
    try:
        with remote.open_read(path) as f, tarfile.open(fileobj=f, mode="r|*") as tf:
            for m in tf:
                if not m.isfile():
                    continue
                key, ext = split_key(m.name)
                data = tf.extractfile(m).read()
                if len(data) != m.size:
                    raise tarfile.ReadError(f"member {m.name} cut short")
                if cur is not None and cur["__key__"] != key:
                    done, cur = cur, None
                    yield done
                if cur is None:
                    cur = {"__key__": key}
                cur[ext] = data
            # tarfile reads a header cut short as the end of the archive; a size that is not
            # whole 512-byte blocks gives such a cut away
            if f.seek(0, os.SEEK_END) % 512:  # the size, for local files and objects alike
                raise tarfile.ReadError("file cut short (size is not a whole number of 512-byte blocks)")
    except Exception:
        if cur is not None:
            yield cur
        raise
    if cur is not None:
        yield cur


def _shuffled(items: Iterator[Any], size: int, rng: np.random.Generator) -> Iterator[Any]:
    buf: list[Any] = []
    for it in items:
        if len(buf) < size:
            buf.append(it)
            continue
        j = int(rng.integers(len(buf)))
        out, buf[j] = buf[j], it
        yield out
    while buf:
        j = int(rng.integers(len(buf)))
        buf[j], buf[-1] = buf[-1], buf[j]
        yield buf.pop()


class ShardClipSource(SlotSource):
    """Endless, resumable `Clip`s from tar shards; see the module docstring for the rules."""

    def __init__(self, paths: str | Sequence[str], sampling: ClipSampling | None = None, seed: int = 0,
                 rank: int = 0, world_size: int = 1, worker: int = 0, num_workers: int = 1,
                 shuffle_buffer: int = 64, refresh_every: int = 0) -> None:
        super().__init__("shards", rank, world_size, worker, num_workers)
        self.inputs = [paths] if isinstance(paths, str) else list(paths)
        self.sampling = sampling or ClipSampling()
        self.seed = int(seed)
        self.shuffle_buffer = max(1, int(shuffle_buffer))
        self.refresh_every = int(refresh_every)
        self.refreshed = 0  # the period (step // refresh_every) of the last refresh
        self.offset = 0
        self._bad_shards: set[str] = set()
        self.shards: list[str] | None = None  # in force; only grows, by appending (shard id = index here)
        self.versions: dict[str, int] = {}  # manifest -> version in force
        self.epoch_base: int | None = None  # shards in the current epoch's own order (set at its start)
        self.joins: list[list[int]] = []  # this epoch's [emitted position, shard count] refresh events

    def _list(self) -> tuple[dict[str, int], list[str]]:
        return list_shards(self.inputs, self.skips.skip)

    def _setup(self) -> None:
        self.refresh_reader()  # a DataLoader worker's copy gets its own slot
        if self.shards is None:
            self.versions, self.shards = self._list()
        if not self.shards:
            raise NoUsableData(f"no tar shard in {', '.join(self.inputs)}: {self.skips.summary()}")

    def set_step(self, step: int) -> None:
        """`refresh` at the first step of each period of `refresh_every` (> 0) steps after the first: at
        steps N, 2N, ... in one process; a DataLoader worker that makes every k-th step refreshes at its first
        step in each period (a pure function of the steps it makes)."""
        if self.refresh_every > 0 and step // self.refresh_every > self.refreshed:
            self.refreshed = step // self.refresh_every
            self.refresh(step)

    def refresh(self, step: int | None = None) -> int:
        """Re-read the inputs; new shards join the list in force (shard_order.py). Returns how many joined."""
        if self.shards is None:
            self.versions, self.shards = self._list()
            return 0
        versions, listed = self._list()
        known = set(self.shards)
        new = [p for p in listed if p not in known]
        before, self.versions = dict(self.versions), {**self.versions, **versions}
        if new:
            self.shards += new
            self.joins.append([self.pos, len(self.shards)])
        log.log(logging.INFO if new else logging.DEBUG,
                "shards: refresh at step %s: manifest version %s -> %s, %d new shards (%d in force)", step,
                _versions(before), _versions(self.versions), len(new), len(self.shards))
        return len(new)

    def _raw(self, epoch: int, queue: list[int], by_unit: bool, counter: list[int],
             exhausted: list[bool]) -> Iterator[tuple[int, int, dict[str, Any]]]:
        """(shard id, sample index in shard, sample) owned by this reader, before shuffling; `queue` may grow
        while this runs. `counter[0]` counts every sample read (the global position in by-item mode);
        `exhausted[0]` turns True when the queue is done."""
        r = self.reader
        k = 0
        while k < len(queue):
            sid, k = queue[k], k + 1
            path = self.shards[sid]
            j = -1
            try:
                for j, sample in enumerate(iter_samples(path)):
                    p = self.offset + counter[0]
                    counter[0] += 1
                    if by_unit or p % r.count == r.index:
                        yield sid, j, sample
            except Exception as e:
                if path not in self._bad_shards:
                    self._bad_shards.add(path)
                    self.skips.skip(path, f"unreadable shard after {j + 1} samples ({type(e).__name__}: {e})"[:200])
        exhausted[0] = True

    def _clip(self, epoch: int, sid: int, j: int, sample: dict[str, Any]) -> Clip | None:
        name = f"{self.shards[sid]}:{sample['__key__']}"
        try:
            video = next((sample[k] for k in VIDEO_KEYS if k in sample), None)
            if video is None:
                raise ValueError(f"no video member (has {sorted(k for k in sample if k != '__key__')})")
            meta = json.loads(sample["json"]) if "json" in sample else {}
            frames, times = av_io.decode_all(video)
            ts = meta.get("timestamps")
            if ts is None or len(ts) != len(frames):
                ts = float(meta.get("start", 0.0)) + (times - times[0])
            rng = np.random.default_rng([self.seed, epoch, sid, j])
            clip = cut_clip(frames, np.asarray(ts, dtype=np.float64), self.sampling, rng, source=name)
            if clip is None:
                raise ValueError(f"too short: {len(frames)} frames for a {self.sampling.length}-frame clip")
            return clip
        except Exception as e:
            self.skips.skip(name, f"{type(e).__name__}: {e}"[:200])
            return None

    def __iter__(self) -> Iterator[Clip]:
        self._setup()
        empty_epochs = 0
        while True:
            if self.epoch_base is None:  # a new epoch: every shard in force takes part from its start
                self.epoch_base, self.joins = len(self.shards), []
            by_unit = self.reader.by_unit(self.epoch_base)
            queue = epoch_order(self.seed, self.epoch, self.reader, self.epoch_base)
            counter, exhausted = [0], [False]
            rng = np.random.default_rng([self.seed, self.epoch, self.reader.index, 3])
            stream = _shuffled(self._raw(self.epoch, queue, by_unit, counter, exhausted), self.shuffle_buffer, rng)
            produced, n, applied, known = 0, 0, 0, self.epoch_base
            while True:
                while applied < len(self.joins) and self.joins[applied][0] <= n:  # refreshes before item n
                    hi = self.joins[applied][1]
                    if by_unit and not exhausted[0]:  # else they take part from the next epoch
                        queue += joined_order(self.seed, self.epoch, self.reader, applied, known, hi)
                    known, applied = max(known, hi), applied + 1
                item = next(stream, None)
                if item is None:
                    break
                n += 1
                if n <= self.pos:  # replaying after a restore
                    continue
                self.pos = n
                clip = self._clip(self.epoch, *item)
                if clip is not None:
                    produced += 1
                    yield clip
            empty_epochs = 0 if produced else empty_epochs + 1
            if counter[0] == 0 or empty_epochs > self.reader.count:
                raise NoUsableData(f"no usable clip in {', '.join(self.inputs)} ({counter[0]} samples read): "
                                   f"{self.skips.summary()}")
            self.offset += counter[0] if not by_unit else 0
            self.epoch, self.pos, self.epoch_base = self.epoch + 1, 0, None

    def state_dict(self) -> dict[str, Any]:
        return {"epoch": self.epoch, "pos": self.pos, "offset": self.offset, "seed": self.seed,
                "skips": self.skips.state_dict(), "shards": None if self.shards is None else list(self.shards),
                "versions": dict(self.versions), "epoch_base": self.epoch_base,
                "joins": [list(j) for j in self.joins], "refreshed": self.refreshed}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.epoch, self.pos, self.offset = int(state["epoch"]), int(state["pos"]), int(state.get("offset", 0))
        self.skips.load_state_dict(state.get("skips", {}))
        if state.get("shards") is not None:  # the list in force then (older states: listed again)
            self.shards = list(state["shards"])
            self.versions = {k: int(v) for k, v in state.get("versions", {}).items()}
            self.epoch_base = state.get("epoch_base")
            self.joins = [list(map(int, j)) for j in state.get("joins", [])]
        self.refreshed = int(state.get("refreshed", 0))


def _versions(v: dict[str, int]) -> str:
    return ",".join(str(x) for x in v.values()) if v else "-"


class ShardWriter:
    """Writes samples into ``{prefix}-{000000}.tar``, ``max_samples`` per shard, each shard
    appearing atomically (`model.files.AtomicFile`). `finish()` closes the last one."""

    def __init__(self, out_dir: str | Path, prefix: str, max_samples: int) -> None:
        self.out_dir, self.prefix, self.max_samples = os.fspath(out_dir), prefix, max(1, int(max_samples))
        remote.makedirs(self.out_dir)
        self.written: list[dict[str, Any]] = []  # {"name", "clips"} per finished shard
        self._tar: tarfile.TarFile | None = None
        self._f = None
        self._count = 0

    def _open(self) -> None:
        name = f"{self.prefix}-{len(self.written):06d}.tar"
        self._name = name
        self._f = remote.atomic_writer(remote.join(self.out_dir, name))
        self._tar = tarfile.open(fileobj=self._f.file, mode="w", format=tarfile.USTAR_FORMAT)
        self._count = 0

    def add(self, key: str, members: dict[str, bytes]) -> None:
        try:
            if self._tar is None:
                self._open()
            for ext, data in members.items():
                info = tarfile.TarInfo(f"{key}.{ext}")
                info.size, info.mode, info.mtime = len(data), 0o644, 0
                self._tar.addfile(info, io.BytesIO(data))
        except OSError as e:
            raise self._failed(e) from None
        self._count += 1
        if self._count >= self.max_samples:
            self._close()

    def _failed(self, e: OSError) -> WriteFailed:
        """The shard in progress is dropped; the error names it (one line)."""
        path = remote.join(self.out_dir, self._name)
        self.abort()
        if isinstance(e, WriteFailed):
            return e
        return WriteFailed(e.errno, f"could not write {path}: {e.strerror or e}")

    def _close(self) -> None:
        if self._tar is None:
            return
        try:
            self._tar.close()
            self._f.commit()
        except OSError as e:
            raise self._failed(e) from None
        self.written.append({"name": self._name, "clips": self._count})
        self._tar = self._f = None

    def finish(self) -> list[dict[str, Any]]:
        self._close()
        return self.written

    def abort(self) -> None:
        """Drop the shard in progress (its .tmp file)."""
        if self._tar is None:
            return
        tar, f, self._tar, self._f = self._tar, self._f, None, None
        try:
            tar.close()  # closes nothing of the file object; may fail writing its end blocks, as the writes did
        except OSError:
            pass  # the shard is being dropped: the error that matters is the one that made us drop it
        try:
            f.abort()
        except OSError:  # closing the file flushed its buffer into the same failing file system
            Path(f.tmp).unlink(missing_ok=True)
