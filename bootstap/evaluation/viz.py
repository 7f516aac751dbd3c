"""Drawing tracks: overlay videos (coloured trails, hollow markers when occluded), contact sheets."""

from __future__ import annotations

import colorsys
from pathlib import Path

import cv2
import numpy as np


def track_colours(n: int) -> np.ndarray:
    """n distinct RGB colours (uint8 [n, 3]), golden-ratio hue walk."""
    hues = (np.arange(n) * 0.618033988749895) % 1.0
    return np.array([[int(255 * c) for c in colorsys.hsv_to_rgb(h, 0.85, 1.0)] for h in hues], np.uint8).reshape(n, 3)


def draw_tracks(frames: np.ndarray, tracks: np.ndarray, visible: np.ndarray, trail: int = 12,
                radius: int | None = None, query_times: np.ndarray | None = None) -> np.ndarray:
    """frames uint8 [T,H,W,3]; tracks [Q,T,2] (x, y) raster px; visible bool [Q,T].

    Visible points are filled discs with a fading trail; occluded points are hollow rings.
    Points before their query time are not drawn.
    """
    out = frames.copy()
    t_len, h, w = frames.shape[:3]
    q = tracks.shape[0]
    radius = radius or max(2, round(min(h, w) / 120))
    colours = track_colours(q)
    shift = 4  # sub-pixel drawing: cv2 fixed point with 4 fractional bits
    scale = 1 << shift
    starts = np.zeros(q, int) if query_times is None else np.asarray(query_times, int)
    for t in range(t_len):
        img = out[t]
        for i in range(q):
            if t < starts[i]:
                continue
            col = tuple(int(c) for c in colours[i])
            lo = max(starts[i], t - trail)
            for s in range(lo, t):
                if visible[i, s] and visible[i, s + 1]:
                    p0 = tuple(np.round((tracks[i, s] - 0.5) * scale).astype(int))
                    p1 = tuple(np.round((tracks[i, s + 1] - 0.5) * scale).astype(int))
                    cv2.line(img, p0, p1, col, 1, cv2.LINE_AA, shift)
            c = tuple(np.round((tracks[i, t] - 0.5) * scale).astype(int))
            if not np.all(np.isfinite(tracks[i, t])):
                continue
            if visible[i, t]:
                cv2.circle(img, c, radius * scale, col, -1, cv2.LINE_AA, shift)
            else:
                cv2.circle(img, c, radius * scale, col, 1, cv2.LINE_AA, shift)
    return out


def contact_sheet(frames: np.ndarray, n: int = 6, cols: int = 3, width: int = 360) -> np.ndarray:
    """n evenly spaced frames tiled in a grid, each resized to `width` px wide, frame index labelled."""
    t = len(frames)
    idx = np.unique(np.linspace(0, t - 1, min(n, t)).round().astype(int))
    h = round(frames.shape[1] * width / frames.shape[2])
    tiles = []
    for i in idx:
        tile = cv2.resize(frames[i], (width, h), interpolation=cv2.INTER_AREA)
        cv2.putText(tile, f"t={i}", (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
    rows = -(-len(tiles) // cols)
    tiles += [np.zeros_like(tiles[0])] * (rows * cols - len(tiles))
    return np.concatenate([np.concatenate(tiles[r * cols:(r + 1) * cols], 1) for r in range(rows)], 0)


def write_video(path: str | Path, frames: np.ndarray, fps: float = 20.0) -> Path:
    """Write RGB uint8 frames as H.264 mp4 (even sizes are padded)."""
    import av
    from fractions import Fraction

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    t, h, w = frames.shape[:3]
    ph, pw = h + h % 2, w + w % 2
    if (ph, pw) != (h, w):
        frames = np.pad(frames, ((0, 0), (0, ph - h), (0, pw - w), (0, 0)))
    tmp = path.with_name(f".{path.name}.tmp.mp4")
    with av.open(str(tmp), "w") as container:
        stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1000))
        stream.width, stream.height, stream.pix_fmt = pw, ph, "yuv420p"
        stream.options = {"crf": "20", "preset": "veryfast"}
        for f in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(f), format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    tmp.replace(path)
    return path


def write_png(path: str | Path, image: np.ndarray) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        raise OSError(f"{path}: could not write PNG")
    return path
