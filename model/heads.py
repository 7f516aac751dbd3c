"""Prediction heads, the truncated soft-argmax, and the certainty rule (method.md §A.7–A.8)."""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

SOFT_ARGMAX_WINDOW = 20  # bins kept either side of the argmax
SOFT_ARGMAX_BETA = 0.5  # logits x 0.5 ("temperature 2")
DECODES = ("axis", "motion")  # how a tracker turns coordinate logits into points (decode_near, decode_clip)
MOTION_WINDOW = 12  # decode="motion": bins either side of the current estimate
MOTION_ITERS = 4  # decode="motion": mean-shift steps from the previous frame's point
MOTION_FINAL = SOFT_ARGMAX_WINDOW  # decode="motion": the last soft-argmax's bins either side of the mode found (0: none)


def make_head(width: int, out: int) -> nn.Sequential:
    """Linear(W,256), LN, GELU, Linear(256,256), LN, GELU, Linear(256,out): keys 0,1,3,4,6."""
    return nn.Sequential(
        nn.Linear(width, 256), nn.LayerNorm(256), nn.GELU(),
        nn.Linear(256, 256), nn.LayerNorm(256), nn.GELU(),
        nn.Linear(256, out),
    )


def soft_argmax(logits: torch.Tensor) -> torch.Tensor:
    """Truncated soft-argmax over the last axis: bin-centre coordinate (index + 0.5)."""
    n = logits.shape[-1]
    index = torch.arange(n, device=logits.device, dtype=logits.dtype)
    window = (index - logits.argmax(-1, keepdim=True)).abs() <= SOFT_ARGMAX_WINDOW
    probs = F.softmax(logits * SOFT_ARGMAX_BETA, dim=-1) * window
    probs = probs / probs.sum(-1, keepdim=True)
    return (probs * index).sum(-1) + 0.5


def decode_tracks(track_logits: torch.Tensor, bins_y: int) -> torch.Tensor:
    """[..., bins_y + bins_x] logits (y first) -> [..., 2] (y, x) positions."""
    return torch.stack([soft_argmax(track_logits[..., :bins_y]), soft_argmax(track_logits[..., bins_y:])], dim=-1)


def soft_argmax_near(logits: torch.Tensor, centre: torch.Tensor, radius: float = MOTION_WINDOW,
                     iters: int = MOTION_ITERS, final: float | None = None) -> torch.Tensor:
    """The mode nearest `centre` ([...], bin coordinates: index + 0.5) of logits [..., n]: `iters` mean-shift
    steps, each the truncated soft-argmax over the bins within `radius` of the current estimate, then the
    official truncated soft-argmax over the bins within `final` (default MOTION_FINAL, the official window) of
    that mode instead of the argmax. Where no mass lies in a window the estimate stays."""
    n = logits.shape[-1]
    index = torch.arange(n, device=logits.device, dtype=logits.dtype) + 0.5
    probs = F.softmax(logits * SOFT_ARGMAX_BETA, dim=-1)
    c = centre.to(logits.dtype)

    def mean_within(window: torch.Tensor, c: torch.Tensor) -> torch.Tensor:  # c where the window holds no mass
        p = probs * window
        mass = p.sum(-1)
        return torch.where(mass > 0, (p * index).sum(-1) / mass.clamp_min(1e-30), c)

    for _ in range(iters):
        c = mean_within((index - c[..., None]).abs() <= radius, c)
    final = MOTION_FINAL if final is None else final
    if final > 0:  # the window of `soft_argmax`, on the mode's bin instead of the argmax's
        c = mean_within((index - 0.5 - torch.floor(c)[..., None]).abs() <= final, c)
    return c


def decode_near(track_logits: torch.Tensor, prev_yx: torch.Tensor, bins_y: int) -> torch.Tensor:
    """decode="motion" for one frame: [..., By + Bx] logits and the previous points [..., 2] (y, x, bins) ->
    [..., 2] (y, x) bins, each axis's mode nearest the previous point. Official per-axis decoding
    (`decode_tracks`) takes each axis's argmax: on a broad distribution the argmax flips between distant bins of
    one axis and the point jumps along that axis alone (docs/results.md §6); seeking the mode from where the
    point was keeps it on its own mode unless the mass moves."""
    return torch.stack([soft_argmax_near(track_logits[..., :bins_y], prev_yx[..., 0]),
                        soft_argmax_near(track_logits[..., bins_y:], prev_yx[..., 1])], dim=-1)


def decode_clip(track_logits: torch.Tensor, official_yx: torch.Tensor, query_tyx: torch.Tensor,
                bins_y: int) -> torch.Tensor:
    """decode="motion" over a clip, frame by frame as an online session does it: logits [T, Q, By + Bx], the
    official decoding [T, Q, 2] and the queries [Q, 3] (t, y, x), all in bins -> [T, Q, 2] bins. Up to and at
    each query's frame the official decoding stands; after it each frame seeks from the previous frame's point,
    the query point itself at the query frame."""
    out = official_yx.clone()
    tq = query_tyx[:, 0].round().long()
    prev = query_tyx[:, 1:].to(out.dtype).clone()
    for t in range(1, out.shape[0]):
        active = tq < t
        if bool(active.any()):
            near = decode_near(track_logits[t], prev, bins_y)
            out[t] = torch.where(active[:, None], near, out[t])
            prev = torch.where(active[:, None], near, prev)
    return out


def _window(coord: torch.Tensor, probs: torch.Tensor, radius: int):
    """17-bin window of `probs` around `coord`, clamped inside [0, n) like JAX dynamic_slice."""
    n = probs.shape[-1]
    radius = int(round(radius))
    size = 2 * radius + 1
    start = torch.floor(coord - radius - 0.5).long().clamp(0, max(n - size, 0))
    idx = start[..., None] + torch.arange(size, device=probs.device)
    return probs.gather(-1, idx), idx.to(coord.dtype) + 0.5


def tracker_certainty(coord_yx: torch.Tensor, track_logits: torch.Tensor, radius: int = 8,
                      bins_y: int | None = None) -> torch.Tensor:
    """Probability mass within `radius` px of the prediction: [..., 2], [..., By+Bx] -> [..., 1]."""
    if bins_y is None:
        bins_y = track_logits.shape[-1] // 2
    coord_yx = coord_yx.float()
    logits = track_logits.float()
    py, cy = _window(coord_yx[..., 0], F.softmax(logits[..., :bins_y], -1), radius)
    px, cx = _window(coord_yx[..., 1], F.softmax(logits[..., bins_y:], -1), radius)
    dy = (cy - coord_yx[..., :1]).square()
    dx = (cx - coord_yx[..., 1:]).square()
    inside = (dy[..., :, None] + dx[..., None, :]) <= radius**2 + 1e-8
    return ((py[..., :, None] * px[..., None, :]) * inside).sum((-1, -2))[..., None]


def visibility(visible_logits: torch.Tensor, tracks: torch.Tensor | None = None,
               track_logits: torch.Tensor | None = None, use_certainty: bool = False,
               radius: int = 8, bin_size: tuple[float, float] = (1.0, 1.0),
               bins_y: int | None = None) -> torch.Tensor:
    """Visible decision: logit > 0, or sigmoid(logit) * certainty > 0.5 (bool, trailing axis dropped).

    `tracks` are model pixels; `bin_size` (model pixels per bin) and `bins_y` come from the model
    (`model.bin_size`, `model.num_bins[0]`): the certainty window is measured in bins."""
    if not use_certainty:
        return visible_logits[..., 0] > 0
    if tracks is None or track_logits is None:
        raise ValueError("use_certainty=True needs tracks and track_logits")
    c = tracker_certainty(tracks / tracks.new_tensor(bin_size), track_logits, radius, bins_y)
    return (torch.sigmoid(visible_logits.float()) * c)[..., 0] > 0.5
