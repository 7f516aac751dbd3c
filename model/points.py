"""Query points in input pixels, (t, x, y): the checks every tracker runs and the grid of points it tracks."""

from __future__ import annotations

import numpy as np


def check_queries(points_txy, first_frame: int = 0) -> np.ndarray:
    """float32 [Q, 3] (t, x, y), or ValueError: finite, integer frame indices >= first_frame."""
    q = np.asarray(points_txy, np.float32).reshape(-1, 3)
    if not np.all(np.isfinite(q)):
        raise ValueError("queries contain non-finite values")
    if np.any(q[:, 0] != np.round(q[:, 0])) or np.any(q[:, 0] < 0):
        raise ValueError("query times must be non-negative integers (frame indices)")
    if np.any(q[:, 0] < first_frame):
        raise ValueError(f"query time {int(q[:, 0].min())} is before the next frame ({first_frame}): "
                         "frames already tracked are not replayed")
    return q


def grid_points(size: tuple[int, int], n: int, t: float = 0.0, margin: float = 0.0) -> np.ndarray:
    """n x n grid of (t, x, y) points over an image of `size` (height, width), pixel-centred cells."""
    h, w = size
    ys = margin + (np.arange(n) + 0.5) * (h - 2 * margin) / n
    xs = margin + (np.arange(n) + 0.5) * (w - 2 * margin) / n
    yy, xx = np.meshgrid(ys, xs, indexing="ij")
    return np.stack([np.full(n * n, t), xx.ravel(), yy.ravel()], -1).astype(np.float32)
