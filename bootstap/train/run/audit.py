"""The pseudo-label audit: how good the teacher's labels are, when the real stream has hidden ground truth.

A log made from real frames under known camera paths (`scripts/make_ego_mcap.py`) carries a sidecar,
`<log>.truth.npz` (`Truth`): per camera topic the homographies H_t that take the scene plane to frame t,
so the exact track of any point is known: p_t = H_t H_s^-1 p_s. The trainer never reads it for a loss.
With `data.audit` set, every eval period runs the run's own pseudo-labelling (teacher queries, filters,
the student's view) on fixed clips of those logs and logs, under `audit/*` (px at 256², as the benchmark):

    kept_median_px, kept_within4      the teacher's labels on the tracks the filters kept
    dropped_median_px, dropped_within4  ... and on those they dropped
    teacher_median_px, student_median_px, student_within4   every track: the teacher's label against the
                                      student's prediction on its own view (is the teacher ahead?)
    static_median_px, static_within4  the query point held still, for scale
    keep_rate                         the share of tracks kept
    with pseudo_label.refine (the teacher's tracks refined on the full-resolution frames):
    raw_median_px, raw_within4        the network's labels before the refinement, on the same frames
    frame_keep_rate                   the share of labelled frames that supervise (track and score filters)
    score_spearman                    rank correlation of the match score with the refined label's error

Errors are over the frames a label supervises (after the student's query frame, called visible by the
teacher, inside the view). The clips, views and queries are drawn once from `trainer.seed`, so the rows
compare across steps and runs.
"""

from __future__ import annotations

import dataclasses
import io
import logging
import os
from pathlib import Path

import numpy as np
import torch

from augment import AugmentConfig, ViewPipeline
from augment.affine import resize_matrix
from bootstap.train.feed.batches import prepare_real
from bootstap.train.pseudo_labels import PseudoLabelConfig, make_pseudo_labels
from model.files import AtomicFile
from model.frames import resize_frames, to_model_range
from model.refine import pad_views

log = logging.getLogger(__name__)
SUFFIX = ".truth.npz"


@dataclasses.dataclass
class Truth:
    """Hidden ground truth of a recorded log: per topic, plane -> frame homographies [T, 3, 3] (raster px)."""

    log: str  # the log's file name
    size: tuple[int, int]  # (H, W) of the logged frames
    topics: list[str]
    homographies: list[np.ndarray]

    @staticmethod
    def path_for(log_path: str | os.PathLike) -> Path:
        return Path(str(log_path) + SUFFIX)

    def save(self, path: str | os.PathLike) -> None:
        arrays = {f"homography_{i}": np.asarray(h, np.float64) for i, h in enumerate(self.homographies)}
        buf = io.BytesIO()
        np.savez(buf, log=np.array(self.log), size=np.array(self.size), topics=np.array(self.topics), **arrays)
        with AtomicFile(path) as f:
            f.write(buf.getvalue())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Truth":
        try:
            with np.load(path, allow_pickle=False) as z:
                topics = [str(t) for t in z["topics"]]
                homs = [z[f"homography_{i}"] for i in range(len(topics))]
                size = tuple(int(v) for v in z["size"])
                log_name = str(z["log"])
        except (OSError, KeyError, ValueError) as e:
            raise ValueError(f"data.audit: {path}: not a ground-truth sidecar ({e})") from None
        if any(h.ndim != 3 or h.shape[1:] != (3, 3) for h in homs):
            raise ValueError(f"data.audit: {path}: homographies must be [T, 3, 3]")
        return cls(log_name, size, topics, homs)

    def track(self, topic: int, frames: np.ndarray, t_query: np.ndarray, xy_query: np.ndarray) -> np.ndarray:
        """Exact (x, y) [N, len(frames), 2] of points (t_query [N], xy_query [N, 2], frame px) at `frames`."""
        h = self.homographies[topic]
        plane = np.einsum("nij,nj->ni", np.linalg.inv(h[t_query]), _hom(xy_query))
        out = np.einsum("tij,nj->nti", h[frames], plane)
        return out[..., :2] / out[..., 2:3]


def _hom(xy: np.ndarray) -> np.ndarray:
    return np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], -1)


@dataclasses.dataclass
class AuditClip:
    frames: np.ndarray  # uint8 [T, H, W, 3], as the real stream decodes them (max_side)
    truth: Truth
    topic: int
    start: int  # first message ordinal


def load_audit_clips(specs: list[str], clip_len: int, max_side: int | None, num_clips: int) -> list[AuditClip]:
    """`num_clips` fixed clips (evenly spread over the logs' topics and times) of the logs the sidecars name."""
    from bootstap.data.robot.mcap_reader import McapFile, build_indexes, read_frames

    truths = [(Path(s), Truth.load(s)) for s in specs]
    slots = [(p, tr, k) for p, tr in truths for k in range(len(tr.topics))]
    clips: list[AuditClip] = []
    for i in range(num_clips):
        path, tr, k = slots[i % len(slots)]
        rnd = i // len(slots)  # later rounds start later in the stream
        n = len(tr.homographies[k])
        if n < clip_len:
            raise ValueError(f"data.audit: {path}: topic {tr.topics[k]} has {n} frames, data.clip_len={clip_len}")
        span = n - clip_len
        per = max(1, -(-num_clips // len(slots)))
        start = int(round(span * (rnd + 0.5) / per)) if span else 0
        log_path = path.parent / tr.log
        if not log_path.is_file():
            raise ValueError(f"data.audit: {path}: its log {log_path} does not exist")
        with McapFile(log_path) as mf:
            index = build_indexes(mf, [tr.topics[k]])[tr.topics[k]]
            got = read_frames(mf, index, range(start, start + clip_len))
        frames = np.stack([got[o] for o in range(start, start + clip_len)])
        if max_side and max(frames.shape[1:3]) > max_side:  # as the real stream decodes them; the truth is in
            s = max_side / max(frames.shape[1:3])            # logged px and maps through the full-frame resize
            frames = resize_frames(frames, (int(round(frames.shape[1] * s)), int(round(frames.shape[2] * s))))
        clips.append(AuditClip(frames, tr, k, start))
    return clips


class PseudoLabelAudit:
    """Runs at every eval period: the run's pseudo-labelling on fixed clips, scored against the truth."""

    def __init__(self, clips: list[AuditClip], augment: AugmentConfig, pseudo_label: PseudoLabelConfig,
                 image_size: tuple[int, int], num_queries: int, seed: int):
        self.clips, self.cfg, self.num_queries = clips, pseudo_label, num_queries
        self.image_size = tuple(image_size)
        pipe = ViewPipeline(dataclasses.replace(augment, out_size=self.image_size))
        rng = np.random.default_rng([seed, 31337])
        side = pseudo_label.refine.size if pseudo_label.refine.enabled else 0
        self.items = [prepare_real(c.frames, self.image_size, pipe, rng, refine_side=side) for c in clips]
        self.seed = seed

    @torch.no_grad()
    def run(self, teacher: torch.nn.Module, student: torch.nn.Module) -> dict[str, float]:
        dev = next(teacher.parameters()).device
        bin_size = teacher.bin_size
        scale = 1.0 / np.array(bin_size, np.float64)  # model px -> bins (px at 256²), per (y, x)
        gen = torch.Generator().manual_seed(self.seed)
        was_training = student.training
        student.eval()
        kept, dropped, t_all, s_all, static, keep, raw, scores = [], [], [], [], [], [], [], []
        try:
            for clip, item in zip(self.clips, self.items):
                tv = to_model_range(item["teacher"][None], dev)
                sv = to_model_range(item["student"][None], dev)
                mats = torch.from_numpy(item["matrices"][None]).to(dev)
                frames, hw = pad_views([item["refine"]]) if "refine" in item else (None, None)
                pl = make_pseudo_labels(lambda v, q: teacher(v, q), tv, mats, self.image_size, self.num_queries,
                                        self.cfg, gen, bin_size, bins_y=teacher.num_bins[0],
                                        refine_frames=frames, refine_hw=hw)
                pred = student(sv, pl.query_points)[0]  # [1, T, Q, 2] (y, x) student px
                gt = self._truth_in_view(clip, item["matrices"], pl.query_points[0].cpu().numpy())  # [T, Q, 2] (y, x)
                t = gt.shape[0]
                ts = pl.query_points[0, :, 0].round().long().cpu().numpy()
                mask = (pl.targets.visible[0].cpu().numpy() > 0) & (np.arange(t)[:, None] > ts[None])
                h, w = self.image_size
                mask &= np.isfinite(gt).all(-1) & (gt[..., 0] >= 0) & (gt[..., 0] < h) & (gt[..., 1] >= 0) & (gt[..., 1] < w)
                label = pl.targets.yx[0].cpu().numpy()
                e_label = np.linalg.norm((label - gt) * scale, axis=-1)
                e_student = np.linalg.norm((pred[0].cpu().numpy() - gt) * scale, axis=-1)
                e_static = np.linalg.norm((pl.query_points[0, None, :, 1:].cpu().numpy() - gt) * scale, axis=-1)
                w_keep = pl.track_weight[0].cpu().numpy() > 0
                keep.append(w_keep.mean())
                supervised = pl.targets.coord_mask[0].cpu().numpy() > 0  # kept tracks, frames the filters pass
                kept.append(e_label[mask & supervised])
                dropped.append(e_label[mask & ~supervised])
                if pl.raw_yx is not None:
                    raw.append(np.linalg.norm((pl.raw_yx[0].cpu().numpy() - gt) * scale, axis=-1)[mask])
                    scores.append(pl.score[0].cpu().numpy()[mask])
                t_all.append(e_label[mask])
                s_all.append(e_student[mask])
                static.append(e_static[mask])
        finally:
            student.train(was_training)
        out = {"audit/keep_rate": float(np.mean(keep))}
        n_kept, n_all = sum(len(k) for k in kept), sum(len(k) for k in kept) + sum(len(d) for d in dropped)
        out["audit/frame_keep_rate"] = n_kept / n_all if n_all else float("nan")
        groups = [("kept", kept), ("dropped", dropped), ("teacher", t_all), ("student", s_all), ("static", static)]
        if raw:
            groups.append(("raw", raw))
            out["audit/score_spearman"] = spearman(np.concatenate(scores), np.concatenate(t_all))
        for name, errs in groups:
            e = np.concatenate(errs)
            out[f"audit/{name}_median_px"] = float(np.median(e)) if len(e) else float("nan")
            out[f"audit/{name}_within4"] = float((e < 4).mean()) if len(e) else float("nan")
            out[f"audit/{name}_frames"] = float(len(e))
        return out

    def _truth_in_view(self, clip: AuditClip, matrices: np.ndarray, queries: np.ndarray) -> np.ndarray:
        """Exact (y, x) [T, Q, 2] in student-view px of the tracks through the student's queries (t, y, x)."""
        t = len(clip.frames)
        mats = matrices.astype(np.float64)  # teacher raster -> student raster, per frame
        # teacher raster <- logged frame raster: the full-frame resize of the decoded clip, itself a resize
        r = resize_matrix(clip.truth.size, self.image_size)
        ts = queries[:, 0].round().astype(int)
        q_student = queries[:, [2, 1]]  # (x, y)
        q_teacher = np.einsum("nij,nj->ni", np.linalg.inv(mats[ts]), _hom(q_student))
        q_teacher = q_teacher[:, :2] / q_teacher[:, 2:3]
        q_log = np.einsum("ij,nj->ni", np.linalg.inv(r), _hom(q_teacher))[:, :2]
        frames = np.arange(t) + clip.start
        xy_log = clip.truth.track(clip.topic, frames, ts + clip.start, q_log)  # [Q, T, 2]
        xy_teacher = np.einsum("ij,ntj->nti", r, _hom(xy_log))
        xy_view = np.einsum("tij,ntj->nti", mats, xy_teacher)
        xy_view = xy_view[..., :2] / xy_view[..., 2:3]
        return xy_view.transpose(1, 0, 2)[..., ::-1]


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation (ties get their mean rank); nan for fewer than 3 pairs."""
    if len(a) < 3:
        return float("nan")

    def ranks(x):
        order = np.argsort(x, kind="stable")
        r = np.empty(len(x))
        r[order] = np.arange(len(x))
        _, inv, counts = np.unique(x, return_inverse=True, return_counts=True)
        sums = np.bincount(inv, weights=r)
        return sums[inv] / counts[inv]

    ra, rb = ranks(np.asarray(a, np.float64)), ranks(np.asarray(b, np.float64))
    ra, rb = ra - ra.mean(), rb - rb.mean()
    den = np.sqrt((ra * ra).sum() * (rb * rb).sum())
    return float((ra * rb).sum() / den) if den > 0 else float("nan")


def build_audit(cfg, image_size) -> PseudoLabelAudit | None:
    """The audit of `data.audit` (sidecar files), or None when it is empty."""
    d = cfg.data
    if not d.audit:
        return None
    clips = load_audit_clips(list(d.audit), d.clip_len, d.max_side, d.audit_clips)
    log.info("pseudo-label audit: %d clips of %d frames from %s", len(clips), d.clip_len, ", ".join(d.audit))
    return PseudoLabelAudit(clips, cfg.augment, cfg.pseudo_label, image_size, d.num_queries, cfg.trainer.seed)
