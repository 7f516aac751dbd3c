"""Video files and image folders as frame streams: discovery, probes (packets only) and decoding.

`discover` lists the streams of the inputs (a video file, or a folder of png/jpg frames in natural sorted
order, ``frame_2`` before ``frame_10``); `probe` gives a stream's `StreamInfo` (frame times, size, keyframe
positions) from demuxing alone; `decode_frames` decodes the frames a clip needs, from the keyframe before its
first frame; `read_video` reads a whole stream. `video.VideoClipSource` cuts clips from these streams.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import re
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from bootstap.data.core import remote
from bootstap.data.media.av_io import describe_error, open_input, to_rgb, video_stream
from bootstap.data.media.image_decode import decode_compressed
from bootstap.data.core.inputs import IMAGE_EXTS, paths_of
from bootstap.data.core.sampling import resize_max_side
from bootstap.data.media.video_scan import VideoScan, scan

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


def read_video(path: str | os.PathLike, max_side: int | None = None, image_fps: float = 30.0,
               max_frames: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """All frames of a video file or image folder: (uint8 [T,H,W,3] RGB, float64 [T] seconds).

    Raises ValueError naming the path when it cannot be read. ``max_side`` caps the longer
    side with an area downscale; ``max_frames`` reads only the first frames (decoding stops there).
    """
    try:
        info = probe(str(path), image_fps)
        n = info.num_frames if max_frames is None else min(info.num_frames, max(1, max_frames))
        frames = decode_frames(info, range(n))
    except StreamError as e:
        raise ValueError(f"{path}: {e}") from None
    out = [resize_max_side(frames[i], max_side) for i in range(n)]
    if len({f.shape for f in out}) != 1:
        raise ValueError(f"{path}: frame size changes within the stream")
    return np.stack(out), info.timestamps[:n].copy()
