"""More than one candidate per frame: Lucas-Kanade's track beside the refined one, the better match kept.

`RefineConfig.candidates="lk"`: pyramidal Lucas-Kanade (OpenCV), chained frame to frame from each query point
on the same clean frames the matcher reads, is a second candidate. Each frame keeps whichever candidate's patch
matches the query's template better (ZNCC, the refinement's own score); frames before a query's frame keep the
refined point (Lucas-Kanade runs forwards only). Measured in docs/results.md §5.
"""

from __future__ import annotations

import numpy as np
import torch

from model.refine.zncc import _grid, _normalize, _sample

LK = dict(winSize=(21, 21), maxLevel=2)


def lk_tracks(gray: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Lucas-Kanade tracks [T, Q, 2] (x, y raster) forwards from queries (t, x, y) [Q, 3] in gray uint8 [T, H, W];
    frames before a query's frame hold its query point; a point LK loses keeps its last position."""
    import cv2

    t_q = queries[:, 0].round().astype(int)
    pos = queries[:, 1:].astype(np.float32) - 0.5  # cv2 puts pixel centres at integers
    out = np.repeat(pos[None], len(gray), 0)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01)
    for t in range(max(0, int(t_q.min(initial=len(gray)))), len(gray) - 1):
        act = np.flatnonzero(t_q <= t)
        if not len(act):
            continue
        moved, ok, _ = cv2.calcOpticalFlowPyrLK(gray[t], gray[t + 1], pos[act].reshape(-1, 1, 2), None,
                                                criteria=criteria, **LK)
        ok = ok.reshape(-1).astype(bool) & np.isfinite(moved.reshape(-1, 2)).all(1)
        pos[act] = np.where(ok[:, None], moved.reshape(-1, 2), pos[act])
        out[t + 1, act] = pos[act]
    return out + 0.5


def template_scores(gray: torch.Tensor, points: torch.Tensor, queries: torch.Tensor, template: int) -> torch.Tensor:
    """ZNCC [B, T, Q] of the patches at points [B, T, Q, 2] against each query's template (queries (t, x, y)
    [B, Q, 3]), in gray frames [B, T, H, W]."""
    b, t = gray.shape[:2]
    off = _grid(template, gray.device)
    tq = queries[..., 0].round().long().clamp(0, t - 1)
    first = gray[torch.arange(b, device=gray.device)[:, None], tq]  # [B, Q, H, W]: each query's frame
    q = queries.shape[1]
    tmpl, _ = _normalize(_sample(first.reshape(b * q, *gray.shape[2:]), queries[..., 1:].reshape(b * q, 1, 2), off))
    tmpl = tmpl.reshape(b, q, -1)
    z, _ = _normalize(_sample(gray.reshape(b * t, *gray.shape[2:]), points.reshape(b * t, q, 2), off))
    return (z.reshape(b, t, q, -1) * tmpl[:, None]).sum(-1)


def choose_lk(gray: torch.Tensor, tracks: torch.Tensor, score: torch.Tensor, queries: torch.Tensor, template: int):
    """Refined tracks [B, T, Q, 2] and scores [B, T, Q] with Lucas-Kanade's point taken where it matches better."""
    g8 = gray.clamp(0, 255).round().to(torch.uint8).cpu().numpy()
    lk = torch.from_numpy(np.stack([lk_tracks(g8[i], queries[i].cpu().numpy()) for i in range(len(g8))])).to(tracks)
    s_lk = template_scores(gray.float(), lk, queries.float(), template)
    t = gray.shape[1]
    after = torch.arange(t, device=tracks.device)[None, :, None] > queries[..., 0].round()[:, None, :]
    take = after & (s_lk > score)
    return torch.where(take[..., None], lk, tracks), torch.where(take, s_lk, score), take
