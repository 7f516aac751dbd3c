"""The ZNCC of a template over its overlap with the frame: the refinement's score for a match that lies past the
frame's edge (`RefineConfig.min_overlap`), so a chain can follow its point out of the frame (model/refine/zncc.py)."""

from __future__ import annotations

import torch
import torch.nn.functional as F


def masked_zncc(region: torch.Tensor, ox: torch.Tensor, oy: torch.Tensor, tmpl: torch.Tensor, tmask: torch.Tensor,
                 min_overlap: float) -> torch.Tensor:
    """ZNCC of templates tmpl [N, p*p] at every position of regions [N, S, S] over the pixels both inside their
    frames -> [N, (S - p + 1)²]; -2 where the overlap is below min_overlap of the template. The region's pixels
    inside are columns ox [N, S] x rows oy [N, S] (0/1), the template's tmask [N, p*p], a rectangle too (a frame's
    real area is one). Of the six sums per position only the cross term is a correlation (one grouped
    convolution); the masks being rectangles, the other five are products of small matrices."""
    n, s, _ = region.shape
    p = int(round(tmpl.shape[-1] ** 0.5))
    d = s - p + 1
    ox, oy = ox.float(), oy.float()
    inside = oy[:, :, None] * ox[:, None, :]
    fr = (region - (region * inside).sum((-1, -2), keepdim=True) / inside.sum((-1, -2), keepdim=True).clamp_min(1))
    fr = fr * inside  # centred on the inside pixels' mean: the float32 sums stay exact
    m2 = tmask.reshape(n, p, p)
    my, mx = m2.amax(-1), m2.amax(-2)  # the template's rows and columns inside
    t = tmpl.reshape(n, p, p) * m2
    # [N, p, D]: inside at k + u; contiguous, since a product with unfold's overlapping view copies each element's
    # matrix apart (about 4x slower, session 14)
    gx, gy = ox.unfold(1, p, 1).transpose(1, 2).contiguous(), oy.unfold(1, p, 1).transpose(1, 2).contiguous()
    cnt = (my[:, :, None] * gy).sum(1)[:, :, None] * (mx[:, :, None] * gx).sum(1)[:, None, :]  # [N, D(y), D(x)]
    st = gy.transpose(1, 2) @ t @ gx
    stt = gy.transpose(1, 2) @ (t * tmpl.reshape(n, p, p)) @ gx
    k = torch.arange(p, device=region.device)
    e = ((torch.arange(s, device=region.device)[None, :, None] - torch.arange(d, device=region.device)[None, None, :])
         == k[:, None, None]).float()  # [p, S, D]: row i of the region is template row k at position v
    by, bx = torch.einsum("nk,kiv->niv", my, e), torch.einsum("nk,kiv->niv", mx, e)  # [N, S, D]
    si = by.transpose(1, 2) @ fr @ bx
    sii = by.transpose(1, 2) @ (fr * fr) @ bx
    sti = F.conv2d(fr[None], t[:, None], groups=n)[0]
    c = cnt.clamp_min(1)
    cov = sti - st * si / c
    vt = (stt - st * st / c).clamp_min(0)
    vi = (sii - si * si / c).clamp_min(0)
    score = (cov / (vt.sqrt().clamp_min(1e-3) * vi.sqrt().clamp_min(1e-3 * p))).reshape(n, -1)
    return torch.where(cnt.reshape(n, -1) >= min_overlap * p * p - 0.5, score.clamp(-1, 1), torch.full_like(score, -2.0))
