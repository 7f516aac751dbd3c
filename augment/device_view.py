"""The student view rendered in torch on the training device (`augment.device=cuda`).

The data side samples the view's parameters as usual (`ViewPipeline.sample`) and cuts out the
part of the source clip the view reads (`view_crop`: the box the view's corners map back to,
plus the resampling footprint), so only that crop and the parameters travel to the device.
There `render_views` warps the crops (`warp_video_torch`, the geometry of `warp_video`) and
JPEG-codes them (`jpeg_torch`: nvjpeg on CUDA, libjpeg through torchvision on the CPU).

    params = pipeline.sample(rng, video.shape[1:3], len(video))
    crop, mats = view_crop(video, params)              # uint8 [T, h, w, 3], crop raster -> view
    view = render_views([torch.from_numpy(crop)], [mats], [params.jpeg_quality], (256, 256), device="cuda")

The labels are untouched: `params.matrices_from(...)` still maps the source (or teacher) frame
into the view; the crop only changes what the warp reads. Corruptions other than JPEG are not
rendered here (`AugmentConfig.validate` refuses them with `device=cuda`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .affine import invert_affine, translate_matrix
from .jpeg import jpeg_torch
from .pipeline import ViewParams
from .warp import antialias_size, warp_video_torch

log = logging.getLogger(__name__)
_warned: set[str] = set()


def crop_box(params: ViewParams) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) integer source pixels that every frame's view samples, clipped to the frame.

    The view's output domain [0, w] x [0, h] maps back to a quadrilateral in the source; its
    bounding box over all frames is widened by the resampling footprint: the bilinear warp's
    pixel plus the antialiasing filter's support, both in intermediate pixels of the strongest
    shrink (1/f source pixels each), and one pixel of rounding.
    """
    (H, W), (oh, ow) = params.in_size, params.out_size
    corners = np.array([[0, 0, 1], [ow, 0, 1], [0, oh, 1], [ow, oh, 1]], dtype=np.float64)
    lo, hi = np.array([np.inf, np.inf]), np.array([-np.inf, -np.inf])
    shrink = 1.0
    for m in params.matrices:
        src = corners @ invert_affine(m).T
        lo, hi = np.minimum(lo, src[:, :2].min(0)), np.maximum(hi, src[:, :2].max(0))
        mid = antialias_size(m, (H, W)) if params.antialias else (H, W)
        shrink = min(shrink, mid[0] / H, mid[1] / W)
    pad = 3.0 / shrink + 1.0
    x0, y0 = max(0, math.floor(lo[0] - pad)), max(0, math.floor(lo[1] - pad))
    x1, y1 = min(W, math.ceil(hi[0] + pad)), min(H, math.ceil(hi[1] + pad))
    if x1 <= x0 or y1 <= y0:  # the view lies wholly outside the frame: keep one pixel, the mask zeroes it
        x0, y0 = min(max(x0, 0), W - 1), min(max(y0, 0), H - 1)
        x1, y1 = x0 + 1, y0 + 1
    return x0, y0, x1, y1


def view_crop(video: np.ndarray, params: ViewParams) -> tuple[np.ndarray, np.ndarray]:
    """(crop uint8 [T, y1-y0, x1-x0, 3], matrices (T, 3, 3) crop raster -> view raster).

    Where the view reaches past the frame the crop stops at the frame's edge, so the zero
    padding of the warp starts where it does on the whole frame.
    """
    x0, y0, x1, y1 = crop_box(params)
    crop = np.ascontiguousarray(video[:, y0:y1, x0:x1])
    return crop, params.matrices @ translate_matrix(x0, y0)


def forget_warnings() -> None:
    """A new run says these again, also in a long-lived process (a Hydra sweep runs its jobs in one)."""
    _warned.clear()


def _warn_once(msg: str) -> None:
    if msg not in _warned:
        _warned.add(msg)
        log.warning(msg)


def render_device(name: str) -> Any:
    """torch.device for `augment.device`; cuda without CUDA falls back to the CPU with one warning."""
    import torch

    if name == "cuda" and not torch.cuda.is_available():
        _warn_once("augment.device=cuda: no CUDA device; student views are rendered in torch on the CPU")
        return torch.device("cpu")
    return torch.device(name)


def _jpeg(frames: Any, quality: Sequence[int]) -> Any:
    """jpeg_torch on the frames' device; a device whose codec fails falls back to the CPU codec."""
    if frames.device.type == "cpu":
        return jpeg_torch(frames, quality)
    try:
        return jpeg_torch(frames, quality)
    except RuntimeError as e:  # torchvision without nvjpeg, or an unsupported device
        _warn_once(f"JPEG on {frames.device} failed ({str(e).splitlines()[0]}); using the CPU codec")
        return jpeg_torch(frames.cpu(), quality).to(frames.device)


def render_views(crops: Sequence[Any], matrices: Sequence[Any], qualities: Sequence[Any], out_size: tuple[int, int],
                 antialias: bool = True, device: Any = None) -> Any:
    """Student views uint8 [B, T, h, w, 3] on `device` (default: the crops' device).

    crops: uint8 tensors [T, h_i, w_i, 3] (sizes may differ); matrices: (T, 3, 3) crop raster ->
    view raster; qualities: int [T] per clip, or None (or negative values) for no JPEG.
    """
    import torch

    out = []
    for crop, mats, q in zip(crops, matrices, qualities):
        x = crop.to(device, non_blocking=True) if device is not None else crop
        view = warp_video_torch(x, mats, out_size, antialias=antialias)
        q = None if q is None else np.asarray(torch.as_tensor(q).cpu(), dtype=np.int64)
        if q is not None and (q > 0).all():
            view = _jpeg(view, q.tolist())
        out.append(view)
    return torch.stack(out)
