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
best score is below `min_score` the network's point is kept. With `renew` > 0 a second, recent template is
taken from matches scoring at least `renew` against the query template, and each frame is matched against
both (the higher score counts); the query template is never replaced, so a renewed template cannot carry
the chain away from what was clicked.

Conventions: (x, y) raster pixels of the given frames (pixel i spans [i, i + 1)), queries (t, x, y); the
same for offline clips (`refine_tracks`) and live streams (`ZnccChain`, one frame at a time). The
trainer (pseudo-labels), `model.Tracker` and the evaluation adapter all call this module.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
import torch.nn.functional as F

KINDS = ("none", "zncc")


@dataclasses.dataclass
class RefineConfig:
    kind: str = "none"  # none | zncc
    size: int = 256  # long side of the frames it matches on (never above the source's)
    template: int = 21  # template side, pixels at `size` (odd)
    radius: int = 10  # search radius around each centre, pixels at `size`
    min_score: float = 0.5  # best ZNCC below this: the network's point is kept
    lk_iters: int = 2  # Gauss-Newton steps of the final sub-pixel fit (0: the parabola alone)
    renew: float = 0.0  # > 0: a recent template from matches scoring >= renew against the query template

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"refine.kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.template < 3 or self.template % 2 == 0:
            raise ValueError(f"refine.template must be odd and >= 3, got {self.template}")
        if self.radius < 1:
            raise ValueError(f"refine.radius must be >= 1, got {self.radius}")
        if self.size < 16:
            raise ValueError(f"refine.size must be >= 16, got {self.size}")
        if not -1.0 <= self.min_score <= 1.0 or not 0.0 <= self.renew <= 1.0:
            raise ValueError(f"refine.min_score must lie in [-1, 1] and refine.renew in [0, 1], got "
                             f"{self.min_score} and {self.renew}")
        if self.lk_iters < 0:
            raise ValueError(f"refine.lk_iters must be >= 0, got {self.lk_iters}")

    @property
    def enabled(self) -> bool:
        return self.kind != "none"


def as_config(refine: "RefineConfig | str | None") -> RefineConfig:
    if refine is None:
        return RefineConfig()
    return refine if isinstance(refine, RefineConfig) else RefineConfig(kind=str(refine))


def refine_size(src_hw: tuple[int, int], size: int) -> tuple[int, int]:
    """(h, w) of the frames the refinement runs on: `size` on the long side, never above the source."""
    h, w = int(src_hw[0]), int(src_hw[1])
    s = min(1.0, size / max(h, w))
    return max(1, round(h * s)), max(1, round(w * s))


def refine_view(frames: np.ndarray, size: int) -> np.ndarray:
    """The clean frames the refinement sees: uint8 RGB [T, H, W, 3] -> uint8 gray [T, h, w] at `size` on the
    long side (never above the source), the same resize as the model's frames (`model.frames.resize_frames`)."""
    from model.frames import resize_frames

    small = resize_frames(frames, refine_size(frames.shape[1:3], size))
    return np.clip(np.rint(to_gray(small).numpy()), 0, 255).astype(np.uint8)


def pad_views(views: list[np.ndarray]) -> tuple[torch.Tensor, torch.Tensor]:
    """Clips of different sizes in one batch: uint8 [B, T, H, W] and each clip's (h, w) [B, 2]. The padding
    repeats the edge pixels, which is what the matcher's samples past a frame's edge read anyway (a padded
    clip refines exactly as it does alone)."""
    h = max(v.shape[1] for v in views)
    w = max(v.shape[2] for v in views)
    out = np.stack([np.pad(v, ((0, 0), (0, h - v.shape[1]), (0, w - v.shape[2])), mode="edge") for v in views])
    return torch.from_numpy(out), torch.tensor([v.shape[1:3] for v in views], dtype=torch.int64)


def refine_model_tracks(frames: torch.Tensor, frames_hw: torch.Tensor, tracks_yx: torch.Tensor,
                        queries_tyx: torch.Tensor, model_hw: tuple[int, int], cfg: RefineConfig):
    """`refine_tracks` for tracks in the model's convention: (y, x) model pixels [B, T, Q, 2] and queries
    (t, y, x) [B, Q, 3] of the model-size frames, refined on frames [B, T, H, W] (each clip's real size
    frames_hw [B, 2], the full frame resized) -> ((y, x) model pixels, score [B, T, Q])."""
    dev = tracks_yx.device
    hw = frames_hw.to(dev, torch.float32)
    scale = torch.stack([hw[:, 1] / model_hw[1], hw[:, 0] / model_hw[0]], -1)  # (sx, sy) per clip
    xy = tracks_yx.float().flip(-1) * scale[:, None, None]
    q = torch.cat([queries_tyx[..., :1].float(), queries_tyx[..., 1:].float().flip(-1) * scale[:, None]], -1)
    out, score = refine_tracks(frames.to(dev), xy, q, cfg, valid_hw=frames_hw.to(dev))
    return (out / scale[:, None, None]).flip(-1), score


def to_gray(frames) -> torch.Tensor:
    """uint8 / float RGB [..., H, W, 3] (numpy or torch) -> float32 gray [..., H, W] in grey levels 0-255."""
    x = torch.as_tensor(np.asarray(frames) if not isinstance(frames, torch.Tensor) else frames)
    if x.dtype != torch.uint8 and x.shape[-1] == 3 and x.float().min() < 0:  # model range [-1, 1]
        x = (x.float() + 1.0) * 127.5
    x = x.float()
    if x.shape[-1] == 3:
        x = x[..., 0] * 0.299 + x[..., 1] * 0.587 + x[..., 2] * 0.114
    return x


def _sample(frames: torch.Tensor, pts: torch.Tensor, offsets: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of frames [B, H, W] at pts [B, Q, 2] + offsets [K, 2] (x, y) -> [B, Q, K]."""
    b, h, w = frames.shape
    xy = pts[:, :, None, :] + offsets[None, None]  # [B, Q, K, 2] raster
    grid = torch.stack([2 * xy[..., 0] / w - 1, 2 * xy[..., 1] / h - 1], -1)
    return F.grid_sample(frames[:, None], grid, mode="bilinear", padding_mode="border", align_corners=False)[:, 0]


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
    """Sums of every p x p window of x [N, S, S] -> [N, S - p + 1, S - p + 1] (integral image, float64)."""
    c = F.pad(x.double().cumsum(-1).cumsum(-2), (1, 0, 1, 0))
    return (c[:, p:, p:] - c[:, :-p, p:] - c[:, p:, :-p] + c[:, :-p, :-p]).float()


class ZnccChain:
    """The refinement as a state machine over frames: `start` sets templates, `step` refines one frame.

    Points are [B, Q, 2] (x, y) pixels of the frames; `active` / `mask` [B, Q] choose the points a call
    touches (the others keep their state). Used forwards and, from the query frame back, backwards."""

    def __init__(self, cfg: RefineConfig, b: int, q: int, device=None, valid_hw: torch.Tensor | None = None):
        self.cfg = cfg
        p = cfg.template
        self.t_off = _grid(p, device)
        self.s_off = _grid(2 * cfg.radius + p, device)
        self.d_off = _grid(2 * cfg.radius + 1, device)
        self.template = torch.zeros(b, q, p * p, device=device)
        self.recent = torch.zeros(b, q, p * p, device=device)
        self.has_recent = torch.zeros(b, q, dtype=torch.bool, device=device)
        self.last = torch.zeros(b, q, 2, device=device)
        self.prev_net = torch.zeros(b, q, 2, device=device)
        self.valid_hw = valid_hw  # [B, 2] (h, w) of each clip's real area (padded batches), or None

    def state_dict(self) -> dict:
        return {k: getattr(self, k).clone() for k in ("template", "recent", "has_recent", "last", "prev_net")}

    def load_state_dict(self, state: dict) -> None:
        for k, v in state.items():
            setattr(self, k, v.clone())

    def select(self, keep: torch.Tensor) -> None:
        """Keep the queries keep [Q] (bool or indices) of every clip (an online session dropping queries)."""
        for k in ("template", "recent", "has_recent", "last", "prev_net"):
            setattr(self, k, getattr(self, k)[:, keep])

    def extend(self, frame: torch.Tensor, pts: torch.Tensor) -> None:
        """Append queries pts [B, Q', 2] whose query frame is `frame` [B, H, W] (added mid-stream)."""
        b, q2 = pts.shape[:2]
        dev = pts.device
        pad = {"template": torch.zeros(b, q2, self.template.shape[-1], device=dev),
               "recent": torch.zeros(b, q2, self.recent.shape[-1], device=dev),
               "has_recent": torch.zeros(b, q2, dtype=torch.bool, device=dev),
               "last": torch.zeros(b, q2, 2, device=dev), "prev_net": torch.zeros(b, q2, 2, device=dev)}
        for k, v in pad.items():
            setattr(self, k, torch.cat([getattr(self, k), v], 1))
        mask = torch.zeros(b, self.last.shape[1], dtype=torch.bool, device=dev)
        mask[:, -q2:] = True
        full = torch.zeros(b, self.last.shape[1], 2, device=dev)
        full[:, -q2:] = pts
        self.start(frame, full, mask)

    def start(self, frame: torch.Tensor, pts: torch.Tensor, mask: torch.Tensor, net: torch.Tensor | None = None) -> None:
        """Take the templates of the points `mask` at pts in their query frame [B, H, W]."""
        tmpl, _ = _normalize(_sample(frame, pts, self.t_off))
        m = mask[..., None]
        self.template = torch.where(m, tmpl, self.template)
        self.has_recent = self.has_recent & ~mask
        self.last = torch.where(m, pts, self.last)
        self.prev_net = torch.where(m, pts if net is None else net, self.prev_net)

    def _search(self, frame: torch.Tensor, centre: torch.Tensor, tmpl: torch.Tensor):
        """Best ZNCC of tmpl in the window around centre: (score [B, Q], integer peak [B, Q, 2], maps)."""
        b, q = centre.shape[:2]
        p, r = self.cfg.template, self.cfg.radius
        s = 2 * r + p
        base = torch.floor(centre) + 0.5  # window positions on pixel centres: samples are exact pixels
        region = _sample(frame, base, self.s_off).reshape(1, b * q, s, s)
        weight = tmpl.reshape(b * q, 1, p, p)
        num = F.conv2d(region, weight, groups=b * q)[0]  # [BQ, 2r+1, 2r+1]
        reg = region[0]
        s1, s2 = _box_sums(reg, p), _box_sums(reg * reg, p)
        var = (s2 - s1 * s1 / (p * p)).clamp_min(0)
        score = num / var.sqrt().clamp_min(1e-3 * p)  # flat windows score ~0
        pos = base[:, :, None, :] + self.d_off[None, None]  # [B, Q, D, 2]
        score = score.reshape(b, q, -1)
        score = torch.where(self._inside(pos, frame.shape[-2:]), score, torch.full_like(score, -2.0))
        best, idx = score.max(-1)
        return best, pos.gather(2, idx[..., None, None].expand(b, q, 1, 2))[:, :, 0], score, idx

    def _inside(self, pos: torch.Tensor, frame_hw) -> torch.Tensor:
        """Candidate positions inside each clip's real area (the frame, or valid_hw of a padded batch)."""
        if self.valid_hw is None:
            hw = pos.new_tensor(tuple(frame_hw)).expand(pos.shape[0], 2)
        else:
            hw = self.valid_hw.to(pos.device, pos.dtype)
        return ((pos[..., 0] >= 0) & (pos[..., 1] >= 0) & (pos[..., 0] < hw[:, None, None, 1])
                & (pos[..., 1] < hw[:, None, None, 0]))

    def _parabola(self, maps: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """Sub-pixel (dx, dy) [B, Q, 2] of the integer peak idx from its 4 neighbours in the score maps."""
        n = 2 * self.cfg.radius + 1
        iy, ix = idx // n, idx % n
        m = maps.reshape(*maps.shape[:2], n, n)

        def at(y, x):
            return m.gather(2, y.clamp(0, n - 1)[..., None, None].expand(*y.shape, 1, n))[..., 0, :].gather(
                2, x.clamp(0, n - 1)[..., None])[..., 0]

        c = at(iy, ix)
        out = []
        for lo, hi, edge in ((at(iy, ix - 1), at(iy, ix + 1), (ix > 0) & (ix < n - 1)),
                             (at(iy - 1, ix), at(iy + 1, ix), (iy > 0) & (iy < n - 1))):
            den = lo - 2 * c + hi
            d = torch.where(edge & (den < -1e-6) & (lo > -1.5) & (hi > -1.5),
                            0.5 * (lo - hi) / den.clamp(max=-1e-6), torch.zeros_like(c))
            out.append(d.clamp(-0.5, 0.5))
        return torch.stack(out, -1)

    def _lk(self, frame: torch.Tensor, pts: torch.Tensor, tmpl: torch.Tensor) -> torch.Tensor:
        """Gauss-Newton steps of || N(I(pts + u)) - tmpl ||² over a translation, at most 1 px in all."""
        p = self.cfg.template
        off = _grid(p + 2, frame.device)
        inner = torch.zeros(p + 2, p + 2, dtype=torch.bool, device=frame.device)
        inner[1:-1, 1:-1] = True
        inner = inner.flatten()
        x = pts
        for _ in range(self.cfg.lk_iters):
            big = _sample(frame, x, off).reshape(*x.shape[:2], p + 2, p + 2)
            gx = 0.5 * (big[..., 1:-1, 2:] - big[..., 1:-1, :-2]).flatten(-2)
            gy = 0.5 * (big[..., 2:, 1:-1] - big[..., :-2, 1:-1]).flatten(-2)
            patch = big.flatten(-2)[..., inner]
            z, norm = _normalize(patch)
            scale = norm.clamp_min(1e-3)[..., None]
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

    def score_at(self, frame: torch.Tensor, pts: torch.Tensor, tmpl: torch.Tensor) -> torch.Tensor:
        z, _ = _normalize(_sample(frame, pts, self.t_off))
        return (z * tmpl).sum(-1)

    def _match(self, frame: torch.Tensor, net: torch.Tensor, tmpl: torch.Tensor):
        """Best refined point and score of one template over the two centres."""
        moved = self.last + (net - self.prev_net)
        best = None
        for centre in (net, moved):
            s, peak, maps, idx = self._search(frame, centre, tmpl)
            pt = peak + self._parabola(maps, idx)
            if best is None:
                best = (s, pt)
            else:
                better = s > best[0]
                best = (torch.where(better, s, best[0]), torch.where(better[..., None], pt, best[1]))
        return best

    def step(self, frame: torch.Tensor, net: torch.Tensor, active: torch.Tensor | None = None):
        """Refine the network's points net [B, Q, 2] in frame [B, H, W]: (points [B, Q, 2], score [B, Q]).
        The score is the ZNCC at the returned point (of the better template), or of the best match where the
        network's point is kept (best < min_score)."""
        cfg = self.cfg
        if active is None:
            active = torch.ones(net.shape[:2], dtype=torch.bool, device=net.device)
        score, pt = self._match(frame, net, self.template)
        use_recent = torch.zeros_like(active)
        if cfg.renew > 0 and bool(self.has_recent.any()):
            s2, p2 = self._match(frame, net, self.recent)
            use_recent = self.has_recent & (s2 > score)
            score, pt = torch.where(use_recent, s2, score), torch.where(use_recent[..., None], p2, pt)
        if cfg.lk_iters:
            tmpl = torch.where(use_recent[..., None], self.recent, self.template)
            fit = self._lk(frame, pt, tmpl)
            s_fit = self.score_at(frame, fit, tmpl)
            better = s_fit >= score
            pt, score = torch.where(better[..., None], fit, pt), torch.where(better, s_fit, score)
        ok = score >= cfg.min_score
        out = torch.where(ok[..., None], pt, net)
        a = active[..., None]
        if cfg.renew > 0:
            vs_query = self.score_at(frame, out, self.template)
            renew = active & ok & (vs_query >= cfg.renew)
            patch, _ = _normalize(_sample(frame, out, self.t_off))
            self.recent = torch.where(renew[..., None], patch, self.recent)
            self.has_recent = self.has_recent | renew
        self.last = torch.where(a, out, self.last)
        self.prev_net = torch.where(a, net, self.prev_net)
        return out, score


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
