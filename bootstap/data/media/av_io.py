"""Small PyAV helpers for the ingest/shard/inspect tools: probe, decode, encode an mp4 clip.

(The training-time video source is `video.py`; these helpers only serve the tools in this area.)
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
from fractions import Fraction
from typing import Any, Iterator

import av
import numpy as np

from bootstap.data.core import reading, remote

log = logging.getLogger(__name__)

_ENCODER: str | None = None


def encoder_name() -> str:
    """'libx264' when PyAV has it, else 'mpeg4' (with one warning)."""
    global _ENCODER
    if _ENCODER is None:
        try:
            av.codec.Codec("libx264", "w")
            _ENCODER = "libx264"
        except Exception:
            log.warning("PyAV has no libx264 encoder; writing MPEG-4 Part 2 clips instead")
            _ENCODER = "mpeg4"
    return _ENCODER


def to_rgb(frame: av.VideoFrame) -> np.ndarray:
    """RGB uint8 [H,W,3] of a decoded frame. swscale runs single-threaded: with its thread pool
    (FFmpeg 8), a process forked after a conversion (a DataLoader worker) deadlocks in the next one."""
    return frame.reformat(format="rgb24", threads=1).to_ndarray()


def describe_error(e: BaseException, limit: int = 300) -> str:
    """A one-line reason for a failed read: FFmpeg errors without their errno noise."""
    if isinstance(e, av.error.FFmpegError):
        return f"not a decodable video ({e.strerror})"[:limit]
    return (str(e) if isinstance(e, ValueError) and str(e) else f"{type(e).__name__}: {e}")[:limit]


@contextlib.contextmanager
def open_input(src: str | os.PathLike | bytes) -> Iterator[Any]:
    """``with open_input(src) as container``: a PyAV input container of a path, a URL (read as a stream,
    `remote.open_read`) or bytes."""
    reading.opening(src)  # named in a data worker's stall message (bootstap/train/feed/loader.py)
    if isinstance(src, (bytes, bytearray)):
        with av.open(io.BytesIO(src)) as c:
            yield c
    elif remote.is_url(src):
        with remote.open_read(src) as f, av.open(f) as c:
            yield c
    else:
        with av.open(os.fspath(src)) as c:
            yield c


_open = open_input


def video_stream(c: Any) -> Any:
    """The first video stream of an open container; ValueError (a reason) when there is none or when it has
    no codec parameters (a file cut before them)."""
    if not c.streams.video:
        kinds = ", ".join(st.type for st in c.streams) or "none"
        raise ValueError(f"no video stream (streams: {kinds})")
    s = c.streams.video[0]
    if s.codec_context is None:
        raise ValueError("its video stream has no codec parameters (the file is cut or damaged before them)")
    return s


def probe(src: str | os.PathLike | bytes) -> dict[str, Any]:
    """Stream information of the first video stream (frames counted by demuxing when the
    container does not say); raises on files PyAV cannot open or without video."""
    with _open(src) as c:
        s = video_stream(c)
        frames = int(s.frames or 0)
        pts = [p.pts for p in c.demux(s) if p.pts is not None and p.size > 0]
        if not frames:
            frames = len(pts)
        fps = float(s.average_rate) if s.average_rate else None
        if s.duration is not None and s.time_base is not None:
            duration = float(s.duration * s.time_base)
        elif c.duration is not None:
            duration = c.duration / 1e6
        else:
            duration = (frames / fps) if fps else None
        return {
            "codec": s.codec_context.name,
            "width": s.codec_context.width,
            "height": s.codec_context.height,
            "fps": fps,
            "frames": frames,
            "duration_s": duration,
            "pix_fmt": s.codec_context.pix_fmt,
            "format": c.format.name,
        }


def frame_times(src: str | os.PathLike | bytes) -> np.ndarray:
    """Presentation times (seconds, sorted) of the first video stream's packets, without decoding."""
    with _open(src) as c:
        s = video_stream(c)
        tb = s.time_base
        pts = sorted(p.pts for p in c.demux(s) if p.pts is not None and p.size > 0)
        return np.asarray([float(p * tb) for p in pts], dtype=np.float64)


def iter_frames(src: str | os.PathLike | bytes) -> Iterator[tuple[float | None, np.ndarray]]:
    """(time in seconds or None, RGB uint8 [H,W,3]) for every decodable frame, in presentation order."""
    with _open(src) as c:
        s = video_stream(c)
        for fr in c.decode(s):
            yield (float(fr.time) if fr.time is not None else None), to_rgb(fr)


def decode_all(src: str | os.PathLike | bytes) -> tuple[np.ndarray, np.ndarray]:
    """(frames uint8 [T,H,W,3], times float64 [T]); missing times are filled from the frame rate."""
    times, frames = [], []
    for t, f in iter_frames(src):
        times.append(t)
        frames.append(f)
    if not frames:
        raise ValueError("no decodable video frames")
    if any(t is None for t in times):
        times = list(range(len(frames)))
    return np.stack(frames), np.asarray(times, dtype=np.float64)


def encode_mp4(frames: np.ndarray, fps: float, crf: int = 18) -> bytes:
    """uint8 [T,H,W,3] RGB -> mp4 bytes (H.264, yuv420p, no B-frames). Odd sizes lose their last row/column."""
    t, h, w = frames.shape[:3]
    h2, w2 = h - h % 2, w - w % 2
    if h2 < 2 or w2 < 2:
        raise ValueError(f"frame size {w}x{h} too small to encode")
    rate = Fraction(fps).limit_denominator(1001) if fps > 0 else Fraction(30)
    buf = io.BytesIO()
    with av.open(buf, "w", format="mp4") as c:
        name = encoder_name()
        s = c.add_stream(name, rate=rate)
        s.width, s.height, s.pix_fmt = w2, h2, "yuv420p"
        if name == "libx264":
            s.options = {"crf": str(crf), "preset": "veryfast", "bf": "0"}
        else:
            s.options = {"qscale": "3"}
        for i in range(t):
            fr = av.VideoFrame.from_ndarray(np.ascontiguousarray(frames[i, :h2, :w2]), format="rgb24")
            fr = fr.reformat(format="yuv420p", threads=1)  # see to_rgb
            for p in s.encode(fr):
                c.mux(p)
        for p in s.encode(None):
            c.mux(p)
    return buf.getvalue()
