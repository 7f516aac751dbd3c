"""The refinement in its callers' terms: the trainer's model pixels (`refine_model_tracks`), and a tracker's input
pixels of any frame size, offline clips and online sessions; the Lucas-Kanade candidate applied where asked."""

from __future__ import annotations

import numpy as np
import torch

from model.refine.choice import choose_lk
from model.refine.config import RefineConfig
from model.refine.views import refine_size, refine_view, smooth
from model.refine.zncc import ZnccChain, refine_tracks


class Refiner:
    """The refinement in input pixels, for `model.Tracker`: offline clips and an online session's frames.

    Frames are RGB uint8 of any size; points (t, x, y) / (x, y) pixels of those frames. The matcher works on
    the frames resized to `cfg.size` on the long side (never up)."""

    def __init__(self, cfg: RefineConfig, device=None):
        self.cfg, self.device = cfg, device

    def _scale(self, src_hw) -> torch.Tensor:
        """(sx, sy): input pixels -> the pixels of the frames the matcher reads."""
        hw = refine_size(src_hw, self.cfg.size)
        return torch.tensor([hw[1] / src_hw[1], hw[0] / src_hw[0]], dtype=torch.float32, device=self.device)

    def offline(self, frames: np.ndarray, tracks_xy: np.ndarray, queries_txy: np.ndarray):
        """frames [T, H, W, 3], tracks [Q, T, 2], queries [Q, 3] -> (tracks [Q, T, 2], score [Q, T])."""
        s = self._scale(frames.shape[1:3])
        gray = torch.from_numpy(refine_view(frames, self.cfg.size)).float().to(self.device)
        xy = torch.as_tensor(tracks_xy, dtype=torch.float32, device=self.device).transpose(0, 1) * s
        q = torch.as_tensor(queries_txy, dtype=torch.float32, device=self.device)
        q = torch.cat([q[:, :1], q[:, 1:] * s], -1)
        out, score = refine_tracks(gray[None], xy[None], q[None], self.cfg)
        if self.cfg.candidates == "lk":
            out, score, _ = choose_lk(smooth(gray, self.cfg.smooth)[None], out, score, q[None], self.cfg.template)
        return (out[0] / s).transpose(0, 1).cpu().numpy(), score[0].transpose(0, 1).cpu().numpy()

    def session(self) -> "OnlineRefiner":
        if self.cfg.candidates != "none":
            raise ValueError(f"refine.candidates={self.cfg.candidates!r} runs offline only (Tracker.track(online=False))")
        return OnlineRefiner(self)


class OnlineRefiner:
    """The refinement of an online session: templates kept per track id, taken at each track's query frame
    (also for tracks added mid-stream), dropped with the track. Causal: frames before a track's query frame
    keep the network's points (score nan); from it on it equals `Refiner.offline` exactly."""

    def __init__(self, refiner: Refiner):
        self.refiner, self.cfg = refiner, refiner.cfg
        self.chain: ZnccChain | None = None
        self.ids: list[int] = []  # the chain's tracks, in chain order
        self.pending: dict[int, np.ndarray] = {}  # id -> (t, x, y) input px, until its query frame

    def add(self, ids, points_txy) -> None:
        for i, p in zip(np.atleast_1d(ids), np.asarray(points_txy, np.float32).reshape(-1, 3)):
            self.pending[int(i)] = p

    def remove(self, ids) -> None:
        gone = {int(i) for i in np.atleast_1d(ids)}
        for i in gone:
            self.pending.pop(i, None)
        if self.chain is not None and gone & set(self.ids):
            keep = [k for k, i in enumerate(self.ids) if i not in gone]
            self.chain.select(torch.tensor(keep, dtype=torch.long))
            self.ids = [self.ids[k] for k in keep]

    def step(self, t: int, frame: np.ndarray, ids: np.ndarray, xy: np.ndarray):
        """Frame t (RGB [H, W, 3]) and the network's points xy [Q, 2] of the tracks ids [Q] -> (xy, score)."""
        s = self.refiner._scale(frame.shape[:2])
        dev = self.refiner.device
        gray = smooth(torch.from_numpy(refine_view(frame[None], self.cfg.size)).to(dev), self.cfg.smooth)
        if self.chain is None:
            self.chain = ZnccChain(self.cfg, 1, 0, dev)
        net = torch.as_tensor(xy, dtype=torch.float32, device=dev) * s
        col = {int(i): k for k, i in enumerate(ids)}
        out, score = net.clone(), torch.full((len(ids),), float("nan"), device=dev)
        if self.ids:
            rows = torch.tensor([col[i] for i in self.ids], dtype=torch.long, device=dev)
            pts, sc = self.chain.step(gray, net[rows][None])
            out[rows], score[rows] = pts[0], sc[0]
        new = [i for i, p in self.pending.items() if int(round(float(p[0]))) == t and i in col]
        if new:
            q = torch.tensor(np.stack([self.pending.pop(i)[1:] for i in new]), device=dev) * s
            rows = torch.tensor([col[i] for i in new], dtype=torch.long, device=dev)
            self.chain.extend(gray, q[None])
            self.chain.prev_net[0, -len(new):] = net[rows]
            self.ids += new
            out[rows], score[rows] = q, 1.0
        return (out / s).cpu().numpy(), score.cpu().numpy()


def _frame_xy(frames_hw: torch.Tensor, tracks_yx: torch.Tensor, model_hw: tuple[int, int]):
    """(scale [B, 2] (sx, sy) per clip, tracks (x, y) [B, T, Q, 2] in pixels of each clip's frames) from (y, x)
    model pixels."""
    hw = frames_hw.to(tracks_yx.device, torch.float32)
    scale = torch.stack([hw[:, 1] / model_hw[1], hw[:, 0] / model_hw[0]], -1)
    return scale, tracks_yx.float().flip(-1) * scale[:, None, None]


def refine_model_tracks(frames: torch.Tensor, frames_hw: torch.Tensor, tracks_yx: torch.Tensor,
                        queries_tyx: torch.Tensor, model_hw: tuple[int, int], cfg: RefineConfig):
    """`refine_tracks` for tracks in the model's convention: (y, x) model pixels [B, T, Q, 2] and queries
    (t, y, x) [B, Q, 3] of the model-size frames, refined on frames [B, T, H, W] (each clip's real size
    frames_hw [B, 2], the full frame resized) -> ((y, x) model pixels, score [B, T, Q])."""
    dev = tracks_yx.device
    scale, xy = _frame_xy(frames_hw, tracks_yx, model_hw)
    q = torch.cat([queries_tyx[..., :1].float(), queries_tyx[..., 1:].float().flip(-1) * scale[:, None]], -1)
    out, score = refine_tracks(frames.to(dev), xy, q, cfg, valid_hw=frames_hw.to(dev))
    if cfg.candidates == "lk":
        out, score, _ = choose_lk(frames.to(dev).float(), out, score, q, cfg.template)
    return (out / scale[:, None, None]).flip(-1), score


def forward_backward(frames: torch.Tensor, frames_hw: torch.Tensor, tracks_yx: torch.Tensor, start: torch.Tensor,
                     model_hw: tuple[int, int], cfg: RefineConfig) -> torch.Tensor:
    """The forward-backward check of refined tracks at full resolution: from each track's `start` frame [B, Q]
    (its last trusted label), a chain runs back over the clip (and on after it) with its template taken at the
    track's point there, guided by the track itself. Returns the chain's distance to the track [B, T, Q] in
    pixels of the frames (0 at the start frame, and where the chain loses its match and keeps the guide's point).
    A track that drifted onto a look-alike patch comes back somewhere else than where it began.

    frames [B, T, H, W] and frames_hw as `refine_model_tracks`; tracks (y, x) model pixels [B, T, Q, 2]."""
    dev = tracks_yx.device
    _, xy = _frame_xy(frames_hw, tracks_yx, model_hw)
    s = start.to(dev).long().clamp(0, xy.shape[1] - 1)
    at = xy.gather(1, s[:, None, :, None].expand(-1, 1, -1, 2))[:, 0]
    back, _ = refine_tracks(frames.to(dev), xy, torch.cat([s[..., None].float(), at], -1), cfg, valid_hw=frames_hw.to(dev))
    return (back - xy).norm(dim=-1)
