"""The TAPNext tracking loss, per layer, with the masking the official torch port gets wrong.

Per prediction set (method.md §D.1), in bin units (one bin = one pixel at 256x256):

    L = w_ce * [CE(l_y, bin(y*)) + CE(l_x, bin(x*))]      masked mean over coord_mask
      + w_huber * Huber_delta(||(y, x) - clip(target)||)   masked mean over coord_mask
      + w_vis * BCE(vis_logit, v*)                         masked mean over vis_mask

Fixes against `tapnet/tapnext/torch_losses.py` (§D.4): CE is reduced per element *after*
masking (the official reduces first, so its mask does nothing), the visibility BCE is
masked, nothing is mutated in place, no print; pre-query frames are handled by the masks
the caller builds (`supervised_targets`). Sets (13 for B: every block plus the final) are
summed or averaged by `layer_reduction`.
"""

from __future__ import annotations

import dataclasses

import torch
from torch.nn import functional as F


@dataclasses.dataclass
class LossWeights:
    coord_ce: float = 1.0
    huber: float = 0.1
    huber_delta: float = 1.0
    visibility: float = 1.0
    per_layer: bool = True
    layer_reduction: str = "sum"  # "sum" or "mean" over prediction sets

    def __post_init__(self) -> None:
        if self.layer_reduction not in ("sum", "mean"):
            raise ValueError(f"loss.layer_reduction must be 'sum' or 'mean', got {self.layer_reduction!r}")
        for name in ("coord_ce", "huber", "visibility"):
            if getattr(self, name) < 0:
                raise ValueError(f"loss.{name} must be >= 0, got {getattr(self, name)}")
        if self.huber_delta <= 0:
            raise ValueError(f"loss.huber_delta must be > 0, got {self.huber_delta}")


@dataclasses.dataclass
class Targets:
    """Per-frame targets in model pixels, time-major like the model outputs."""

    yx: torch.Tensor  # float [B, T, Q, 2] (y, x) model pixels
    visible: torch.Tensor  # bool/float [B, T, Q]
    coord_mask: torch.Tensor  # float [B, T, Q]: where the position is supervised
    vis_mask: torch.Tensor  # float [B, T, Q]: where the visibility is supervised


def supervised_targets(query_points: torch.Tensor, tracks_yx: torch.Tensor, visible: torch.Tensor,
                       weight: torch.Tensor | None = None, supervise_query_frame: bool = True) -> Targets:
    """Targets for ground truth (method.md §D.1): before the query frame no coordinate loss and
    a visibility target of 0; positions only where visible. weight [B, Q] zeroes bad tracks."""
    t = tracks_yx.shape[1]
    frames = torch.arange(t, device=tracks_yx.device)[None, :, None]
    tq = query_points[..., 0].round().long()[:, None, :]
    after = frames >= tq if supervise_query_frame else frames > tq
    vis = visible.bool() & (frames >= tq)
    w = torch.ones_like(query_points[..., 0]) if weight is None else weight
    coord_mask = (vis & after).float() * w[:, None, :]
    vis_mask = torch.ones_like(coord_mask) * w[:, None, :]
    return Targets(tracks_yx, vis.float(), coord_mask, vis_mask)


def _masked_mean(x: torch.Tensor, mask: torch.Tensor, denominator: torch.Tensor | None = None) -> torch.Tensor:
    """Mean of x where mask > 0; masked-out entries never propagate (NaN * 0 would). `denominator`
    replaces the mask's own sum (a window of a clip normalised by the whole clip's, `train.windows`)."""
    den = mask.sum().clamp_min(1.0) if denominator is None else denominator
    return torch.where(mask > 0, x * mask, 0.0).sum() / den


def huber(d: torch.Tensor, delta: float) -> torch.Tensor:
    return torch.where(d < delta, 0.5 * d.square(), delta * (d - 0.5 * delta))


def set_loss(tracks: torch.Tensor, track_logits: torch.Tensor, visible_logits: torch.Tensor, tgt: Targets,
             num_bins: tuple[int, int], bin_size: tuple[float, float], w: LossWeights,
             denominators: tuple[torch.Tensor, torch.Tensor] | None = None) -> dict[str, torch.Tensor]:
    """The three terms for one prediction set (unweighted, plus the weighted total).
    denominators: (coord, vis) mask sums to divide by instead of tgt's own (None: tgt's)."""
    coord_den, vis_den = denominators if denominators is not None else (None, None)
    by, bx = num_bins
    scale = tracks.new_tensor(bin_size)
    finite = torch.isfinite(tgt.yx).all(-1)
    if not bool(finite.all()):  # a non-finite target is never supervised (and never indexes a class)
        tgt = Targets(torch.nan_to_num(tgt.yx), tgt.visible, tgt.coord_mask * finite, tgt.vis_mask)
    target_bins = tgt.yx.float() / scale  # bin units
    hi = target_bins.new_tensor([by - 1, bx - 1])
    labels = torch.round(torch.minimum(torch.clamp(target_bins - 0.5, min=0.0), hi)).long()
    logits = track_logits.float()
    if by == bx:  # one call on a view: no slice copies, and no zero-filled slice gradients in the backward
        per_axis = F.cross_entropy(logits.reshape(-1, by), labels.flatten(), reduction="none").view(-1, 2)
        ce = per_axis[:, 0] + per_axis[:, 1]
    else:
        ce = F.cross_entropy(logits[..., :by].flatten(0, -2), labels[..., 0].flatten(), reduction="none") + \
            F.cross_entropy(logits[..., by:].flatten(0, -2), labels[..., 1].flatten(), reduction="none")
    ce = _masked_mean(ce.view_as(tgt.coord_mask), tgt.coord_mask, coord_den)
    pred_bins = tracks.float() / scale
    clipped = torch.minimum(torch.clamp(target_bins, min=0.0), hi)
    dist = torch.sqrt((pred_bins - clipped).square().sum(-1) + 1e-12)
    hub = _masked_mean(huber(dist, w.huber_delta), tgt.coord_mask, coord_den)
    bce = F.binary_cross_entropy_with_logits(visible_logits[..., 0].float(), tgt.visible.float(), reduction="none")
    bce = _masked_mean(bce, tgt.vis_mask, vis_den)
    total = w.coord_ce * ce + w.huber * hub + w.visibility * bce
    return {"total": total, "ce": ce, "huber": hub, "vis_bce": bce}


def tracking_loss(outputs, tgt: Targets, num_bins: tuple[int, int], bin_size: tuple[float, float],
                  w: LossWeights, denominators: tuple[torch.Tensor, torch.Tensor] | None = None) -> dict[str, torch.Tensor]:
    """outputs = (tracks, track_logits, visible_logits, state[, intermediates]) of TAPNext.forward.

    Returns 'loss' (the reduction over sets) and the final set's terms for logging. denominators:
    see `set_loss`."""
    final = set_loss(outputs[0], outputs[1], outputs[2], tgt, num_bins, bin_size, w, denominators)
    sets = [final]
    if w.per_layer and len(outputs) > 4:
        sets += [set_loss(*o, tgt, num_bins, bin_size, w, denominators) for o in outputs[4]]
    loss = torch.stack([s["total"] for s in sets]).sum()
    if w.layer_reduction == "mean":
        loss = loss / len(sets)
    return {"loss": loss, "ce": final["ce"].detach(), "huber": final["huber"].detach(),
            "vis_bce": final["vis_bce"].detach(), "num_sets": torch.tensor(float(len(sets)))}
