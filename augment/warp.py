"""Warp videos through affine maps with the exact geometry of `affine.warp_points`.

A point drawn at raster p in the input appears at warp_points(p, matrix) in the output. Two
implementations share that geometry: `warp_video` (numpy + cv2, per frame, for data-loader
workers) and `warp_video_torch` (F.grid_sample with align_corners=False, batched, any device).

Anti-aliasing: where a map shrinks the image along an input axis, the frame is first
area-resampled along that axis to an intermediate size (cv2 INTER_AREA, or torch's antialiased
bilinear), and the matrix is composed with that exact resize (x' = x * w'/W, no half-pixel
terms in raster coordinates), so geometry is unchanged. The intermediate scale is rounded up to
a quarter octave, leaving a residual shrink of at most 2**0.25 for the bilinear warp; the
rounding also lets the torch path group frames into a few resize calls.

cv2 indexes pixels by their centres (cv2 pixel j is raster j + 0.5); the matrix is conjugated by
that half-pixel shift before it reaches cv2.warpAffine.

Borders: a sample inside the image domain [0, W] x [0, H] but within half a pixel of its edge
replicates the edge pixel (no darkened rim on crops touching the frame edge); output pixels
whose centre maps outside the domain (zoom-out, rotation) are 0.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from .affine import Size, invert_affine, resize_matrix, scale_matrix, translate_matrix

STEPS_PER_OCTAVE = 4


def _axis_factor(f: float) -> float:
    """Shrink factor rounded up to the quarter-octave grid; 1.0 when not shrinking."""
    if f >= 1.0:
        return 1.0
    return min(1.0, 2.0 ** (math.ceil(math.log2(f) * STEPS_PER_OCTAVE - 1e-9) / STEPS_PER_OCTAVE))


def antialias_size(matrix: np.ndarray, in_size: Size) -> Size:
    """The intermediate (h', w') to area-resample the input to before warping by `matrix`.

    The zoom along input x is the length of the output image of a unit input-x step, ||A e_x||
    (likewise y). Returns in_size itself when the map does not shrink.
    """
    lin = np.asarray(matrix, dtype=np.float64)[:2, :2]
    fx = _axis_factor(float(np.hypot(lin[0, 0], lin[1, 0])))
    fy = _axis_factor(float(np.hypot(lin[0, 1], lin[1, 1])))
    h, w = in_size
    return max(1, round(h * fy)), max(1, round(w * fx))


def _is_plain_resize(matrix: np.ndarray, in_size: Size, out_size: Size) -> bool:
    return bool(np.allclose(matrix, resize_matrix(in_size, out_size), rtol=0, atol=1e-12))


def _frames_matrices(matrix: Any, num_frames: int) -> np.ndarray:
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape == (3, 3):
        return np.broadcast_to(m, (num_frames, 3, 3))
    if m.shape != (num_frames, 3, 3):
        raise ValueError(f"matrix must be (3, 3) or ({num_frames}, 3, 3), got {m.shape}")
    return m


def warp_frame(frame: np.ndarray, matrix: np.ndarray, out_size: Size, antialias: bool = True) -> np.ndarray:
    """One image [H, W, C] (uint8 or float32) through one matrix; zero outside the image."""
    in_size = frame.shape[:2]
    oh, ow = out_size
    m = np.asarray(matrix, dtype=np.float64)
    if antialias and _is_plain_resize(m, in_size, out_size):  # the teacher's full-frame resize
        if ow <= in_size[1] and oh <= in_size[0]:
            return cv2.resize(frame, (ow, oh), interpolation=cv2.INTER_AREA)
        if ow >= in_size[1] and oh >= in_size[0]:
            return cv2.resize(frame, (ow, oh), interpolation=cv2.INTER_LINEAR)
    if antialias:
        mid = antialias_size(m, in_size)
        if mid != tuple(in_size):
            frame = cv2.resize(frame, (mid[1], mid[0]), interpolation=cv2.INTER_AREA)
            m = m @ invert_affine(resize_matrix(in_size, mid))
    # raster -> cv2 pixel index: idx = p - 0.5; we hand cv2 the dst-index -> src-index map.
    inv = translate_matrix(-0.5, -0.5) @ invert_affine(m) @ translate_matrix(0.5, 0.5)
    out = cv2.warpAffine(
        frame,
        inv[:2],
        (ow, oh),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )
    outside = _outside_mask(m, frame.shape[:2], out_size)
    if outside is not None:
        out[outside] = 0
    return out


def _outside_mask(matrix: np.ndarray, in_size: Size, out_size: Size) -> np.ndarray | None:
    """[h, w] bool: output pixel centres whose source lies outside [0, W] x [0, H]; None if none do.

    Inside the image, samples near its edge replicate the edge pixel (as cv2.resize does) rather
    than fading to black; the zero padding starts exactly at the image boundary.
    """
    oh, ow = out_size
    inv = invert_affine(matrix)
    h, w = in_size
    corners = np.array([[0.5, 0.5], [ow - 0.5, 0.5], [0.5, oh - 0.5], [ow - 0.5, oh - 0.5]])
    src = corners @ inv[:2, :2].T + inv[:2, 2]
    if ((src >= 0) & (src <= [w, h])).all():  # affine: the corners bound every pixel centre
        return None
    xs = np.arange(ow) + 0.5
    ys = np.arange(oh) + 0.5
    sx = inv[0, 0] * xs[None, :] + inv[0, 1] * ys[:, None] + inv[0, 2]
    sy = inv[1, 0] * xs[None, :] + inv[1, 1] * ys[:, None] + inv[1, 2]
    return (sx < 0) | (sx > w) | (sy < 0) | (sy > h)


def warp_video(video: np.ndarray, matrix: Any, out_size: Size, antialias: bool = True) -> np.ndarray:
    """Warp [T, H, W, 3] (uint8, or float32) by one matrix (3, 3) or one per frame (T, 3, 3)."""
    video = np.asarray(video)
    if video.ndim != 4:
        raise ValueError(f"video must be [T, H, W, C], got shape {video.shape}")
    mats = _frames_matrices(matrix, len(video))
    out = np.empty((len(video), out_size[0], out_size[1], video.shape[-1]), dtype=video.dtype)
    for t in range(len(video)):
        out[t] = warp_frame(video[t], mats[t], out_size, antialias).reshape(out.shape[1:])
    return out


def _theta(matrix: np.ndarray, mid: Size, out_size: Size) -> np.ndarray:
    """affine_grid theta: normalised output coords -> normalised (intermediate) input coords."""
    oh, ow = out_size
    to_raster = translate_matrix(1.0, 1.0)
    out_from_norm = scale_matrix(ow / 2, oh / 2) @ to_raster
    in_to_norm = translate_matrix(-1.0, -1.0) @ scale_matrix(2.0 / mid[1], 2.0 / mid[0])
    return (in_to_norm @ invert_affine(matrix) @ out_from_norm)[:2]


def _torch_mid(matrix: np.ndarray, in_size: Size, out_size: Size) -> Size:
    # A plain shrinking resize goes straight to out_size; the warp after it is the identity.
    if _is_plain_resize(matrix, in_size, out_size) and out_size[0] <= in_size[0] and out_size[1] <= in_size[1]:
        return tuple(out_size)
    return antialias_size(matrix, in_size)


def warp_video_torch(video: Any, matrices: Any, out_size: Size, antialias: bool = True) -> Any:
    """Batched warp with F.grid_sample(align_corners=False); same geometry as warp_video.

    video: tensor [T, H, W, C] or [B, T, H, W, C], uint8 or floating, on any device.
    matrices: numpy or tensor broadcastable to video.shape[:-3] + (3, 3), e.g. (3, 3) for all,
    (T, 3, 3) per frame, (B, 1, 3, 3) per clip, (B, T, 3, 3) per clip and frame.
    Returns the same dtype and device; uint8 is rounded and clamped.
    """
    import torch
    import torch.nn.functional as F

    lead = tuple(video.shape[:-3])
    h_in, w_in, c = video.shape[-3:]
    if torch.is_tensor(matrices):
        matrices = matrices.detach().cpu().double().numpy()
    mats = np.broadcast_to(np.asarray(matrices, dtype=np.float64), lead + (3, 3)).reshape(-1, 3, 3)
    frames = video.reshape(-1, h_in, w_in, c).permute(0, 3, 1, 2)  # channels-last memory
    work_dtype = frames.dtype if frames.is_floating_point() else torch.float32
    # CPU has a fast uint8 antialiased resize (rounded to uint8, like cv2's INTER_AREA output);
    # elsewhere frames are resized in the working float dtype.
    resize_u8 = frames.dtype == torch.uint8 and frames.device.type == "cpu"
    n = len(mats)
    mids = [_torch_mid(m, (h_in, w_in), out_size) if antialias else (h_in, w_in) for m in mats]
    out = torch.empty((n, c, out_size[0], out_size[1]), dtype=work_dtype, device=video.device)
    for mid in sorted(set(mids)):
        idx = [i for i in range(n) if mids[i] == mid]
        src = frames if len(idx) == n else frames[idx]
        if mid != (h_in, w_in):
            src = src if resize_u8 else src.to(work_dtype)
            src = F.interpolate(src, size=mid, mode="bilinear", align_corners=False, antialias=True)
        src = src.to(work_dtype)
        theta = np.stack([_theta(mats[i] @ invert_affine(resize_matrix((h_in, w_in), mid)), mid, out_size) for i in idx])
        grid = F.affine_grid(
            torch.as_tensor(theta, dtype=work_dtype, device=video.device),
            [len(idx), c, out_size[0], out_size[1]],
            align_corners=False,
        )
        res = F.grid_sample(src, grid, mode="bilinear", padding_mode="border", align_corners=False)
        outside = (grid.abs() > 1).any(-1)  # normalised +-1 are the image edges
        if outside.any():
            res = res.masked_fill(outside[:, None], 0)
        if len(idx) == n:
            out = res
        else:
            out[idx] = res
    out = out.permute(0, 2, 3, 1).reshape(lead + (out_size[0], out_size[1], c))
    if not video.is_floating_point():
        out = out.round_().clamp_(0, 255).to(video.dtype)
    return out
