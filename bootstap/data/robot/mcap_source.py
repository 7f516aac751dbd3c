"""`McapClipSource`: an endless, resumable stream of `Clip`s from the camera topics of recordings:
MCAP files and ROS bags (`recording.open_recording` picks the backend per input).

* Streams: every camera topic of every file (or those matching `topics`, names or globs), one
  stream per (file, topic), sorted by (file, topic) so every reader sees the same list.
* Split across readers: `partition.py` (stream ``i`` -> reader ``i % R`` when there are at least
  as many streams as readers, else every reader takes every R-th clip of the shared list).
* An epoch: each stream contributes one item per non-overlapping clip that fits
  (`sampling.clip_starts`, or one padded clip); items are shuffled with a seed of
  (seed, epoch[, reader]). With ``random_start`` each item draws its start frame from its own
  generator seeded by (seed, epoch, stream, k, repeat), so any item can be rebuilt on demand.
* Resume: the state is (epoch, position in the epoch's item list); `load_state_dict` makes the
  next clips identical to an uninterrupted run without re-reading anything.
* A topic whose frame size changes is cut at each change (`frame_sizes.py`): clips are drawn within one
  segment of one size, never across a change, and the change is said once per stream (in `self.skips`).
* Bad inputs (not MCAP, damaged, depth, unsupported encodings, undecodable clips) go to
  `self.skips` with one warning line each; a source with no usable stream raises ValueError
  when first iterated; an epoch that yields no clip at all raises too, instead of spinning.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from typing import Any, Iterator, Sequence

import numpy as np

from bootstap.data.core.inputs import paths_of
from bootstap.data.robot.mcap_reader import McapFile, StreamIndex, StreamInfo, build_indexes, discover, read_frames
from bootstap.data.robot.frame_sizes import describe, segments, size_changes
from bootstap.data.robot.mcap_video import leading_loss, no_keyframe_reason
from bootstap.data.robot.recording import RECORDING_KINDS, open_recording
from bootstap.data.core.partition import SlotSource
from bootstap.data.core.sampling import clip_starts, cut_clip, select_indices
from bootstap.data.core.types import Clip, ClipSampling, NoUsableData

log = logging.getLogger(__name__)

_OPEN_FILES = 8  # open handles kept per reader


class McapClipSource(SlotSource):
    def __init__(self, paths: str | Sequence[str], topics: str | Sequence[str] | None = None,
                 sampling: ClipSampling | None = None, seed: int = 0, rank: int = 0, world_size: int = 1,
                 worker: int = 0, num_workers: int = 1) -> None:
        super().__init__("mcap", rank, world_size, worker, num_workers)
        self.inputs = [paths] if isinstance(paths, str) else list(paths)
        self.topics = None if topics is None else ([topics] if isinstance(topics, str) else list(topics))
        self.sampling = sampling or ClipSampling()
        self.seed = int(seed)
        self._ready = False
        self._files: OrderedDict[str, McapFile] = OrderedDict()

    # ---- setup (lazy: the object stays picklable for DataLoader workers) ----
    def _file(self, path: str) -> McapFile:
        mf = self._files.pop(path, None) or open_recording(path)
        self._files[path] = mf
        while len(self._files) > _OPEN_FILES:
            self._files.popitem(last=False)[1].close()
        return mf

    def _setup(self) -> None:
        if not self.refresh_reader() and self._ready:  # a DataLoader worker's copy gets its own slot
            return
        files = paths_of(self.inputs, RECORDING_KINDS, self.skips.skip)
        streams: list[StreamInfo] = []
        built: dict[tuple[str, str], StreamIndex] = {}
        for path in files:
            try:
                mf = self._file(path)
                found, skipped, idx = discover(mf, self.topics)
            except Exception as e:
                self.skips.skip(path, f"{e}"[:200] if isinstance(e, ValueError) else f"{type(e).__name__}: {e}"[:200])
                continue
            for topic, why in skipped:
                self.skips.skip(f"{path}:{topic}", why)
            if not found and not skipped:  # no topic to blame: say why the file gives nothing
                self.skips.skip(path, _no_camera(mf, self.topics))
            if mf.damage:
                log.warning("mcap: %s: %s; using the messages before the damage", path, mf.damage)
            streams += found
            built.update({(path, t): v for t, v in idx.items()})
        if not streams:
            topics = f" with topics {self.topics}" if self.topics else ""
            raise NoUsableData(f"no usable camera stream in {', '.join(self.inputs)}{topics}: {self.skips.summary()}")
        self.streams = sorted(streams, key=lambda s: (s.path, s.topic))
        self.by_unit = self.reader.by_unit(len(self.streams))
        self._index(self.reader.units(len(self.streams)), built)
        if not self.indexes and self.by_unit and self.reader.count > 1:
            # every stream this reader owns turned out unusable (too short, undecodable): rather than
            # stop training, fall back to taking every R-th clip of all streams (may overlap others)
            log.warning("mcap: reader %d/%d has no usable stream of its own; reading a share of all streams",
                        self.reader.index, self.reader.count)
            self.by_unit = False
            self._index(list(range(len(self.streams))), built)
        if not self.indexes:
            raise NoUsableData(f"no usable stream among {len(self.streams)} in {', '.join(self.inputs)}: "
                               f"{self.skips.summary()}")
        self._ready = True

    def _index(self, mine: list[int], built: dict[tuple[str, str], StreamIndex]) -> None:
        """Timestamps and clip starts of the given streams (unusable ones are skipped)."""
        self.indexes: dict[int, StreamIndex] = {}
        self.starts: dict[int, list[int]] = {}  # stream -> clip start frames (fixed starts)
        self.spans: dict[int, list[tuple[int, int]]] = {}  # stream -> the [lo, hi) segment of each start
        for path in sorted({self.streams[i].path for i in mine}):
            ids = [i for i in mine if self.streams[i].path == path]
            todo = [self.streams[i].topic for i in ids if (path, self.streams[i].topic) not in built]
            try:
                fresh = build_indexes(self._file(path), todo) if todo else {}
            except Exception as e:
                fresh = {}
                self.skips.skip(path, f"indexing failed: {type(e).__name__}: {e}"[:200])
            for i in ids:
                s = self.streams[i]
                idx = built[(path, s.topic)] if (path, s.topic) in built else fresh.get(s.topic)
                if idx is None:
                    continue
                lead = leading_loss(idx)
                if lead:  # a recording that starts inside a group of pictures: say what is lost
                    self.skips.skip(s.name, lead)
                changes = size_changes(idx)
                if changes:  # cut, not resize: clips come from one segment of one size each
                    self.skips.skip(s.name, f"{describe(changes)}: clips are cut at the change")
                starts, spans = [], []
                for lo, hi in segments(idx):
                    got = clip_starts(idx.timestamps[lo:hi], self.sampling)
                    starts += [lo + k for k in got]
                    spans += [(lo, hi)] * len(got)
                if not starts:
                    self.skips.skip(s.name, no_keyframe_reason(idx) or f"too short: {len(idx)} frames over "
                                            f"{_span(idx):.2f}s for a {self.sampling.length}-frame clip")
                    continue
                self.indexes[i], self.starts[i], self.spans[i] = idx, starts, spans

    # ---- epochs ----
    def _items(self, epoch: int) -> list[tuple[int, int, int]]:
        """(stream, clip k, repeat) of this reader for one epoch, in order."""
        r = self.reader
        items = [(i, k, 0) for i in sorted(self.starts) for k in range(len(self.starts[i]))]
        if self.by_unit:
            rng = np.random.default_rng([self.seed, epoch, r.index, 1])
            return [items[j] for j in rng.permutation(len(items))]
        reps = -(-r.count // len(items))  # every reader gets at least one clip per epoch
        items = [(i, k, rep) for rep in range(reps) for (i, k, _) in items]
        rng = np.random.default_rng([self.seed, epoch, 2])
        items = [items[j] for j in rng.permutation(len(items))]
        return [it for p, it in enumerate(items) if p % r.count == r.index]

    def _clip(self, epoch: int, item: tuple[int, int, int]) -> Clip | None:
        i, k, rep = item
        s, idx = self.streams[i], self.indexes[i]
        rng = np.random.default_rng([self.seed, epoch, i, k, rep])
        lo, hi = self.spans[i][k]  # the whole stream, unless its frame size changes
        ts = idx.timestamps[lo:hi]
        start = None if self.sampling.random_start else self.starts[i][k] - lo
        where = s.name
        try:
            sel = select_indices(ts, self.sampling, rng, start)
            if sel is None:
                raise ValueError("stream too short for a clip")
            where = f"{s.name}@{sel.timestamps[0]:.3f}s"
            frames = read_frames(self._file(s.path), idx, idx.order[lo + sel.indices])
            get = lambda j: frames[int(idx.order[lo + j])]  # noqa: E731
            return cut_clip(get, ts, self.sampling, start_index=sel.start, source=s.name)
        except Exception as e:
            self.skips.skip(where, f"{type(e).__name__}: {e}"[:200])
            return None

    def __iter__(self) -> Iterator[Clip]:
        self._setup()
        while True:
            items = self._items(self.epoch)
            fresh_epoch, produced = self.pos == 0, 0
            while self.pos < len(items):
                item = items[self.pos]
                self.pos += 1
                clip = self._clip(self.epoch, item)
                if clip is not None:
                    produced += 1
                    yield clip
            if fresh_epoch and produced == 0:
                raise NoUsableData(f"a whole epoch of {len(items)} clips failed in {', '.join(self.inputs)}: "
                                   f"{self.skips.summary()}")
            self.epoch, self.pos = self.epoch + 1, 0

    # ---- state ----
    def state_dict(self) -> dict[str, Any]:
        return {"epoch": self.epoch, "pos": self.pos, "seed": self.seed, "skips": self.skips.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("seed", self.seed) != self.seed:
            log.warning("mcap: restoring a state saved with seed %s into seed %s", state["seed"], self.seed)
        self.epoch, self.pos = int(state["epoch"]), int(state["pos"])
        self.skips.load_state_dict(state.get("skips", {}))

    def close(self) -> None:
        for mf in self._files.values():
            mf.close()
        self._files.clear()

    def __getstate__(self) -> dict[str, Any]:
        d = self.__dict__.copy()
        d["_files"] = OrderedDict()  # file handles do not cross processes
        return d


def _no_camera(mf: Any, topics: list[str] | None) -> str:
    cams = [ch.topic for _, ch in mf.camera_channels()] if mf.mode == "indexed" else []
    if topics and cams:
        return f"no camera topic matches {topics} (camera topics: {', '.join(cams)})"
    n = len(mf.summary.channels) if mf.summary is not None else 0
    return f"no camera topic ({n} other topic{'' if n == 1 else 's'})"


def _span(idx: StreamIndex) -> float:
    ts = idx.timestamps
    return float(ts[-1] - ts[0]) if len(ts) else 0.0
