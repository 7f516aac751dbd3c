"""Real clips from video files (PyAV) and image-folder sequences.

Inputs are files (mp4, mov, mkv, webm, avi), folders (searched recursively), globs and brace
patterns: every video file found is one stream, and every folder holding png/jpg frames is one
stream (frames in natural sorted order, ``frame_2`` before ``frame_10``; timestamps
``i / image_fps``).

`VideoClipSource` follows the `ClipSource` protocol (types.py):

* Readers (rank, DataLoader worker) split the work by `partition.py`: by stream when there are
  at least as many streams as readers, else by clip (every reader builds the same epoch plan
  and keeps every R-th clip). Inside a DataLoader worker the worker slot is filled in from
  ``get_worker_info()`` when none was given.
* An epoch plans every clip up front from the cached probes: per stream, the consecutive
  non-overlapping clip starts of `sampling.clip_starts`; with ``random_start`` the same number
  of clips, each at a uniformly random start. The plan is shuffled with
  ``rng([seed, epoch(, reader)])``, so it is a pure function of the epoch and the state is
  just (epoch, position); the next clips after `load_state_dict` are identical.
* Probing demuxes packets only (no decoding, except the first frame as a health check) and
  is cached per stream. A clip decodes from the keyframe before its first frame up to its
  last frame, converting only the frames it uses.
* Cutting (stride / fps resampling / padding / max_side) is `bootstap.data.core.sampling`.
* Bad streams (unreadable, empty, no video stream, too short) are skipped through `SkipLog`,
  one warning each; no usable stream at all raises a ValueError naming the inputs at the first
  iteration.
* Damaged streams cost only their bad frames: the first clip that fails to decode (or a probe
  that finds fewer packets than the container claims: a truncated file) makes the source decode
  the whole stream once (`video_scan.scan`; image folders: every image), with one SkipLog line
  saying how many frames were dropped and where. From the next epoch on, the stream's clips are
  cut from its runs of good consecutive frames; in the epoch of the discovery, planned clips
  that hold a bad frame are passed over (`stream_damage.DamageBook`, part of the state).

Not handled: display-matrix rotation (phone videos come out as stored), non-first video
streams, and audio.
"""

from __future__ import annotations

import hashlib
import logging
import os
from typing import Any, Iterator, Sequence

import numpy as np

from bootstap.data.core.partition import SlotSource
from bootstap.data.core.sampling import cut_clip, select_indices
from bootstap.data.core.types import Clip, ClipSampling, NoUsableData
from bootstap.data.media.stream_damage import DamageBook
from bootstap.data.media.video_scan import VideoScan
from bootstap.data.media.video_streams import StreamError, StreamInfo, decode_frames, discover, probe, scan_stream

log = logging.getLogger(__name__)


class VideoClipSource(SlotSource):
    """Endless, resumable stream of `Clip`s from video files and image folders."""

    def __init__(self, paths: str | os.PathLike | Sequence[str | os.PathLike], sampling: ClipSampling | None = None,
                 seed: int = 0, rank: int = 0, world_size: int = 1, worker: int = 0, num_workers: int = 1,
                 image_fps: float = 30.0) -> None:
        if image_fps <= 0:
            raise ValueError(f"image_fps must be > 0, got {image_fps}")
        super().__init__("video", rank, world_size, worker, num_workers)
        self.paths = [str(paths)] if isinstance(paths, (str, os.PathLike)) else [str(p) for p in paths]
        self.sampling = sampling or ClipSampling()
        self.seed, self.image_fps = int(seed), float(image_fps)
        self._all: list[str] | None = None
        self._probes: dict[str, StreamInfo | None] = {}  # None = failed probe / too short
        self._bad: set[str] = set()  # failed while decoding a clip, and no frame of it decodes
        self._damage = DamageBook(self.sampling, self._scan)  # streams with bad frames (stream_damage.py)
        self._plan: tuple[int, list[tuple[int, int]]] | None = None

    # ---- items, probes, plan --------------------------------------------------------
    @property
    def all_items(self) -> list[str]:
        """Every stream of the inputs (discovered at first use), the same list on every reader."""
        if self._all is None:
            self._all = discover(self.paths, self._skip)
        return self._all

    @property
    def by_unit(self) -> bool:
        """True: streams are split over readers; False: clips are (fewer streams than readers)."""
        return self.reader.by_unit(len(self.all_items))

    @property
    def items(self) -> list[str]:
        """The streams this reader opens."""
        return [self.all_items[i] for i in self.reader.units(len(self.all_items))]

    def info(self, item: str) -> StreamInfo | None:
        """Cached probe of one stream; None (and one skip) when unusable."""
        if item not in self._probes:
            try:
                info = probe(item, self.image_fps)
                if info.claimed is not None and info.claimed > info.num_frames:  # truncated: known before any epoch
                    self._damage.add(item, -1)
                    self._probes[item] = info
                    self._skip(item, self._damage.reason(item))
                if not self._damage.starts(item, info.timestamps, 0):
                    good = f" ({self._damage.scan(item).decoded} decode)" if item in self._damage else ""
                    raise StreamError(f"too short: {info.num_frames} frames{good} for a {self.sampling.length}-frame clip")
            except StreamError as e:
                self._skip(item, str(e))
                info = None
            self._probes[item] = info
        return self._probes[item]

    def _scan(self, item: str) -> VideoScan:
        info = self._probes[item]
        try:
            return scan_stream(info)
        except StreamError as e:  # gone unreadable since its probe: no frame of it is good
            return VideoScan(item, None, None, np.zeros(info.num_frames, bool), [str(e)])

    def plan(self, epoch: int) -> list[tuple[int, int]]:
        """(index into `items`, start frame) of this reader's clips of an epoch, in reading order."""
        if self._plan is not None and self._plan[0] == epoch:
            return self._plan[1]
        r = self.reader
        key = [self.seed, epoch, r.index] if self.by_unit else [self.seed, epoch]  # by item: one shared plan
        rng = np.random.default_rng(key)

        def one_pass() -> list[tuple[int, int]]:
            out = []
            for i, item in enumerate(self.items):
                info = self.info(item)
                if info is None:
                    continue
                shared = not self.by_unit
                if self.sampling.random_start:
                    starts = self._damage.random_starts(item, info.timestamps, epoch, rng, shared)
                else:
                    starts = self._damage.starts(item, info.timestamps, epoch, shared)
                out.extend((i, s) for s in starts)
            return out

        entries = one_pass()
        if not self.by_unit and 0 < len(entries) < r.count:  # fewer clips than readers: more passes
            for _ in range(-(-r.count // len(entries)) - 1):
                entries += one_pass()
        plan = [entries[k] for k in rng.permutation(len(entries))]
        if not self.by_unit:
            plan = [e for p, e in enumerate(plan) if r.owns_position(p, len(self.all_items))]
        if not plan:
            who = f" for reader {r.index} of {r.count} ({len(entries)} clips in all)" if r.count > 1 else ""
            raise NoUsableData(f"no usable video file or image folder in {', '.join(self.paths)}{who}: "
                               f"{self.skips.summary()}")
        self._plan = (epoch, plan)
        return plan

    def read_clip(self, item: str, start: int) -> Clip:
        """The clip of ``item`` starting at source frame ``start``; raises `StreamError`."""
        info = self.info(item)
        if info is None:
            raise StreamError("unusable stream")
        sel = select_indices(info.timestamps, self.sampling, start_index=start)
        if sel is None:
            raise StreamError(f"no clip at start {start}")
        if self._damage.holds_bad(item, sel.indices):
            raise StreamError("holds damaged frames")  # planned before the damage was known; said once already
        frames = decode_frames(info, sel.indices)
        try:
            clip = cut_clip(frames, info.timestamps, self.sampling, start_index=start, source=item)
        except ValueError as e:
            raise StreamError(str(e)) from None
        assert clip is not None
        return clip

    # ---- iteration and state --------------------------------------------------------
    def __iter__(self) -> Iterator[Clip]:
        if self.refresh_reader():  # a DataLoader worker's copy gets its own slot, and its own plan
            self._plan = None
        while True:
            plan = self.plan(self.epoch)
            if self.pos >= len(plan):
                if all(self.items[i] in self._bad for i, _ in plan):
                    raise NoUsableData(f"every stream in {', '.join(self.paths)} failed to decode: {self.skips.summary()}")
                self.epoch, self.pos = self.epoch + 1, 0
                continue
            i, start = plan[self.pos]
            self.pos += 1
            item = self.items[i]
            if item in self._bad:
                continue
            try:
                clip = self.read_clip(item, start)
            except StreamError as e:
                self._on_bad_clip(item, e)
                continue
            yield clip

    def _on_bad_clip(self, item: str, e: StreamError) -> None:
        """A clip failed: find out once which frames of the stream decode; a stream with none is dropped."""
        if item in self._damage:
            return
        sc = self._damage.scan(item)
        if sc.decoded == 0 or sc.note() is None:  # nothing decodes, or a full decode sees no damage
            self._bad.add(item)
            self._skip(item, str(e) if sc.decoded == 0 else f"{e} (a full decode finds no damage)")
            return
        self._damage.add(item, self.epoch)
        self._skip(item, self._damage.reason(item))

    def _skip(self, item: str, reason: str) -> None:
        # after a restore the skip log already holds this item: do not count or warn twice
        if {"item": item, "reason": reason} not in self.skips.items:
            self.skips.skip(item, reason)

    def _fingerprint(self) -> str:
        return hashlib.sha1("\n".join(self.all_items).encode()).hexdigest()[:16]

    def state_dict(self) -> dict[str, Any]:
        return {"epoch": self.epoch, "pos": self.pos, "bad": sorted(self._bad), "skips": self.skips.state_dict(),
                "damaged": self._damage.state_dict(), "items": self._fingerprint()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("items") not in (None, self._fingerprint()):
            log.warning("VideoClipSource: the file set differs from the checkpoint's; resume is not exact")
        self.epoch, self.pos = int(state["epoch"]), int(state["pos"])
        self._bad = set(state.get("bad", []))
        self._damage.load_state_dict(state.get("damaged", {}))
        self._plan = None
        if "skips" in state:
            self.skips.load_state_dict(state["skips"])
