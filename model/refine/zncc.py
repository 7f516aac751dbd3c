"""Full-resolution refinement of a network's tracks by template matching (ZNCC), batched.

The network sees frames at its own size (64² for the bundled model). The refinement looks at the frames
the network cannot: the clean frames at `RefineConfig.size` on the long side. For each query it takes the
patch around the query point in the query frame (the template) and, frame by frame away from the query
frame, matches it by zero-mean normalized cross-correlation (ZNCC: blind to gain and offset, so to
exposure drift) in a window around two centres:

- the network's point, and
- the last refined point moved by the network's own frame-to-frame step (so the chain follows the
  network's motion but not its error).

The best integer peak is placed to sub-pixel accuracy by a parabola through its neighbours, then by a few
Gauss-Newton steps of a brightness-normalized Lucas-Kanade fit of the template (translation). Where the
best score is below `min_score` the network's point is kept. The template is the query's, never renewed: a
chain that renews its template from its own matches drifts with them (a recent template, renewed from strong
matches and matched beside the query's, was tried and labelled worse on the audit: docs/results.md §5).

Conventions: (x, y) raster pixels of the given frames (pixel i spans [i, i + 1)), queries (t, x, y); the
same for offline clips (`refine_tracks`) and live streams (`ZnccChain`, one frame at a time). The
trainer (pseudo-labels), `model.Tracker` and the evaluation adapter all call this module.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from model.refine.config import RefineConfig
from model.refine.views import to_gray


def _sample(frames: torch.Tensor, pts: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of frames [B, H, W] at pts [B, Q, 2] + offsets [K, 2] (x, y) -> [B, Q, K] (edge pixels
    repeat past the border). The reference for `_bilinear`."""
    b, h, w = frames.shape
    xy = pts[:, :, None, :] + offsets[None, None]  # [B, Q, K, 2] raster
    grid = torch.stack([2 * xy[..., 0] / w - 1, 2 * xy[..., 1] / h - 1], -1)
    return F.grid_sample(frames[:, None], grid, mode="bilinear", padding_mode="border", align_corners=False)[:, 0]


class _Padded:
    """Frames [B, H, W] with their edge pixels repeated `pad` px outwards (what `_sample` reads past a border),
    read by flat index: a window is one add and one gather per sample."""

    def __init__(self, frames: torch.Tensor, pad: int):
        b, self.h, self.w = frames.shape
        self.pad, self.hp, self.wp = pad, self.h + 2 * pad, self.w + 2 * pad
        self.flat = F.pad(frames[:, None], (pad, pad, pad, pad), mode="replicate").reshape(-1)

    def offsets(self, off: torch.Tensor) -> torch.Tensor:
        """Integer (x, y) offsets [K, 2] -> flat offsets [K]."""
        return (off[:, 1] * self.wp + off[:, 0]).long()

    def base(self, bi: torch.Tensor, ix: torch.Tensor, iy: torch.Tensor, reach: int) -> torch.Tensor:
        """Flat index of pixel (ix, iy) [N] of clip bi; kept so that `reach` px around it stay in the array
        (a centre further out than the padding reads the padding's edge: such positions are never candidates)."""
        lim = self.pad - reach
        ix, iy = ix.clamp(-lim, self.w - 1 + lim), iy.clamp(-lim, self.h - 1 + lim)
        return bi * (self.hp * self.wp) + (iy + self.pad) * self.wp + (ix + self.pad)

    def read(self, base: torch.Tensor, offs: torch.Tensor) -> torch.Tensor:
        idx = base.int()[:, None] + offs.int()[None]  # int32: index_select's fastest path (a frame is < 2^31 px)
        return self.flat.index_select(0, idx.reshape(-1)).reshape(idx.shape)


def _pixels(frames: _Padded, bi: torch.Tensor, centres: torch.Tensor, off: torch.Tensor, reach: int) -> torch.Tensor:
    """The pixels around centres [N, 2] on pixel centres (i + 0.5) at integer offsets off [K, 2] (at most `reach`
    px), of clip bi [N] -> [N, K]."""
    base = frames.base(bi, centres[:, 0].floor().long(), centres[:, 1].floor().long(), reach)
    return frames.read(base, frames.offsets(off))


def _bilinear(frames: _Padded, bi: torch.Tensor, pts: torch.Tensor, off: torch.Tensor, reach: int) -> torch.Tensor:
    """Bilinear samples at pts [N, 2] + integer offsets off [K, 2] (x, y raster) of clip bi [N] -> [N, K], as
    `_sample` reads them. Every sample of a point shares its fractional part, so four gathers suffice."""
    x, y = pts[:, 0] - 0.5, pts[:, 1] - 0.5
    x0, y0 = x.floor(), y.floor()
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    base = frames.base(bi, x0.long(), y0.long(), reach + 1)
    offs = frames.offsets(off)
    a, b = frames.read(base, offs), frames.read(base + 1, offs)
    c, d = frames.read(base + frames.wp, offs), frames.read(base + frames.wp + 1, offs)
    return (a + (b - a) * fx) * (1 - fy) + (c + (d - c) * fx) * fy


def _grid(n: int, device) -> torch.Tensor:
    """Integer offsets [n*n, 2] (x, y) of an n x n square centred on 0, row-major (y outer)."""
    r = torch.arange(n, device=device, dtype=torch.float32) - (n - 1) / 2
    gy, gx = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([gx.flatten(), gy.flatten()], -1)


def _normalize(p: torch.Tensor, eps: float = 1e-3) -> tuple[torch.Tensor, torch.Tensor]:
    """Zero-mean, unit-norm patches [..., K] and their norm before normalizing (texture; 0 = flat)."""
    z = p - p.mean(-1, keepdim=True)
    n = z.norm(dim=-1, keepdim=True)
    return z / n.clamp_min(eps), n[..., 0]


def _box_sums(x: torch.Tensor, p: int) -> torch.Tensor:
    """Sums of every p x p window of x [N, S, S] -> [N, S - p + 1, S - p + 1] (integral image)."""
    c = F.pad(x.cumsum(-1).cumsum(-2), (1, 0, 1, 0))
    return c[:, p:, p:] - c[:, :-p, p:] - c[:, p:, :-p] + c[:, :-p, :-p]


class ZnccChain:
    """The refinement as a state machine over frames: `start` sets templates, `step` refines one frame.

    Points are [B, Q, 2] (x, y) pixels of the frames [B, H, W]; `active` / `mask` [B, Q] choose the points a
    call touches (only those are computed; the others keep their state). Used forwards and, from the query
    frame back, backwards."""

    STATE = ("template", "last", "prev_net")

    def __init__(self, cfg: RefineConfig, b: int, q: int, device=None, valid_hw: torch.Tensor | None = None):
        self.cfg = cfg
        p = cfg.template
        self.t_off = _grid(p, device)
        self.s_off = _grid(2 * cfg.radius + p, device)
        self.d_off = _grid(2 * cfg.radius + 1, device)
        self.lk_off = _grid(p + 2, device)
        inner = torch.zeros(p + 2, p + 2, dtype=torch.bool, device=device)
        inner[1:-1, 1:-1] = True
        self.lk_inner = inner.flatten()
        self.template = torch.zeros(b, q, p * p, device=device)
        self.last = torch.zeros(b, q, 2, device=device)
        self.prev_net = torch.zeros(b, q, 2, device=device)
        self.valid_hw = valid_hw  # [B, 2] (h, w) of each clip's real area (padded batches), or None

    def select(self, keep: torch.Tensor) -> None:
        """Keep the queries keep [Q] (bool or indices) of every clip (an online session dropping queries)."""
        for k in self.STATE:
            setattr(self, k, getattr(self, k)[:, keep])

    def extend(self, frame: torch.Tensor, pts: torch.Tensor, net: torch.Tensor | None = None) -> None:
        """Append queries pts [B, Q', 2] whose query frame is `frame` [B, H, W] (added mid-stream); net: the
        network's points there (default: the query points)."""
        b, q2 = pts.shape[:2]
        for k in self.STATE:
            v = getattr(self, k)
            setattr(self, k, torch.cat([v, v.new_zeros(b, q2, *v.shape[2:])], 1))
        mask = torch.zeros(b, self.last.shape[1], dtype=torch.bool, device=pts.device)
        mask[:, -q2:] = True
        full = torch.zeros(b, self.last.shape[1], 2, device=pts.device)
        full[:, -q2:] = pts
        net_full = None
        if net is not None:
            net_full = full.clone()
            net_full[:, -q2:] = net
        self.start(frame, full, mask, net_full)

    def start(self, frame: torch.Tensor, pts: torch.Tensor, mask: torch.Tensor, net: torch.Tensor | None = None) -> None:
        """Take the templates of the points `mask` at pts in their query frame [B, H, W]."""
        tmpl, _ = _normalize(_sample(frame, pts, self.t_off))
        m = mask[..., None]
        self.template = torch.where(m, tmpl, self.template)
        self.last = torch.where(m, pts, self.last)
        self.prev_net = torch.where(m, pts if net is None else net, self.prev_net)

    def _search(self, frame, bi, centre, tmpl, hw):
        """Best ZNCC of tmpl [N, K] in the window around centre [N, 2]: (score [N], integer peak [N, 2], maps
        [N, D], peak index [N]). Positions outside the clip's real area (hw [N, 2]) score -2."""
        n = centre.shape[0]
        p, r = self.cfg.template, self.cfg.radius
        s = 2 * r + p
        base = torch.floor(centre) + 0.5  # window positions on pixel centres: samples are exact pixels
        region = _pixels(frame, bi, base, self.s_off, r + p // 2).reshape(1, n, s, s)
        num = F.conv2d(region, tmpl.reshape(n, 1, p, p), groups=n)[0].reshape(n, -1)
        reg = region[0] - region[0].mean((-1, -2), keepdim=True)  # zero-mean: the float32 sums stay exact enough
        s1, s2 = _box_sums(torch.cat([reg, reg * reg]), p).split(n)
        var = (s2 - s1 * s1 / (p * p)).clamp_min(0).reshape(n, -1)
        score = num / var.sqrt().clamp_min(1e-3 * p)  # flat windows score ~0
        pos = base[:, None, :] + self.d_off[None]  # [N, D, 2]
        inside = (pos[..., 0] >= 0) & (pos[..., 1] >= 0) & (pos[..., 0] < hw[:, None, 1]) & (pos[..., 1] < hw[:, None, 0])
        score = torch.where(inside, score, torch.full_like(score, -2.0))
        best, idx = score.max(-1)
        return best, pos[torch.arange(n, device=pos.device), idx], score, idx

    def _parabola(self, maps: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """Sub-pixel (dx, dy) [N, 2] of the integer peak idx [N] from its 4 neighbours in the maps [N, D]."""
        n = 2 * self.cfg.radius + 1
        iy, ix = idx // n, idx % n

        def at(y, x):
            return maps.gather(1, (y.clamp(0, n - 1) * n + x.clamp(0, n - 1))[:, None])[:, 0]

        c = at(iy, ix)
        out = []
        for lo, hi, edge in ((at(iy, ix - 1), at(iy, ix + 1), (ix > 0) & (ix < n - 1)),
                             (at(iy - 1, ix), at(iy + 1, ix), (iy > 0) & (iy < n - 1))):
            den = lo - 2 * c + hi
            d = torch.where(edge & (den < -1e-6) & (lo > -1.5) & (hi > -1.5),
                            0.5 * (lo - hi) / den.clamp(max=-1e-6), torch.zeros_like(c))
            out.append(d.clamp(-0.5, 0.5))
        return torch.stack(out, -1)

    def _lk(self, frame, bi, pts, tmpl):
        """Gauss-Newton steps of || N(I(pts + u)) - tmpl ||² over a translation [N, 2], at most 1 px in all."""
        p = self.cfg.template
        x = pts
        for _ in range(self.cfg.lk_iters):
            big = _bilinear(frame, bi, x, self.lk_off, p // 2 + 1).reshape(-1, p + 2, p + 2)
            gx = 0.5 * (big[:, 1:-1, 2:] - big[:, 1:-1, :-2]).flatten(-2)
            gy = 0.5 * (big[:, 2:, 1:-1] - big[:, :-2, 1:-1]).flatten(-2)
            z, norm = _normalize(big.flatten(-2)[:, self.lk_inner])
            scale = norm.clamp_min(1e-3)[:, None]
            jx = (gx - gx.mean(-1, keepdim=True)) / scale
            jy = (gy - gy.mean(-1, keepdim=True)) / scale
            r = z - tmpl
            a, bb, c = (jx * jx).sum(-1), (jx * jy).sum(-1), (jy * jy).sum(-1)
            ex, ey = -(jx * r).sum(-1), -(jy * r).sum(-1)
            det = a * c - bb * bb
            ok = det > 1e-8
            dx = torch.where(ok, (c * ex - bb * ey) / det.clamp_min(1e-8), torch.zeros_like(det))
            dy = torch.where(ok, (a * ey - bb * ex) / det.clamp_min(1e-8), torch.zeros_like(det))
            x = x + torch.stack([dx, dy], -1).clamp(-0.5, 0.5)
        return pts + (x - pts).clamp(-1.0, 1.0)

    def _score_at(self, frame, bi, pts, tmpl) -> torch.Tensor:
        z, _ = _normalize(_bilinear(frame, bi, pts, self.t_off, self.cfg.template // 2))
        return (z * tmpl).sum(-1)

    SURE = 0.8  # a chained match this good is not searched for again around the network's point

    def _match(self, frame, bi, net, moved, tmpl, hw):
        """Best refined point [N, 2] and score [N] over the two centres. The chained centre (the last refined
        point moved by the network's step) is searched first; the network's point too where that match is
        below SURE or on the window's edge, and the two centres are more than a pixel apart (the first window
        covers it otherwise)."""
        s, peak, maps, idx = self._search(frame, bi, moved, tmpl, hw)
        pt = peak + self._parabola(maps, idx)
        n = 2 * self.cfg.radius + 1
        edge = (idx // n == 0) | (idx // n == n - 1) | (idx % n == 0) | (idx % n == n - 1)  # the best may lie outside
        again = ((moved - net).abs().amax(-1) > 1.0) & ((s < self.SURE) | edge)
        if bool(again.any()):
            j = again.nonzero()[:, 0]
            s2, peak2, maps2, idx2 = self._search(frame, bi[j], net[j], tmpl[j], hw[j])
            pt2 = peak2 + self._parabola(maps2, idx2)
            better = s2 > s[j]
            s = s.index_put((j,), torch.where(better, s2, s[j]))
            pt = pt.index_put((j,), torch.where(better[:, None], pt2, pt[j]))
        return s, pt

    def step(self, frame: torch.Tensor, net: torch.Tensor, active: torch.Tensor | None = None):
        """Refine the network's points net [B, Q, 2] in frame [B, H, W]: (points [B, Q, 2], score [B, Q]).
        The score is the ZNCC at the returned point, or of the best match where the network's point is kept
        (best < min_score); inactive points come back as the network's, score nan."""
        cfg = self.cfg
        out = net.clone()
        score_out = torch.full(net.shape[:2], float("nan"), device=net.device)
        if active is None:
            active = torch.ones(net.shape[:2], dtype=torch.bool, device=net.device)
        bi, qi = active.nonzero(as_tuple=True)
        if len(bi) == 0:
            return out, score_out
        if self.valid_hw is None:
            hw = torch.tensor(frame.shape[1:], dtype=torch.float32, device=net.device).expand(len(bi), 2)
        else:
            hw = self.valid_hw.to(net.device, torch.float32)[bi]
        n, tmpl = net[bi, qi], self.template[bi, qi]
        moved = self.last[bi, qi] + (n - self.prev_net[bi, qi])
        frame = _Padded(frame, cfg.radius + cfg.template // 2 + 4)
        score, pt = self._match(frame, bi, n, moved, tmpl, hw)
        if cfg.lk_iters:
            fit = self._lk(frame, bi, pt, tmpl)
            s_fit = self._score_at(frame, bi, fit, tmpl)
            better = s_fit >= score
            pt, score = torch.where(better[:, None], fit, pt), torch.where(better, s_fit, score)
        res = torch.where((score >= cfg.min_score)[:, None], pt, n)
        out[bi, qi], score_out[bi, qi] = res, score
        self.last[bi, qi] = res
        self.prev_net[bi, qi] = n
        return out, score_out


def refine_tracks(frames: torch.Tensor, tracks: torch.Tensor, queries: torch.Tensor, cfg: RefineConfig,
                  valid_hw: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Refine whole clips: frames [B, T, H, W] (gray) or [B, T, H, W, 3], tracks [B, T, Q, 2] (x, y), queries
    [B, Q, 3] (t, x, y), all in pixels of the frames -> (tracks [B, T, Q, 2], score [B, T, Q]).

    Forwards from each query frame and backwards before it; at the query frame the query point itself,
    score 1. valid_hw [B, 2]: the real (h, w) of each clip where a batch pads frames to one size."""
    gray = to_gray(frames) if frames.shape[-1] == 3 and frames.dim() == 5 else frames.float()
    b, t = gray.shape[:2]
    q = tracks.shape[2]
    dev = tracks.device
    gray = gray.to(dev)
    tq = queries[..., 0].round().long().clamp(0, t - 1)
    qpt = queries[..., 1:].float()
    out = tracks.float().clone()
    score = torch.ones(b, t, q, device=dev)
    for order in (range(t), range(t - 1, -1, -1)):
        forward = order.step == 1
        if not forward and not bool((tq > 0).any()):
            break
        chain = ZnccChain(cfg, b, q, dev, valid_hw)
        for i in order:
            at = tq == i
            if bool(at.any()):
                chain.start(gray[:, i], qpt, at, net=tracks[:, i].float())
                out[:, i] = torch.where(at[..., None], qpt, out[:, i])
            active = (tq < i) if forward else (tq > i)
            if not bool(active.any()):
                continue
            pts, s = chain.step(gray[:, i], tracks[:, i].float(), active)
            out[:, i] = torch.where(active[..., None], pts, out[:, i])
            score[:, i] = torch.where(active, s, score[:, i])
    return out, score
