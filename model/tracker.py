"""A tracker for people: frames of any size in, tracks in input pixels out.

User convention (documented in the README): queries are (t, x, y) in input pixels, raster
coordinates (pixel i spans [i, i+1), so the centre of the top-left pixel is (0.5, 0.5)).
Outputs are tracks [Q, T, 2] as (x, y) input pixels and visibility [Q, T]. Internally the
frames are resized to the model resolution and coordinates are scaled (raster scaling:
x_model = x * W_model / W_input), the model's (t, y, x) / (y, x) order is handled here.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Iterable, Iterator

import cv2
import numpy as np
import torch

from model.heads import tracker_certainty
from model.tapnext import TAPNext


@dataclasses.dataclass
class TrackResult:
    tracks: np.ndarray  # float32 [Q, T, 2] (x, y) input pixels
    visible: np.ndarray  # bool [Q, T]
    visible_prob: np.ndarray  # float32 [Q, T]: sigmoid(visibility logit) (x certainty when used)
    size: tuple[int, int]  # input (height, width)


def iter_video_frames(path: str | Path) -> Iterator[np.ndarray]:
    """RGB uint8 frames of a video file, decoded one at a time (constant memory)."""
    import av

    try:
        container = av.open(str(path))
    except Exception as e:
        raise ValueError(f"{path}: cannot open video ({type(e).__name__}: {e})") from None
    with container:
        stream = container.streams.video[0]
        for frame in container.decode(stream):
            # single-threaded swscale: its thread pool deadlocks in processes forked after a conversion
            yield frame.reformat(format="rgb24", threads=1).to_ndarray()


def grid_points(size: tuple[int, int], n: int, t: float = 0.0, margin: float = 0.0) -> np.ndarray:
    """n x n grid of (t, x, y) points over an image of `size` (height, width), pixel-centred cells."""
    h, w = size
    ys = margin + (np.arange(n) + 0.5) * (h - 2 * margin) / n
    xs = margin + (np.arange(n) + 0.5) * (w - 2 * margin) / n
    yy, xx = np.meshgrid(ys, xs, indexing="ij")
    return np.stack([np.full(n * n, t), xx.ravel(), yy.ravel()], -1).astype(np.float32)


class Tracker:
    """Online (frame by frame, constant memory) or offline TAPNext tracking in input pixels.

    support_grid: n adds an n x n grid of support points at frame 0, tracked jointly and
    dropped from the output (method.md §G.2). use_certainty applies the §A.8 rule.
    compile: online frames run through `torch.compile(model)` (fused kernels for the
    overhead-bound per-frame step; the first frames pay the compile time, see bench/RESULTS.md).
    """

    def __init__(self, model: TAPNext, device: str | torch.device = "cpu", use_certainty: bool = False,
                 certainty_radius: int = 8, support_grid: int = 0, autocast_dtype: torch.dtype | None = None,
                 compile: bool = False):
        self.model = model.to(device).eval()
        # the per-frame step is a fixed-shape graph; `step` (a Python int) becomes dynamic on recompile
        self._frame_model = torch.compile(self.model) if compile else self.model
        self.device = torch.device(device)
        self.use_certainty = use_certainty
        self.certainty_radius = certainty_radius
        self.support_grid = support_grid
        self.autocast_dtype = autocast_dtype

    # ------------------------------------------------------------------ helpers
    def _prep(self, frame: np.ndarray) -> torch.Tensor:
        if frame.ndim != 3 or frame.shape[-1] != 3 or frame.dtype != np.uint8:
            raise ValueError(f"frames must be uint8 HxWx3 RGB, got {frame.dtype} {frame.shape}")
        mh, mw = self.model.image_size
        if frame.shape[:2] != (mh, mw):  # the rule of bootstap.data.tapvid.resize_video (eval, training)
            interp = cv2.INTER_AREA if frame.shape[0] >= mh and frame.shape[1] >= mw else cv2.INTER_LINEAR
            frame = cv2.resize(frame, (mw, mh), interpolation=interp)
        return torch.from_numpy(frame).to(self.device).float().div_(127.5).sub_(1.0)

    def _model_queries(self, queries_txy: np.ndarray, size: tuple[int, int]) -> torch.Tensor:
        q = np.asarray(queries_txy, np.float32).reshape(-1, 3)
        if not np.all(np.isfinite(q)):
            raise ValueError("queries contain non-finite values")
        if np.any(q[:, 0] != np.round(q[:, 0])) or np.any(q[:, 0] < 0):
            raise ValueError("query times must be non-negative integers (frame indices)")
        h, w = size
        mh, mw = self.model.image_size
        if self.support_grid:
            q = np.concatenate([q, grid_points(size, self.support_grid)], 0)
        tyx = np.stack([q[:, 0], q[:, 2] * mh / h, q[:, 1] * mw / w], -1)
        return torch.from_numpy(tyx)[None].to(self.device)

    def _step(self, frames: torch.Tensor, queries: torch.Tensor | None, state, online: bool = False):
        model = self._frame_model if online else self.model
        with torch.inference_mode(), torch.autocast(self.device.type, dtype=self.autocast_dtype or torch.bfloat16,
                                                    enabled=self.autocast_dtype is not None):
            tracks, logits, vis, state = model(frames[None], queries, state)
            prob = torch.sigmoid(vis.float())[..., 0]
            if self.use_certainty:  # the certainty window lives in coordinate-head bins
                bins = tracks / tracks.new_tensor(self.model.bin_size)
                prob = prob * tracker_certainty(bins, logits, self.certainty_radius, self.model.num_bins[0])[..., 0]
        return tracks[0], prob[0], state

    def _finish(self, tracks_yx: list[torch.Tensor], probs: list[torch.Tensor], n: int,
                size: tuple[int, int]) -> TrackResult:
        h, w = size
        mh, mw = self.model.image_size
        yx = torch.cat(tracks_yx, 0).float().cpu().numpy()[:, :n]  # [T, Q, 2]
        prob = torch.cat(probs, 0).float().cpu().numpy()[:, :n]
        xy = np.stack([yx[..., 1] * w / mw, yx[..., 0] * h / mh], -1).transpose(1, 0, 2)
        p = prob.T.astype(np.float32)
        return TrackResult(tracks=xy.astype(np.float32), visible=p > 0.5, visible_prob=p, size=size)

    # ------------------------------------------------------------------ API
    def track(self, video: np.ndarray | str | Path | Iterable[np.ndarray], queries: np.ndarray,
              online: bool = True) -> TrackResult:
        """Track `queries` (t, x, y input pixels) through `video` (frames, array or file path)."""
        if isinstance(video, (str, Path)):
            video = iter_video_frames(video)
        n = int(np.asarray(queries).reshape(-1, 3).shape[0])
        if not online:
            frames = np.asarray(list(video) if not isinstance(video, np.ndarray) else video)
            if frames.ndim != 4:
                raise ValueError(f"video must be [T,H,W,3], got shape {frames.shape}")
            size = frames.shape[1:3]
            q = self._model_queries(queries, size)
            if q[0, :, 0].max().item() >= len(frames):
                raise ValueError(f"a query time is past the last frame ({len(frames)} frames)")
            batch = torch.stack([self._prep(f) for f in frames])
            tracks, prob, _ = self._step(batch, q, None)
            return self._finish([tracks], [prob], n, size)
        state, size, q = None, None, None
        out_t, out_p = [], []
        for frame in video:
            if state is None:
                size = frame.shape[:2]
                q = self._model_queries(queries, size)
            elif frame.shape[:2] != size:
                raise ValueError(f"frame size changed from {size} to {frame.shape[:2]}")
            tracks, prob, state = self._step(self._prep(frame)[None], q if state is None else None, state, online=True)
            out_t.append(tracks)
            out_p.append(prob)
        if state is None:
            raise ValueError("video has no frames")
        return self._finish(out_t, out_p, n, size)
