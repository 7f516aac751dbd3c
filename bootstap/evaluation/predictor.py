"""A TAPNext as a `Predictor` (the contract of `bootstap.evaluation.baselines`), for evaluation.

    predict = model_predictor(model)
    tracks, visible = predict(video_uint8, queries_tyx)   # [Q,T,2] (x, y), [Q,T], pixels of `video`

What the adapter does (method.md §B, raster pixels throughout):

- frames of any size are resized to `model.image_size` (cv2 INTER_AREA when shrinking both
  sides, INTER_LINEAR otherwise) and scaled to [-1, 1];
- queries (t, y, x) in pixels of the given video become model pixels by raster scaling
  (y · H_model / H, x · W_model / W);
- the model's (y, x) tracks are flipped to (x, y) and scaled back the same way;
- visible = visibility logit > 0, or with `use_certainty` sigmoid(logit) · certainty > 0.5 (§A.8);
  the certainty window (radius 8) is measured in coordinate-head bins, i.e. 256-space pixels,
  whatever the model size.

The whole clip goes through the model in one offline call (online and offline are equal, §A.9).
A DDP wrapper is looked through: the inner module is called, so evaluating on one rank issues no
collective.
`batch_queries` splits the queries into groups tracked in separate calls to bound memory; this
changes the numbers a little, since point tokens attend to each other within a frame. The model is
switched to eval mode for the call and put back in its previous mode afterwards.
"""

from __future__ import annotations

import contextlib
from typing import Any

import numpy as np
import torch

from bootstap.data.tapvid import resize_video
from model.heads import tracker_certainty, visibility


from bootstap.runtime.sharding import unwrap  # noqa: E402  (re-exported: the one unwrapping rule)


resize_frames = resize_video  # one resize rule for every reader and predictor


class ModelPredictor:
    """`Predictor` running a TAPNext; see the module docstring."""

    def __init__(self, model: Any, device: str | torch.device | None = None, use_certainty: bool = False,
                 autocast_dtype: torch.dtype | None = None, batch_queries: int | None = None,
                 certainty_radius: int = 8) -> None:
        if batch_queries is not None and batch_queries < 1:
            raise ValueError(f"batch_queries must be >= 1 or None, got {batch_queries}")
        self.model = model
        self.net = unwrap(model)
        if device is not None:
            self.model.to(device)
        self.device = next(self.net.parameters()).device
        self.use_certainty = use_certainty
        self.autocast_dtype = autocast_dtype
        self.batch_queries = batch_queries
        self.certainty_radius = certainty_radius

    def __repr__(self) -> str:
        h, w = self.net.image_size
        return (f"ModelPredictor(TAPNext {w}x{h}, device={self.device}, use_certainty={self.use_certainty}, "
                f"autocast={self.autocast_dtype}, batch_queries={self.batch_queries})")

    def model_inputs(self, video: np.ndarray, queries: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """(frames [1,T,h,w,3] in [-1,1], queries [1,Q,3] (t,y,x) model pixels) on the model's device."""
        height, width = video.shape[1:3]
        mh, mw = self.net.image_size
        frames = torch.from_numpy(np.ascontiguousarray(resize_frames(video, (mh, mw))))
        frames = frames.to(self.device).float().div_(127.5).sub_(1.0)[None]
        q = np.asarray(queries, dtype=np.float32).reshape(-1, 3) * np.float32([1.0, mh / height, mw / width])
        return frames, torch.from_numpy(q)[None].to(self.device)

    def _autocast(self) -> contextlib.AbstractContextManager:
        if self.autocast_dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=self.autocast_dtype)

    def _run(self, frames: torch.Tensor, queries: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with self._autocast():
            tracks, track_logits, vis_logits, _ = self.net(frames, queries)
        if self.use_certainty:
            # The certainty window is in coordinate-head bins (model pixels / bin_size; equal at 256x256).
            bins_yx = tracks.float() / tracks.new_tensor(self.net.bin_size, dtype=torch.float32)
            certainty = tracker_certainty(bins_yx, track_logits.float(), self.certainty_radius,
                                          bins_y=self.net.num_bins[0])
            visible = (torch.sigmoid(vis_logits.float()) * certainty)[..., 0] > 0.5
        else:
            visible = visibility(vis_logits)
        return tracks[0].float(), visible[0]  # [T, Q, 2] (y, x), [T, Q]

    def __call__(self, video: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        video = np.asarray(video)
        if video.ndim != 4 or video.shape[-1] != 3 or video.dtype != np.uint8:
            raise ValueError(f"video must be uint8 [T,H,W,3], got {video.dtype} {video.shape}")
        num_frames, height, width = video.shape[:3]
        queries = np.asarray(queries, dtype=np.float32).reshape(-1, 3)
        if len(queries) == 0:
            return np.zeros((0, num_frames, 2), np.float32), np.zeros((0, num_frames), bool)
        frames, q = self.model_inputs(video, queries)
        step = self.batch_queries or len(queries)
        was_training = self.net.training
        self.net.eval()
        try:
            with torch.inference_mode():
                parts = [self._run(frames, q[:, i:i + step]) for i in range(0, len(queries), step)]
        finally:
            self.net.train(was_training)
        yx = torch.cat([p[0] for p in parts], dim=1).cpu().numpy()
        visible = torch.cat([p[1] for p in parts], dim=1).cpu().numpy()
        mh, mw = self.net.image_size
        xy = np.stack([yx[..., 1] * (width / mw), yx[..., 0] * (height / mh)], axis=-1)
        return np.ascontiguousarray(xy.transpose(1, 0, 2), dtype=np.float32), np.ascontiguousarray(visible.T)


def model_predictor(model: Any, device: str | torch.device | None = None, use_certainty: bool = False,
                    autocast_dtype: torch.dtype | None = None, batch_queries: int | None = None) -> ModelPredictor:
    """A `Predictor` for a TAPNext (or a DDP / compiled wrapper of one).

    `device=None` runs on the device the model's parameters are on; a device moves the model
    there (`model.to(device)`, a no-op when it is already there).
    """
    return ModelPredictor(model, device=device, use_certainty=use_certainty, autocast_dtype=autocast_dtype,
                          batch_queries=batch_queries)


def parse_dtype(name: str | None) -> torch.dtype | None:
    """'bf16' / 'fp16' / None (or 'fp32') -> an autocast dtype."""
    table = {None: None, "": None, "none": None, "fp32": None, "float32": None,
             "bf16": torch.bfloat16, "bfloat16": torch.bfloat16, "fp16": torch.float16, "float16": torch.float16}
    key = name.lower() if isinstance(name, str) else name
    if key not in table:
        raise ValueError(f"unknown autocast dtype {name!r}; expected fp32, bf16 or fp16")
    return table[key]


def resolve_device(name: str | None) -> torch.device:
    """'auto' -> cuda when available, else cpu; anything else is passed to torch.device."""
    if name in (None, "", "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {name!r} requested but CUDA is not available")
    return device
