"""How frames and points reach the model: the one place for resize, value range and point order.

Public convention (README "Coordinates"), used by everything a caller passes points to
(`model.Tracker`, `bootstap track`, the evaluation `Predictor` contract, the data records):

- frames: RGB uint8 [T, H, W, 3], any size;
- queries: (t, x, y): integer frame index, then x and y in raster pixels of those frames;
- tracks: (x, y) raster pixels of those frames.

Raster pixels (method.md §B): pixel i spans [i, i+1), so the top-left pixel's centre is
(0.5, 0.5) and a W x H frame spans [0, W] x [0, H].

Model convention (the official port, method.md §B): frames float32 [T, h, w, 3] in [-1, 1] at
the model size (h, w) = `model.image_size`; queries (t, y, x) and tracks (y, x) in model pixels.

Between the two: `resize_frames` (cv2 INTER_AREA when neither side grows, else INTER_LINEAR),
`to_model_range` (x / 127.5 - 1; `from_model_range` back), and raster scaling of coordinates, x_model = x * w / W and
y_model = y * h / H (no half-pixel terms, so frame corners map to frame corners), with the axis
order swapped. The tracker, the evaluation adapter and the training batches all call these.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import torch

Size = tuple[int, int]  # (height, width)


def resize_frames(video: np.ndarray, size: Size) -> np.ndarray:
    """uint8 [T, H, W, 3] -> [T, h, w, 3]: area filter when neither side grows, else bilinear.

    A video already at `size` is returned as is (the same object).
    """
    h, w = size
    if video.shape[1:3] == (h, w):
        return video
    shrink = h <= video.shape[1] and w <= video.shape[2]
    interp = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
    return np.stack([cv2.resize(np.ascontiguousarray(f), (w, h), interpolation=interp) for f in video])


def to_model_range(frames: np.ndarray, device: Any = None) -> torch.Tensor:
    """uint8 frames of any shape -> float32 tensor in [-1, 1] (x / 127.5 - 1), on `device`."""
    return torch.from_numpy(np.ascontiguousarray(frames)).to(device).float().div_(127.5).sub_(1.0)


def from_model_range(frames: torch.Tensor) -> np.ndarray:
    """Inverse of `to_model_range`: [-1, 1] -> uint8 numpy, rounded (exact on model-range uint8 frames)."""
    return ((frames.detach().float().clamp(-1, 1) + 1) * 127.5).round().byte().cpu().numpy()


def model_frames(video: np.ndarray, model_size: Size, device: Any = None) -> torch.Tensor:
    """RGB uint8 [T, H, W, 3] of any size -> float32 [T, h, w, 3] in [-1, 1] at the model size."""
    video = np.asarray(video)
    if video.ndim != 4 or video.shape[-1] != 3 or video.dtype != np.uint8:
        raise ValueError(f"frames must be RGB uint8 [T,H,W,3], got {video.dtype} {video.shape}")
    return to_model_range(resize_frames(video, model_size), device)


def scale_points(points_xy: np.ndarray, from_size: Size, to_size: Size) -> np.ndarray:
    """(x, y) raster points [..., 2] of a `from_size` frame -> the same points in a `to_size` frame."""
    p = np.asarray(points_xy, dtype=np.float64)
    (fh, fw), (th, tw) = from_size, to_size
    return np.stack([p[..., 0] * tw / fw, p[..., 1] * th / fh], -1)


def tracks_to_model(tracks_xy: np.ndarray, size: Size, model_size: Size) -> np.ndarray:
    """(x, y) pixels [..., 2] of a `size` frame -> float32 (y, x) model pixels [..., 2]."""
    return scale_points(tracks_xy, size, model_size)[..., ::-1].astype(np.float32)


def tracks_from_model(tracks_yx: np.ndarray, size: Size, model_size: Size) -> np.ndarray:
    """(y, x) model pixels [..., 2] -> float32 (x, y) pixels [..., 2] of a `size` frame."""
    return scale_points(np.asarray(tracks_yx)[..., ::-1], model_size, size).astype(np.float32)


def queries_to_model(queries_txy: np.ndarray, size: Size, model_size: Size) -> np.ndarray:
    """(t, x, y) queries [Q, 3] in pixels of a `size` frame -> float32 (t, y, x) model pixels."""
    q = np.asarray(queries_txy, dtype=np.float64).reshape(-1, 3)
    return np.concatenate([q[:, :1].astype(np.float32), tracks_to_model(q[:, 1:], size, model_size)], 1)


def queries_from_model(queries_tyx: np.ndarray, size: Size, model_size: Size) -> np.ndarray:
    """(t, y, x) model-pixel queries [Q, 3] -> float32 (t, x, y) pixels of a `size` frame."""
    q = np.asarray(queries_tyx, dtype=np.float64).reshape(-1, 3)
    return np.concatenate([q[:, :1].astype(np.float32), tracks_from_model(q[:, 1:], size, model_size)], 1)
