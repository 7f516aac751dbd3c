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

At the frame's edge (`RefineConfig.min_overlap`) a match may lie past it while that share of the template is
inside, scored over the overlap (model/refine/overlap.py); a chain that loses its point out there moves with its
clip's median step of sure matches until the point comes back.

The frames are smoothed a little first (`RefineConfig.smooth`, a Gaussian of 0.6 px): sensor noise differs from
pixel to pixel and the scene does not, so under noise the true patch matches far better on smoothed frames.

Conventions: (x, y) raster pixels of the given frames (pixel i spans [i, i + 1)), queries (t, x, y); the
same for offline clips (`refine_tracks`) and live streams (`ZnccChain`, one frame at a time). The
trainer (pseudo-labels), `model.Tracker` and the evaluation adapter all call this module.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from model.refine.config import RefineConfig
from model.refine.overlap import masked_zncc
from model.refine.views import smooth, to_gray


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
        self._blocks: dict[int, torch.Tensor] = {}

    def offsets(self, off: torch.Tensor) -> torch.Tensor:
        """Integer (x, y) offsets [K, 2] -> flat offsets [K]."""
        return (off[:, 1] * self.wp + off[:, 0]).long()

    def base(self, bi: torch.Tensor, ix: torch.Tensor, iy: torch.Tensor, reach: int) -> torch.Tensor:
        """Flat index of pixel (ix, iy) [N] of clip bi; kept so that `reach` px around it stay in the array
        (a centre further out than the padding reads the padding's edge: such positions are never candidates)."""
        lim = self.pad - reach
        ix, iy = ix.clamp(-lim, self.w - 1 + lim), iy.clamp(-lim, self.h - 1 + lim)
        return bi * (self.hp * self.wp) + (iy + self.pad) * self.wp + (ix + self.pad)

    def block(self, n: int) -> torch.Tensor:
        """Flat offsets [n*n] of an n x n block from its top-left pixel, row-major (cached per size)."""
        if n not in self._blocks:
            r = torch.arange(n, device=self.flat.device)
            self._blocks[n] = (r[:, None] * self.wp + r[None]).reshape(-1)
        return self._blocks[n]

    def read(self, base: torch.Tensor, offs: torch.Tensor) -> torch.Tensor:
        idx = base.int()[:, None] + offs.int()[None]  # int32: index_select's fastest path (a frame is < 2^31 px)
        return self.flat.index_select(0, idx.reshape(-1)).reshape(idx.shape)


def _pixels(frames: _Padded, bi: torch.Tensor, centres: torch.Tensor, off: torch.Tensor, reach: int) -> torch.Tensor:
    """The pixels around centres [N, 2] on pixel centres (i + 0.5) at integer offsets off [K, 2] (at most `reach`
    px), of clip bi [N] -> [N, K]."""
    base = frames.base(bi, centres[:, 0].floor().long(), centres[:, 1].floor().long(), reach)
    return frames.read(base, frames.offsets(off))


def _bilinear(frames: _Padded, bi: torch.Tensor, pts: torch.Tensor, n: int) -> torch.Tensor:
    """Bilinear samples of the n x n square (odd n, `_grid(n)` order) centred on pts [N, 2] (x, y raster) of
    clip bi [N] -> [N, n*n], as `_sample` reads them. Every sample of a point shares its fractional part, so one
    (n + 1)² block is read and its four shifted views blended."""
    x, y = pts[:, 0] - 0.5, pts[:, 1] - 0.5
    x0, y0 = x.floor(), y.floor()
    fx, fy = (x - x0)[:, None, None], (y - y0)[:, None, None]
    h = (n - 1) // 2
    top_left = frames.base(bi, x0.long(), y0.long(), h + 1) - h * (frames.wp + 1)
    blk = frames.read(top_left, frames.block(n + 1))
    blk = blk.reshape(-1, n + 1, n + 1)
    top = blk[:, :-1, :-1] + (blk[:, :-1, 1:] - blk[:, :-1, :-1]) * fx
    bot = blk[:, 1:, :-1] + (blk[:, 1:, 1:] - blk[:, 1:, :-1]) * fx
    return (top + (bot - top) * fy).reshape(-1, n * n)


def _inside(xy: torch.Tensor, hw: torch.Tensor) -> torch.Tensor:
    """[...] bool: (x, y) points [..., 2] inside the real area (h, w) [..., 2]."""
    return ((xy >= 0) & (xy < hw.flip(-1))).all(-1)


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


def _band(s: int, p: int, device=None) -> torch.Tensor:
    """[s, s - p + 1] of 0/1: column j sums rows j .. j + p - 1 (x @ band: the sums of every p-long run)."""
    i = torch.arange(s, device=device)[:, None]
    j = torch.arange(s - p + 1, device=device)[None]
    return ((i >= j) & (i < j + p)).float()


def _box_sums(x: torch.Tensor, band: torch.Tensor) -> torch.Tensor:
    """Sums of every p x p window of x [N, S, S] -> [N, S - p + 1, S - p + 1], as two small matrix products
    (band: `_band(S, p)`; far cheaper on a CPU than an integral image's two cumulative sums)."""
    return band.T @ x @ band


class ZnccChain:
    """The refinement as a state machine over frames: `start` sets templates, `step` refines one frame.

    Points are [B, Q, 2] (x, y) pixels of the frames [B, H, W]; `active` / `mask` [B, Q] choose the points a
    call touches (only those are computed; the others keep their state). Used forwards and, from the query
    frame back, backwards."""

    STATE = ("template", "tmask", "last", "prev_net")

    def __init__(self, cfg: RefineConfig, b: int, q: int, device=None, valid_hw: torch.Tensor | None = None):
        self.cfg = cfg
        p = cfg.template
        self.t_off = _grid(p, device)
        self.s_off = _grid(2 * cfg.radius + p, device)
        self.band = _band(2 * cfg.radius + p, p, device)
        self.template = torch.zeros(b, q, p * p, device=device)
        self.tmask = torch.ones(b, q, p * p, device=device)  # 1 where a template pixel lay inside its frame
        self.last = torch.zeros(b, q, 2, device=device)
        self.prev_net = torch.zeros(b, q, 2, device=device)
        self.valid_hw = valid_hw  # [B, 2] (h, w) of each clip's real area (padded batches), or None
        self.scene = torch.zeros(b, 2, device=device)  # each clip's last median step of its sure matches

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
        hw = self._hw(frame, pts.device)[:, None, None, :]  # [B, 1, 1, 2] (h, w)
        inside = _inside(pts[:, :, None, :] + self.t_off[None, None], hw).float()
        self.tmask = torch.where(m, inside, self.tmask)
        self.last = torch.where(m, pts, self.last)
        self.prev_net = torch.where(m, pts if net is None else net, self.prev_net)

    def _hw(self, frame: torch.Tensor, device) -> torch.Tensor:
        """[B, 2] (h, w) of each clip's real area."""
        if self.valid_hw is None:
            return torch.tensor(frame.shape[-2:], dtype=torch.float32, device=device).expand(frame.shape[0], 2)
        return self.valid_hw.to(device, torch.float32)

    def _search(self, frame, bi, centre, tmpl, hw, tmask):
        """Best ZNCC of tmpl [N, K] in the window around centre [N, 2]: (score [N], integer peak [N, 2], maps
        [N, D], peak index [N]). With `min_overlap` a position may lie past the clip's real area (hw [N, 2]) while
        that share of the template (its pixels inside their own frame, tmask [N, K]) lies inside: there the score
        is the ZNCC over the overlap. Other positions score -2."""
        n = centre.shape[0]
        p, r = self.cfg.template, self.cfg.radius
        s, reach = 2 * r + p, r + p // 2
        lim = frame.pad - reach  # the window reads exact pixels (or the padding) this far outside the frames
        base = torch.floor(centre) + 0.5  # window positions on pixel centres: samples are exact pixels
        base = torch.stack([base[:, 0].clamp(0.5 - lim, frame.w - 0.5 + lim),
                            base[:, 1].clamp(0.5 - lim, frame.h - 0.5 + lim)], -1)
        region = _pixels(frame, bi, base, self.s_off, reach).reshape(1, n, s, s)
        edge = torch.zeros(n, dtype=torch.bool, device=base.device)
        if self.cfg.min_overlap is not None:  # windows that read past their clip's real area, or templates that did
            edge = ((base - reach < 0) | (base + reach >= hw.flip(-1))).any(-1) | (tmask < 1).any(-1)
        if bool(edge.any()):
            score = torch.empty(n, (2 * r + 1) ** 2, device=base.device)
            e, f = edge.nonzero()[:, 0], (~edge).nonzero()[:, 0]
            if len(f):
                score[f] = self._plain(region[0, f], tmpl[f])
            d = torch.arange(-reach, reach + 1, device=base.device, dtype=base.dtype)
            ox = (base[e, :1] + d >= 0) & (base[e, :1] + d < hw[e, 1:])  # [Ne, S]
            oy = (base[e, 1:] + d >= 0) & (base[e, 1:] + d < hw[e, :1])
            score[e] = masked_zncc(region[0, e], ox, oy, tmpl[e], tmask[e], self.cfg.min_overlap)
        else:
            score = self._plain(region[0], tmpl)
        if self.cfg.min_overlap is None:
            lo, hi = base - r, base + r  # the window's first and last positions, (x, y)
            if bool(((lo < 0) | (hi >= hw.flip(-1))).any()):  # some window reaches past its clip's real area
                d = torch.arange(-r, r + 1, device=base.device, dtype=base.dtype)
                ox = (base[:, :1] + d >= 0) & (base[:, :1] + d < hw[:, 1:])  # [N, 2r + 1]
                oy = (base[:, 1:] + d >= 0) & (base[:, 1:] + d < hw[:, :1])
                ok = (oy[:, :, None] & ox[:, None, :]).reshape(n, -1)
                score = torch.where(ok, score, torch.full_like(score, -2.0))
        best, idx = score.max(-1)
        w = 2 * r + 1
        peak = base + torch.stack([idx % w, idx // w], -1).to(base.dtype) - r
        return best, peak, score, idx

    def _plain(self, region: torch.Tensor, tmpl: torch.Tensor) -> torch.Tensor:
        """ZNCC of tmpl [N, p*p] (zero-mean, unit-norm) at every position of regions [N, S, S] -> [N, D²]."""
        n, p = region.shape[0], self.cfg.template
        num = F.conv2d(region[None], tmpl.reshape(n, 1, p, p), groups=n)[0].reshape(n, -1)
        reg = region - region.mean((-1, -2), keepdim=True)  # zero-mean: the float32 sums stay exact enough
        s1, s2 = _box_sums(torch.cat([reg, reg * reg]), self.band).split(n)
        var = (s2 - s1 * s1 / (p * p)).clamp_min(0).reshape(n, -1)
        return num / var.sqrt().clamp_min(1e-3 * p)  # flat windows score ~0

    def _parabola(self, maps: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """Sub-pixel (dx, dy) [N, 2] of the integer peak idx [N] from its 4 neighbours in the maps [N, D]."""
        n = 2 * self.cfg.radius + 1
        ixy = torch.stack([idx % n, idx // n], -1)  # [N, 2] (x, y) in the window
        dx = torch.tensor([[0, 0], [-1, 0], [0, -1], [1, 0], [0, 1]], device=idx.device)  # centre, lo x/y, hi x/y
        at = (ixy[:, None] + dx).clamp(0, n - 1)  # [N, 5, 2]
        v = maps.gather(1, at[..., 1] * n + at[..., 0])
        c, lo, hi = v[:, :1], v[:, 1:3], v[:, 3:]  # lo / hi: [N, 2] the (x, y) neighbours
        den = lo - 2 * c + hi
        ok = (ixy > 0) & (ixy < n - 1) & (den < -1e-6) & (lo > -1.5) & (hi > -1.5)
        return torch.where(ok, 0.5 * (lo - hi) / den.clamp(max=-1e-6), torch.zeros_like(den)).clamp(-0.5, 0.5)

    def _lk(self, frame, bi, pts, tmpl):
        """Gauss-Newton steps of || N(I(pts + u)) - tmpl ||² over a translation [N, 2], at most 1 px in all."""
        p = self.cfg.template
        x = pts
        for _ in range(self.cfg.lk_iters):
            big = _bilinear(frame, bi, x, p + 2).reshape(-1, p + 2, p + 2)
            g = 0.5 * torch.stack([big[:, 1:-1, 2:] - big[:, 1:-1, :-2], big[:, 2:, 1:-1] - big[:, :-2, 1:-1]], 1)
            z, norm = _normalize(big[:, 1:-1, 1:-1].flatten(-2))
            j = g.flatten(-2)
            j = (j - j.mean(-1, keepdim=True)) / norm.clamp_min(1e-3)[:, None, None]  # [N, 2, K]: d N(I) / d (x, y)
            h = j @ j.transpose(1, 2)  # [N, 2, 2]
            e = -(j @ (z - tmpl)[..., None])[..., 0]  # [N, 2]
            a, bb, c = h[:, 0, 0], h[:, 0, 1], h[:, 1, 1]
            det = a * c - bb * bb
            adj = torch.stack([c * e[:, 0] - bb * e[:, 1], a * e[:, 1] - bb * e[:, 0]], -1)
            u = torch.where((det > 1e-8)[:, None], adj / det.clamp_min(1e-8)[:, None], torch.zeros_like(adj))
            x = x + u.clamp(-0.5, 0.5)
        return pts + (x - pts).clamp(-1.0, 1.0)

    def _score_at(self, frame, bi, pts, tmpl) -> torch.Tensor:
        z, _ = _normalize(_bilinear(frame, bi, pts, self.cfg.template))
        return (z * tmpl).sum(-1)

    SURE = 0.8  # a chained match this good is not searched for again around the network's point

    def _match(self, frame, bi, net, moved, tmpl, hw, tmask, gone):
        """Best refined point [N, 2] and score [N] over the two centres. The chained centre (the last refined
        point moved by the network's step) is taken unless its match is below SURE or peaks on the window's
        edge; there the network's point is taken instead where it matches better, and the two centres are more
        than a pixel apart (the first window covers it otherwise). A chain that has left the frame (gone [N]) is
        taken back inside by the network's point only at a match of SURE or better. Both windows are searched in
        one batch."""
        far = (moved - net).abs().amax(-1) > 1.0
        j = far.nonzero()[:, 0]
        m = len(bi)
        s, peak, maps, idx = self._search(frame, torch.cat([bi, bi[j]]), torch.cat([moved, net[j]]),
                                          torch.cat([tmpl, tmpl[j]]), torch.cat([hw, hw[j]]),
                                          torch.cat([tmask, tmask[j]]))
        pt = peak + self._parabola(maps, idx)
        if len(j) == 0:
            return s, pt
        n = 2 * self.cfg.radius + 1
        iy, ix = idx[j] // n, idx[j] % n
        edge = (iy == 0) | (iy == n - 1) | (ix == 0) | (ix == n - 1)  # the best may lie outside the first window
        s1, s2 = s[j], s[m:]
        take = ((s1 < self.SURE) | edge) & (s2 > s1) & (~gone[j] | (s2 >= self.SURE))
        best_s, best_pt = s[:m].clone(), pt[:m].clone()
        best_s[j] = torch.where(take, s2, s1)
        best_pt[j] = torch.where(take[:, None], pt[m:], pt[j])
        return best_s, best_pt

    def _refine(self, frame, bi, qi, n, moved, hw, gone):
        """The refined points [N, 2] and scores [N] of the points (bi, qi) from the centres n (the network's) and
        moved (the chain's). gone [N]: chains past the frame's edge; a lost one stays where `moved` is."""
        cfg = self.cfg
        tmpl, tmask = self.template[bi, qi], self.tmask[bi, qi]
        score, pt = self._match(frame, bi, n, moved, tmpl, hw, tmask, gone)
        if cfg.lk_iters:
            fit = self._lk(frame, bi, pt, tmpl)
            s_fit = self._score_at(frame, bi, fit, tmpl)
            better = s_fit >= score
            if cfg.min_overlap is not None:  # the fit reads the whole template: only inside, from a whole one
                h = cfg.template // 2 + 2
                better &= _inside(pt - h, hw) & _inside(pt + h, hw) & (tmask >= 1).all(-1)
            pt, score = torch.where(better[:, None], fit, pt), torch.where(better, s_fit, score)
        return torch.where((score >= cfg.min_score)[:, None], pt, torch.where(gone[:, None], moved, n)), score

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
        hw = self._hw(frame, net.device)[bi]
        n, last = net[bi, qi], self.last[bi, qi]
        moved = last + (n - self.prev_net[bi, qi])
        reach = cfg.radius + cfg.template // 2
        # with min_overlap a window may be centred up to half a template past the frame: its reads stay exact
        frame = _Padded(frame, reach + 4 + (reach if cfg.min_overlap is not None else 0))
        gone = ~_inside(last, hw) if cfg.min_overlap is not None else torch.zeros_like(bi, dtype=torch.bool)
        # a chain past the edge moves with the scene: the median step of its clip's sure matches a frame before
        moved = torch.where(gone[:, None], last + self.scene[bi], moved)
        res, score = self._refine(frame, bi, qi, n, moved, hw, gone)
        if cfg.min_overlap is not None:
            sure = ~gone & (score >= self.SURE)
            d, b_sure = (res - last)[sure], bi[sure]
            for c in bi.unique().tolist():
                at = b_sure == c
                self.scene[c] = d[at].median(0).values if int(at.sum()) >= 3 else 0.0
        out[bi, qi], score_out[bi, qi] = res, score
        self.last[bi, qi] = res
        self.prev_net[bi, qi] = n
        return out, score_out


def refine_tracks(frames: torch.Tensor, tracks: torch.Tensor, queries: torch.Tensor, cfg: RefineConfig,
                  valid_hw: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Refine whole clips: frames [B, T, H, W] (gray) or [B, T, H, W, 3], tracks [B, T, Q, 2] (x, y), queries
    [B, Q, 3] (t, x, y), all in pixels of the frames -> (tracks [B, T, Q, 2], score [B, T, Q]).

    Forwards from each query frame and backwards before it; at the query frame the query point itself,
    score 1. The frames are smoothed by `cfg.smooth` here (`views.smooth`). valid_hw [B, 2]: the real (h, w) of each clip where a batch pads frames to one size."""
    gray = to_gray(frames) if frames.shape[-1] == 3 and frames.dim() == 5 else frames.float()
    gray = smooth(gray, cfg.smooth)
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
