"""Teacher-vs-student panel: teacher tracks on the clean clip beside student tracks on its view."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from bootstap.evaluation.viz import contact_sheet, draw_tracks, write_png
from bootstap.runtime.sharding import unwrap
from bootstap.train.feed.batch_types import Batch
from bootstap.train.pseudo_labels import warp_yx
from model.frames import from_model_range


@torch.no_grad()
def render_panel(teacher, student, batch: Batch, grid: int = 6) -> np.ndarray | None:
    """RGB image: top row teacher on the clean clip, bottom row student on the augmented view
    (real stream), or the student on a synthetic clip when there is no real stream."""
    core = unwrap(student)
    was_training = core.training
    core.eval()
    try:
        if batch.real is not None:
            r = batch.real
            video_t, video_s, m = r.teacher_video[:1], r.student_video[:1], r.matrices[:1]
            h, w = video_t.shape[2:4]
            ys, xs = np.meshgrid((np.arange(grid) + 0.5) * h / grid, (np.arange(grid) + 0.5) * w / grid, indexing="ij")
            q = torch.tensor(np.stack([np.zeros(grid * grid), ys.ravel(), xs.ravel()], -1), dtype=torch.float32)[None]
            q = q.to(video_t.device)
            t_tracks, _, t_vis = teacher(video_t, q)[:3]
            q_s = torch.cat([q[..., :1], warp_yx(q[:, None, :, 1:], m[:, :1])[:, 0]], -1)
            s_tracks, _, s_vis = core(video_s, q_s)[:3]
            rows = [(video_t, t_tracks, t_vis), (video_s, s_tracks, s_vis)]
        elif batch.syn is not None:
            s = batch.syn
            s_tracks, _, s_vis = core(s.video[:1], s.query_points[:1])[:3]
            gt = s.tracks_yx[:1]
            rows = [(s.video[:1], gt, s.visible[:1, ..., None].float() * 2 - 1), (s.video[:1], s_tracks, s_vis)]
        else:
            return None
        sheets = []
        for video, tracks, vis in rows:
            frames = from_model_range(video[0])
            xy = tracks[0].flip(-1).permute(1, 0, 2).cpu().numpy()  # [Q, T, 2] (x, y)
            visible = (vis[0, ..., 0] > 0).T.cpu().numpy()
            sheets.append(contact_sheet(draw_tracks(frames, xy, visible), n=4, cols=4, width=160))
        return np.concatenate(sheets, 0)
    finally:
        core.train(was_training)


def write_panel(path: Path, teacher, student, batch: Batch, logger=None, step: int = 0) -> None:
    image = render_panel(teacher, student, batch)
    if image is None:
        return
    write_png(path, image)
    if logger is not None:
        logger.add_image("panel/teacher_top_student_bottom", image, step)
