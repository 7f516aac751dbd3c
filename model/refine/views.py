"""The frames the refinement matches on: the clean clip at `RefineConfig.size` on the long side (never above
the source), gray, smoothed a little (`RefineConfig.smooth`), and batches of clips of different sizes padded to
one."""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F


def refine_size(src_hw: tuple[int, int], size: int) -> tuple[int, int]:
    """(h, w) of the frames the refinement runs on: `size` on the long side, never above the source."""
    h, w = int(src_hw[0]), int(src_hw[1])
    s = min(1.0, size / max(h, w))
    return max(1, round(h * s)), max(1, round(w * s))


def refine_view(frames: np.ndarray, size: int) -> np.ndarray:
    """The clean frames the refinement sees: uint8 RGB [T, H, W, 3] -> uint8 gray [T, h, w] at `size` on the
    long side (never above the source): gray first (OpenCV's RGB2GRAY, the weights of `to_gray`), then the
    model's resize rule (`model.frames.resize_frames`: area when shrinking), a third of the pixels to resize."""
    import cv2

    h, w = refine_size(frames.shape[1:3], size)
    interp = cv2.INTER_AREA if h <= frames.shape[1] and w <= frames.shape[2] else cv2.INTER_LINEAR
    out = np.empty((len(frames), h, w), np.uint8)
    for i, f in enumerate(frames):
        g = cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_RGB2GRAY)
        out[i] = g if (h, w) == g.shape else cv2.resize(g, (w, h), interpolation=interp)
    return out


def pad_views(views: list[np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
    """Clips of different sizes in one batch: uint8 [B, T, H, W] and each clip's (h, w) [B, 2]. The padding
    repeats the edge pixels, which is what the matcher's samples past a frame's edge read anyway (a padded
    clip refines exactly as it does alone)."""
    h = max(v.shape[1] for v in views)
    w = max(v.shape[2] for v in views)
    out = np.stack([np.pad(v, ((0, 0), (0, h - v.shape[1]), (0, w - v.shape[2])), mode="edge") for v in views])
    return torch.from_numpy(out), torch.tensor([v.shape[1:3] for v in views], dtype=torch.int64)


def to_gray(frames) -> torch.Tensor:
    """uint8 / float RGB [..., H, W, 3] (numpy or torch) -> float32 gray [..., H, W] in grey levels 0-255."""
    x = torch.as_tensor(np.asarray(frames) if not isinstance(frames, torch.Tensor) else frames)
    if x.dtype != torch.uint8 and x.shape[-1] == 3 and x.float().min() < 0:  # model range [-1, 1]
        x = (x.float() + 1.0) * 127.5
    x = x.float()
    if x.shape[-1] == 3:
        x = x[..., 0] * 0.299 + x[..., 1] * 0.587 + x[..., 2] * 0.114
    return x


def smooth(gray: torch.Tensor, sigma: float) -> torch.Tensor:
    """float gray frames [..., H, W] blurred by a Gaussian of `sigma` px (separable, 3 sigma each side, edge pixels
    repeated, so a clip padded by `pad_views` smooths as it does alone); sigma 0: unchanged. Sensor noise is
    independent from pixel to pixel and the scene is not: a little smoothing lifts the match of the true patch under
    noise far more than it flattens the texture (docs/results.md §5.10)."""
    g = gray.float()
    if sigma <= 0:
        return g
    r = max(1, math.ceil(3 * sigma))
    x = torch.arange(-r, r + 1, dtype=torch.float64)
    k = torch.exp(-x * x / (2 * sigma * sigma))
    k = (k / k.sum()).tolist()
    h, w = g.shape[-2:]
    pad = F.pad(g.reshape(-1, 1, h, w), (r, r, r, r), mode="replicate")[:, 0]  # [N, H + 2r, W + 2r]
    # the kernel is symmetric: shifted slices, summed in pairs (a small convolution is slower on the CPU)
    rows = pad[..., r:r + w] * k[r]
    for i in range(r):
        rows.add_(pad[..., i:i + w] + pad[..., 2 * r - i:2 * r - i + w], alpha=k[i])
    out = rows[:, r:r + h] * k[r]
    for i in range(r):
        out.add_(rows[:, i:i + h] + rows[:, 2 * r - i:2 * r - i + h], alpha=k[i])
    return out.reshape(g.shape)
