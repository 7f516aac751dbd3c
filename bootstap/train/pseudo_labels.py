"""Teacher pseudo-labels mapped into the student's view (method.md §E.4 steps 2-7).

Coordinates: teacher queries/tracks are (t, y, x) / (y, x) in teacher model pixels (the
clean full frame resized to the model resolution). `matrices` [B, T, 3, 3] map teacher
raster (x, y, 1) to student-view raster (x, y, 1). Distances and thresholds are in bins
(pixels at 256x256), so a small model keeps the benchmark's scale.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from typing import Callable

import torch

from augment.affine import inside_view, warp_points
from bootstap.train.losses import Targets
from model.frames import from_model_range
from model.heads import tracker_certainty
from model.refine import RefineConfig, forward_backward, refine_model_tracks, smooth
from model.refine.tracking import _frame_xy as frame_xy
from model.refine.verifier import Verifier, features as verifier_features

TeacherFn = Callable[[torch.Tensor, torch.Tensor], tuple]  # (video, queries) -> (tracks, logits, vis, ...)


@dataclasses.dataclass
class PseudoLabelConfig:
    query_sampling: str = "uniform"  # uniform | grid | features
    p_first: float = 0.8  # share of teacher queries at t = 0 (else uniform in [1, T-1])
    use_certainty: bool = True  # confident-visible = sigmoid(vis) * certainty > 0.5 (else sigmoid(vis) > 0.5)
    certainty_radius: float = 8.0  # bins
    ignore_low: float = 0.2  # sigmoid(vis) in [ignore_low, ignore_high] -> no visibility loss
    ignore_high: float = 0.8
    reverse_teacher: bool = False  # also run the teacher on the reversed clip: labels before the query
    p_same_query: float = 0.5  # student query at the teacher's query frame with this probability
    margin: float = 1.0  # student-view margin (pixels): inside is [margin, W - margin) (augment.inside_view)
    cycle_filter: bool = True
    cycle_threshold: float = 4.0  # bins
    # the teacher's tracks refined on the clean full-resolution frames (model.refine), and the match score's filter
    refine: RefineConfig = dataclasses.field(default_factory=RefineConfig)
    score_filter: bool = True  # with refine: frames and tracks whose match is weak supervise nothing
    frame_min_score: float = 0.5  # a frame's label counts when its ZNCC score is at least this
    track_min_score: float = 0.5  # a track counts when its mean score over the frames it labels is at least this
    # forward-backward check at full resolution (model.refine.forward_backward): a frame's label counts when the
    # chain run back from the track's last trusted label passes within fb_max px (at refine.size) of it, there
    # and at the query frame; a label's confidence is its score minus that distance / fb_max. 0 = no check
    fb_max: float = 0.0
    # the learned verifier of refined labels (model.refine.verifier; docs/results.md §5.11): "" = none, "bundled"
    # or a file `Verifier.save` wrote. A frame's label counts when P(within 2 px) >= verifier_min, and that
    # probability is the label's confidence
    verifier: str = ""
    verifier_min: float = 0.3  # the best kept / dropped ratio on the audit (docs/results.md §5.11: 0.1-0.9)

    def __post_init__(self) -> None:
        if isinstance(self.refine, dict):
            self.refine = RefineConfig(**self.refine)
        if self.query_sampling not in ("uniform", "grid", "features"):
            raise ValueError(f"pseudo_label.query_sampling must be uniform, grid or features, got {self.query_sampling!r}")
        for name in ("p_first", "p_same_query", "ignore_low", "ignore_high"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"pseudo_label.{name} must lie in [0, 1], got {v}")
        if self.ignore_low > self.ignore_high:
            raise ValueError(f"pseudo_label.ignore_low {self.ignore_low} > ignore_high {self.ignore_high}")
        if self.cycle_threshold <= 0 or self.certainty_radius <= 0:
            raise ValueError("pseudo_label.cycle_threshold and certainty_radius must be > 0")
        if self.fb_max < 0:
            raise ValueError(f"pseudo_label.fb_max must be >= 0 px (0 = no forward-backward check), got {self.fb_max}")
        if not 0.0 <= self.verifier_min <= 1.0:
            raise ValueError(f"pseudo_label.verifier_min must lie in [0, 1] (a probability), got {self.verifier_min}")
        if self.verifier not in ("", "bundled") and not os.path.isfile(self.verifier):
            raise ValueError(f"pseudo_label.verifier: {self.verifier} is not a file (a verifier `Verifier.save` "
                             "wrote, or 'bundled')")
        if self.verifier and not self.refine.enabled:
            raise ValueError(f"pseudo_label.verifier={self.verifier!r} judges refined labels: it needs "
                             "pseudo_label.refine.kind=zncc")
        for name in ("frame_min_score", "track_min_score"):
            if not -1.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"pseudo_label.{name} must lie in [-1, 1] (a ZNCC score), got {getattr(self, name)}")


def sample_queries(b: int, t: int, q: int, size: tuple[int, int], cfg: PseudoLabelConfig, gen: torch.Generator,
                   video: torch.Tensor | None = None) -> torch.Tensor:
    """Teacher queries [B, Q, 3] (t, y, x): times by the t=0 / t>0 mixture, positions by cfg."""
    h, w = size
    first = torch.rand(b, q, generator=gen) < cfg.p_first
    later = torch.randint(1, max(t, 2), (b, q), generator=gen) if t > 1 else torch.zeros(b, q, dtype=torch.long)
    times = torch.where(first, torch.zeros_like(later), later).float()
    if cfg.query_sampling == "uniform":
        yx = torch.rand(b, q, 2, generator=gen) * torch.tensor([h, w], dtype=torch.float32)
    elif cfg.query_sampling == "grid":
        n = int(torch.ceil(torch.tensor(q**0.5)).item())
        gy, gx = torch.meshgrid((torch.arange(n) + 0.5) * h / n, (torch.arange(n) + 0.5) * w / n, indexing="ij")
        grid = torch.stack([gy.flatten(), gx.flatten()], -1)
        idx = torch.stack([torch.randperm(n * n, generator=gen)[:q] for _ in range(b)])
        jitter = (torch.rand(b, q, 2, generator=gen) - 0.5) * torch.tensor([h / n, w / n])
        yx = grid[idx] + jitter
    else:
        if video is None:
            raise ValueError("feature-based query sampling needs the video")
        yx = _feature_points(video, times, q, gen)
    return torch.cat([times[..., None], yx], -1)


def _feature_points(video: torch.Tensor, times: torch.Tensor, q: int, gen: torch.Generator) -> torch.Tensor:
    """Shi-Tomasi corners of each query's frame (uniform fill when a frame has too few)."""
    import cv2

    b, _, h, w, _ = video.shape
    out = torch.rand(b, q, 2, generator=gen) * torch.tensor([h, w], dtype=torch.float32)
    for i in range(b):
        for t in times[i].unique().long().tolist():
            sel = (times[i] == t).nonzero()[:, 0]
            gray = cv2.cvtColor(from_model_range(video[i, t]), cv2.COLOR_RGB2GRAY)
            pts = cv2.goodFeaturesToTrack(gray, maxCorners=len(sel), qualityLevel=0.01, minDistance=2)
            if pts is None:
                continue
            pts = torch.from_numpy(pts[:, 0, ::-1].copy()) + 0.5  # cv2 pixel index (x, y) -> raster (y, x)
            out[i, sel[: len(pts)]] = pts[: len(sel)].float()
    return out


def _fb_distance(frames, hw, tracks, queries, trusted, size, refine: RefineConfig) -> torch.Tensor:
    """Per label [B, T, Q]: the larger of the forward-backward distance at its frame and at its track's query
    frame (px at refine.size), from a chain started at each track's last trusted frame (else its query frame)."""
    t = tracks.shape[1]
    frames_t = torch.arange(t, device=tracks.device)[None, :, None]
    tq = queries[..., 0].round().long().clamp(0, t - 1)
    last = torch.where(trusted, frames_t, -1).amax(1)
    start = torch.where(last >= 0, last, tq)
    fb = forward_backward(frames, hw, tracks, start, size, refine)
    return torch.maximum(fb, fb.gather(1, tq[:, None]))


@functools.lru_cache(maxsize=4)
def _load_verifier(path: str) -> Verifier:
    return Verifier.load(path)


def _verify(cfg: PseudoLabelConfig, frames, hw, raw, refined, score, p_visible, queries, size) -> torch.Tensor:
    """P(the refined label lies within 2 px) [B, T, Q] by the verifier of `cfg.verifier`, from the candidates on the
    refinement's frames [B, T, H, W] (each clip's real size hw [B, 2]); tracks (y, x) and queries (t, y, x) in
    teacher model pixels of size (h, w)."""
    dev = raw.device
    scale, raw_xy = frame_xy(hw, raw, size)
    _, ref_xy = frame_xy(hw, refined, size)
    gray = smooth(frames.to(dev).float(), cfg.refine.smooth)
    q = torch.cat([queries[..., :1].float(), queries[..., 1:].float().flip(-1) * scale[:, None]], -1)
    feat = verifier_features(gray, q, raw_xy, ref_xy, score, p_visible, hw.to(dev), cfg.refine.template)
    return _load_verifier(cfg.verifier)(feat)[..., 1].to(dev)


def warp_yx(yx: torch.Tensor, matrices: torch.Tensor) -> torch.Tensor:
    """(y, x) [B, T, Q, 2] through per-frame (x, y) matrices [B, T, 3, 3] -> (y, x) (`augment.warp_points`)."""
    return warp_points(yx.flip(-1), matrices[:, :, None]).flip(-1)


@dataclasses.dataclass
class TeacherView:
    tracks: torch.Tensor  # [B, T, Q, 2] (y, x) teacher pixels
    confident: torch.Tensor  # bool [B, T, Q]: confidently visible
    ignore: torch.Tensor  # bool [B, T, Q]: too uncertain to supervise visibility
    known: torch.Tensor  # bool [B, T, Q]: the teacher has made a prediction here
    p_visible: torch.Tensor | None = None  # [B, T, Q] the teacher's sigmoid(visibility logit)


def _confidence(tracks, logits, vis, cfg: PseudoLabelConfig, bin_size, bins_y: int | None = None):
    """(confident-visible, ignore). bin_size: model pixels per bin (y, x); bins_y: y logits (first)."""
    p = torch.sigmoid(vis.float())[..., 0]
    if cfg.use_certainty:
        scale = tracks.new_tensor(bin_size)
        cert = tracker_certainty(tracks / scale, logits, radius=cfg.certainty_radius, bins_y=bins_y)[..., 0]
        conf = p * cert > 0.5
        ignore = ((p >= cfg.ignore_low) & (p <= cfg.ignore_high)) | ((p > 0.5) & ~conf)
    else:
        conf = p > 0.5
        ignore = (p >= cfg.ignore_low) & (p <= cfg.ignore_high)
    return conf, ignore


def _reverse(video: torch.Tensor, queries: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    t = video.shape[1]
    return video.flip(1), torch.cat([t - 1 - queries[..., :1], queries[..., 1:]], -1)


@torch.no_grad()
def run_teacher(teacher: TeacherFn, video: torch.Tensor, queries: torch.Tensor, cfg: PseudoLabelConfig,
                bin_size=(1.0, 1.0), bins_y: int | None = None) -> TeacherView:
    t = video.shape[1]
    tracks, logits, vis = teacher(video, queries)[:3]
    conf, ignore = _confidence(tracks, logits, vis, cfg, bin_size, bins_y)
    p_vis = torch.sigmoid(vis.float())[..., 0]
    frames = torch.arange(t, device=video.device)[None, :, None]
    known = (frames >= queries[..., 0].round().long()[:, None, :]).expand_as(conf).clone()
    if cfg.reverse_teacher:
        rv, rq = _reverse(video, queries)
        r_tracks, r_logits, r_vis = teacher(rv, rq)[:3]
        r_conf, r_ignore = _confidence(r_tracks, r_logits, r_vis, cfg, bin_size, bins_y)
        before = ~known
        tracks = torch.where(before[..., None], r_tracks.flip(1), tracks)
        conf = torch.where(before, r_conf.flip(1), conf)
        ignore = torch.where(before, r_ignore.flip(1), ignore)
        p_vis = torch.where(before, torch.sigmoid(r_vis.float())[..., 0].flip(1), p_vis)
        known = torch.ones_like(known)
    return TeacherView(tracks.float(), conf, ignore, known, p_vis)


def _pick_student_frames(cand: torch.Tensor, tq: torch.Tensor, p_same: float, gen: torch.Generator) -> torch.Tensor:
    """t_s [B, Q]: the teacher query frame with prob p_same (when a candidate), else a random candidate."""
    b, t, q = cand.shape
    score = torch.where(cand, torch.rand(b, t, q, generator=gen).to(cand.device), torch.full_like(cand, -1.0, dtype=torch.float32))
    random_pick = score.argmax(1)
    at_query = cand.gather(1, tq[:, None, :].clamp(0, t - 1))[:, 0]
    same = (torch.rand(b, q, generator=gen).to(cand.device) < p_same) & at_query
    return torch.where(same, tq, random_pick)


@dataclasses.dataclass
class PseudoLabels:
    query_points: torch.Tensor  # [B, Q, 3] (t, y, x) student-view pixels
    targets: Targets  # in student-view pixels
    track_weight: torch.Tensor  # [B, Q]: 0 = dropped track
    stats: dict[str, float]
    raw_yx: torch.Tensor | None = None  # [B, T, Q, 2] the network's labels before refinement (student px)
    score: torch.Tensor | None = None  # [B, T, Q] a label's confidence: its match score (ZNCC), less FB / fb_max;
    # with pseudo_label.verifier the verifier's P(within 2 px)


@torch.no_grad()
def make_pseudo_labels(teacher: TeacherFn, teacher_video: torch.Tensor, matrices: torch.Tensor,
                       student_size: tuple[int, int], num_queries: int, cfg: PseudoLabelConfig,
                       gen: torch.Generator, bin_size=(1.0, 1.0), clip_weight: torch.Tensor | None = None,
                       bins_y: int | None = None, frame_valid: torch.Tensor | None = None,
                       refine_frames: torch.Tensor | None = None, refine_hw: torch.Tensor | None = None) -> PseudoLabels:
    """Teacher queries -> teacher tracks (refined on the full-resolution frames with `cfg.refine`) -> student
    queries and targets in the student's view.

    frame_valid [B, T] (bool): padded frames are never a student query frame and never supervised.
    refine_frames [B, T, H, W] uint8 gray, refine_hw [B, 2]: the clean frames the refinement matches on."""
    b, t, h, w, _ = teacher_video.shape
    dev = teacher_video.device
    q_teacher = sample_queries(b, t, num_queries, (h, w), cfg, gen, teacher_video).to(dev)
    tv = run_teacher(teacher, teacher_video, q_teacher, cfg, bin_size, bins_y)
    raw_s = score = None
    good = torch.ones_like(tv.confident)
    refine_stats: dict[str, float] = {}
    if cfg.refine.enabled:
        if refine_frames is None or refine_hw is None:
            raise ValueError("pseudo_label.refine.kind=zncc needs the full-resolution frames of the real stream "
                             "(RealBatch.refine_frames); they are fed when the trainer's feed is built with it")
        raw_s, raw_tracks = warp_yx(tv.tracks, matrices), tv.tracks
        refined, score = refine_model_tracks(refine_frames, refine_hw, tv.tracks, q_teacher, (h, w), cfg.refine)
        chain_score = score
        moved = ((refined - tv.tracks) / refined.new_tensor(bin_size)).norm(dim=-1)
        # a refined point past the frame's edge (refine.min_overlap) is out of the clip: an occluded label
        tv = dataclasses.replace(tv, tracks=refined, confident=tv.confident & inside_view(refined.flip(-1), (h, w)))
        labels = tv.confident & tv.known
        if cfg.score_filter:
            good = score >= cfg.frame_min_score
            mean = (score * labels).sum(1) / labels.sum(1).clamp_min(1)
            good = good & (mean >= cfg.track_min_score)[:, None, :]
        if cfg.fb_max > 0:
            fb = _fb_distance(refine_frames, refine_hw, tv.tracks, q_teacher, labels & (score >= cfg.frame_min_score),
                              (h, w), cfg.refine)
            if cfg.score_filter:
                good = good & (fb <= cfg.fb_max)
            refine_stats["refine_fb_px"] = (fb * labels).sum().item() / max(labels.sum().item(), 1)
        if cfg.verifier:
            p_ref = _verify(cfg, refine_frames, refine_hw, raw_tracks, refined, chain_score, tv.p_visible, q_teacher,
                            (h, w))
            if cfg.score_filter:
                good = good & (p_ref >= cfg.verifier_min)
            refine_stats["verifier_p"] = (p_ref * labels).sum().item() / max(labels.sum().item(), 1)
        refine_stats |= {"refine_score": (score * labels).sum().item() / max(labels.sum().item(), 1),
                        "refine_moved_bins": (moved * labels).sum().item() / max(labels.sum().item(), 1),
                        "refine_good_rate": (good & labels).sum().item() / max(labels.sum().item(), 1)}
        if cfg.verifier:
            score = p_ref  # the label's confidence
        elif cfg.fb_max > 0:
            score = score - fb / cfg.fb_max
    yx_s = warp_yx(tv.tracks, matrices)
    inside = inside_view(yx_s.flip(-1), student_size, margin=cfg.margin)  # the one border rule; NaN is outside
    valid = torch.ones(b, t, dtype=torch.bool, device=dev) if frame_valid is None else frame_valid.to(dev).bool()
    cand = tv.confident & inside & tv.known & valid[:, :, None] & good
    tq = q_teacher[..., 0].round().long()
    t_s = _pick_student_frames(cand, tq, cfg.p_same_query, gen)
    has_cand = cand.any(1)
    idx = t_s[:, None, :, None].expand(b, 1, num_queries, 2)
    q_yx_student = yx_s.gather(1, idx)[:, 0]
    q_yx_teacher = tv.tracks.gather(1, idx)[:, 0]

    keep = has_cand & torch.isfinite(q_yx_student).all(-1)
    q_yx_student = torch.nan_to_num(q_yx_student).clamp(min=0.0)  # dropped tracks still need a sane query
    q_yx_teacher = torch.nan_to_num(q_yx_teacher).clamp(min=0.0)
    cycle_checked = torch.zeros_like(keep)
    if cfg.cycle_filter:  # the passes run whatever the data says: under FSDP a teacher call is a collective
        # Re-query the teacher at (t_s, its own track) and run towards the original query frame:
        # on the reversed clip when t_s > t_q, forwards when t_s < t_q (only with reverse_teacher).
        requery = torch.cat([t_s[..., None].float(), q_yx_teacher], -1)
        back = torch.zeros(b, num_queries, 2, device=dev)
        back_conf = torch.zeros(b, num_queries, dtype=torch.bool, device=dev)
        later = t_s > tq
        rv, rq = _reverse(teacher_video, requery)
        rt, rl, rvis = teacher(rv, rq)[:3]
        rc, _ = _confidence(rt, rl, rvis, cfg, bin_size, bins_y)
        at = (t - 1 - tq).clamp(0, t - 1)
        back = torch.where(later[..., None], rt.gather(1, at[:, None, :, None].expand(b, 1, num_queries, 2))[:, 0], back)
        back_conf = torch.where(later, rc.gather(1, at[:, None, :])[:, 0], back_conf)
        earlier = t_s < tq
        if cfg.reverse_teacher:  # only then can a student query precede the teacher's
            ft, fl, fvis = teacher(teacher_video, requery)[:3]
            fc, _ = _confidence(ft, fl, fvis, cfg, bin_size, bins_y)
            at = tq.clamp(0, t - 1)
            back = torch.where(earlier[..., None], ft.gather(1, at[:, None, :, None].expand(b, 1, num_queries, 2))[:, 0], back)
            back_conf = torch.where(earlier, fc.gather(1, at[:, None, :])[:, 0], back_conf)
        moved = t_s != tq
        dist = ((back - q_teacher[..., 1:]) / back.new_tensor(bin_size)).norm(dim=-1)
        ok = back_conf & (dist < cfg.cycle_threshold)
        keep &= ~moved | ok
        cycle_checked = moved & has_cand

    frames = torch.arange(t, device=dev)[None, :, None]
    after = frames >= t_s[:, None, :]
    vis_target = tv.confident & inside & after
    coord_mask = (vis_target & (frames > t_s[:, None, :]) & ~tv.ignore & good).float()
    vis_mask = (~after | (tv.known & ~tv.ignore & (good | ~tv.confident))).float()
    coord_mask = coord_mask * valid[:, :, None]
    vis_mask = vis_mask * valid[:, :, None]
    weight = keep.float()
    if clip_weight is not None:
        weight = weight * clip_weight.to(weight.dtype)[:, None]
    targets = Targets(yx=yx_s, visible=vis_target.float(), coord_mask=coord_mask * weight[:, None, :],
                      vis_mask=vis_mask * weight[:, None, :])
    stats = {
        "keep_rate": weight.mean().item(),
        "cycle_reject_rate": ((cycle_checked & ~keep).sum() / cycle_checked.sum().clamp_min(1)).item(),
        "teacher_visible": tv.confident.float().mean().item(),
        **refine_stats,
    }
    queries = torch.cat([t_s[..., None].float(), q_yx_student], -1)
    return PseudoLabels(queries, targets, weight, stats, raw_s, score)
