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
* Cutting (stride / fps resampling / padding / max_side) is `bootstap.data.sampling`.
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

import dataclasses
import hashlib
import logging
import os
import re
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from bootstap.data import remote
from bootstap.data.av_io import describe_error, open_input, to_rgb, video_stream
from bootstap.data.image_decode import decode_compressed
from bootstap.data.inputs import IMAGE_EXTS, paths_of
from bootstap.data.partition import SlotSource
from bootstap.data.sampling import cut_clip, resize_max_side, select_indices
from bootstap.data.types import Clip, ClipSampling, NoUsableData
from bootstap.data.stream_damage import DamageBook
from bootstap.data.video_scan import VideoScan, scan

log = logging.getLogger(__name__)


class StreamError(RuntimeError):
    """A stream cannot be probed or decoded; the message is the skip reason."""


def _natural_key(name: str) -> list[Any]:
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", name)]


def _image_files(folder: Path) -> list[Path]:
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTS]
    return sorted(files, key=lambda p: _natural_key(p.name))


def discover(paths: Iterable[str | os.PathLike], on_skip: Callable[[str, str], None] | None = None) -> list[str]:
    """Video files and image folders under ``paths`` (the `inputs` rule), sorted and deduplicated.
    ``on_skip(spec, reason)`` hears about specs with no video in them (None: raise `InputError`)."""
    return sorted(paths_of(paths, ("video", "frames"), on_skip))


@dataclasses.dataclass
class StreamInfo:
    """What a probe learns about one stream (cached per path)."""

    path: str
    timestamps: np.ndarray  # float64 [N] seconds, ascending
    pts: np.ndarray | None = None  # int64 [N] container pts (video files with packet pts)
    images: list[str] | None = None  # frame files (image folders)
    claimed: int | None = None  # frame count the container header states, less edit-list cuts (video files)

    @property
    def num_frames(self) -> int:
        return len(self.timestamps)


def _probe_video(path: str) -> StreamInfo:
    if not remote.is_url(path) and os.path.getsize(path) == 0:
        raise StreamError("empty file (0 bytes)")
    try:
        with open_input(path) as c:
            try:
                s = video_stream(c)
            except ValueError as e:
                raise StreamError(str(e)) from None
            tb = s.time_base
            claimed = int(s.frames) or None
            pts: list[int] = []
            no_pts = False
            first = False
            for pkt in c.demux(s):
                # flush packets carry nothing; "discard" packets are cut by an edit list (mp4/mov)
                # and never come out of the decoder
                if pkt.size == 0 or getattr(pkt, "is_discard", False):
                    claimed = claimed - 1 if claimed and pkt.size else claimed  # the claim counts edit-list cuts
                    continue
                if pkt.pts is None:
                    no_pts = True
                else:
                    pts.append(int(pkt.pts))
                if not first:
                    first = bool(pkt.decode())
            if not first:
                first = bool(s.decode(None))  # flush: a decoder that buffers (B-frames, 1-frame files)
    except StreamError:
        raise
    except Exception as e:  # PyAV raises many types for damaged files: all mean "unreadable"
        raise StreamError(f"unreadable: {describe_error(e)}") from None
    if not pts and not no_pts:
        raise StreamError("no frames")
    if not first:
        raise StreamError("no decodable frame")
    if no_pts or tb is None:
        return _probe_by_decoding(path)
    uniq = np.unique(np.asarray(pts, dtype=np.int64))
    ts = uniq.astype(np.float64) * (tb.numerator / tb.denominator)
    return StreamInfo(path=path, timestamps=ts, pts=uniq, claimed=claimed)


def _probe_by_decoding(path: str) -> StreamInfo:
    """Fallback for streams whose packets carry no pts: decode once and count frames."""
    try:
        with open_input(path) as c:
            s = c.streams.video[0]
            rate = float(s.average_rate or s.guessed_rate or 30)
            n = sum(1 for _ in c.decode(s))
    except Exception as e:
        raise StreamError(f"unreadable: {type(e).__name__}: {e}") from None
    if n == 0:
        raise StreamError("no frames")
    return StreamInfo(path=path, timestamps=np.arange(n, dtype=np.float64) / rate, pts=None)


PROBE_IMAGES = 8


def _probe_images(path: str, fps: float) -> StreamInfo:
    files = [str(p) for p in _image_files(Path(path))]
    if not files:
        raise StreamError("no image files")
    errors = []
    for f in files[:PROBE_IMAGES]:  # one bad first image does not refuse the folder (its frame is dropped later)
        try:
            read_image(f)
            break
        except StreamError as e:
            errors.append(str(e))
    else:
        raise StreamError(errors[0] if len(files) == 1 else f"none of the first {len(errors)} images decodes ({errors[0]})")
    return StreamInfo(path=path, timestamps=np.arange(len(files), dtype=np.float64) / fps, images=files)


def probe(path: str, image_fps: float = 30.0) -> StreamInfo:
    """Frame timestamps of a video file or image folder; raises `StreamError`."""
    if Path(path).is_dir():
        return _probe_images(path, image_fps)
    return _probe_video(path)


def read_image(path: str) -> np.ndarray:
    """RGB uint8 of one frame file; its header size is checked before decoding. Raises `StreamError`."""
    try:
        with open(path, "rb") as f:
            return decode_compressed(f.read())
    except (OSError, ValueError) as e:
        raise StreamError(f"unreadable image {Path(path).name}: {e}") from None


def scan_stream(info: StreamInfo) -> VideoScan:
    """Which frames of a stream decode: every frame of a video (`video_scan.scan`), every image of a folder."""
    if info.images is None:
        try:
            return scan(info.path)
        except Exception as e:
            raise StreamError(f"unreadable: {type(e).__name__}: {e}") from None
    good, errors = np.zeros(len(info.images), bool), []
    for i, f in enumerate(info.images):
        try:
            read_image(f)
            good[i] = True
        except StreamError as e:
            if len(errors) < 3:
                errors.append(str(e))
    return VideoScan(info.path, None, None, good, errors)


def _decode_video(info: StreamInfo, wanted: Sequence[int]) -> dict[int, np.ndarray]:
    """Frames ``wanted`` (indices into info.timestamps) as RGB uint8, decoding as little as possible.

    First try: seek to the keyframe at or before the first wanted frame. If that misses
    frames (imprecise seeking in some containers), decode from the start and drop.
    """
    want = sorted(set(int(i) for i in wanted))
    want_set, hi = set(want), want[-1]
    out: dict[int, np.ndarray] = {}
    seekable = info.pts is not None
    for use_seek in ((True, False) if seekable and want[0] > 0 else (False,)):
        out.clear()
        try:
            with open_input(info.path) as c:
                s = c.streams.video[0]
                if use_seek:
                    c.seek(int(info.pts[want[0]]), stream=s, backward=True, any_frame=False)
                count, started = -1, False
                for fr in c.decode(s):
                    count += 1
                    started = started or fr.key_frame  # frames before it (open-GOP leading B-frames) may lack refs
                    if fr.is_corrupt and started:  # concealed damage: the frame is not what was recorded
                        raise StreamError(f"decode error: corrupt frame at pts {fr.pts}")
                    if seekable:
                        if fr.pts is None:
                            continue
                        j = int(np.searchsorted(info.pts, fr.pts))
                        if j >= len(info.pts) or info.pts[j] != fr.pts:
                            continue
                    else:
                        j = count
                    if j in want_set and j not in out:
                        out[j] = to_rgb(fr)
                    if j >= hi:
                        break
        except StreamError:
            raise
        except Exception as e:
            raise StreamError(f"decode error: {type(e).__name__}: {e}") from None
        if len(out) == len(want):
            return out
    missing = [i for i in want if i not in out]
    raise StreamError(f"decode error: {len(missing)} frame(s) missing, first index {missing[0]}")


def decode_frames(info: StreamInfo, wanted: Sequence[int]) -> dict[int, np.ndarray]:
    """Source frames by index (RGB uint8 [H,W,3]); raises `StreamError`."""
    if info.images is None:
        return _decode_video(info, wanted)
    return {i: read_image(info.images[i]) for i in sorted(set(int(i) for i in wanted))}


def read_video(path: str | os.PathLike, max_side: int | None = None, image_fps: float = 30.0) -> tuple[np.ndarray, np.ndarray]:
    """All frames of a video file or image folder: (uint8 [T,H,W,3] RGB, float64 [T] seconds).

    Raises ValueError naming the path when it cannot be read. ``max_side`` caps the longer
    side with an area downscale.
    """
    try:
        info = probe(str(path), image_fps)
        frames = decode_frames(info, range(info.num_frames))
    except StreamError as e:
        raise ValueError(f"{path}: {e}") from None
    out = [resize_max_side(frames[i], max_side) for i in range(info.num_frames)]
    if len({f.shape for f in out}) != 1:
        raise ValueError(f"{path}: frame size changes within the stream")
    return np.stack(out), info.timestamps.copy()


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
