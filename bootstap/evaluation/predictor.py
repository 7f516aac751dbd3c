"""A TAPNext as a `Predictor` (the contract of `bootstap.evaluation.baselines`), for evaluation.

    predict = model_predictor(model)
    tracks, visible = predict(video_uint8, queries_txy)   # [Q,T,2] (x, y), [Q,T], pixels of `video`

A thin adapter over `model.Tracker`'s offline path, so evaluation runs the model exactly as a
user does: frames resized to `model.image_size` and scaled to [-1, 1], queries (t, x, y) raster
scaled into model pixels and the model's (y, x) tracks scaled back (all in `model.frames`);
visible = visibility logit > 0, or with `use_certainty` sigmoid(logit) · certainty > 0.5 (§A.8),
the official per-axis decoding unless decode="motion" (the users' `model.Tracker` default, `eval.decode`),
the certainty window (radius 8) measured in coordinate-head bins, i.e. 256-space pixels, whatever
the model size.

The whole clip goes through the model in one offline call (online and offline are equal, §A.9).
A DDP wrapper is looked through: the inner module is called, so evaluating on one rank issues no
collective.
`batch_queries` splits the queries into groups tracked in separate calls to bound memory; this
changes the numbers a little, since point tokens attend to each other within a frame. The model is
switched to eval mode for the call and put back in its previous mode afterwards.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from bootstap.runtime.sharding import unwrap
from model.tracker import Tracker


class ModelPredictor:
    """`Predictor` running a TAPNext; see the module docstring."""

    def __init__(self, model: Any, device: str | torch.device | None = None, use_certainty: bool = False,
                 autocast_dtype: torch.dtype | None = None, batch_queries: int | None = None,
                 certainty_radius: int = 8, refine: str | None = None, window: int | None = None,
                 decode: str = "axis") -> None:
        self.model = model
        self.net = unwrap(model)
        if device is not None:
            self.model.to(device)
        self.tracker = Tracker(self.net, device=next(self.net.parameters()).device, use_certainty=use_certainty,
                               certainty_radius=certainty_radius, autocast_dtype=autocast_dtype,
                               batch_queries=batch_queries, refine=refine, window=window, decode=decode)

    @property
    def device(self) -> torch.device:
        return self.tracker.device

    def __repr__(self) -> str:
        h, w = self.net.image_size
        t = self.tracker
        refine = t.refiner.cfg.kind if t.refiner is not None else "none"
        return (f"ModelPredictor(TAPNext {w}x{h}, device={t.device}, use_certainty={t.use_certainty}, "
                f"autocast={t.autocast_dtype}, batch_queries={t.batch_queries}, refine={refine}, window={t.window}, "
                f"decode={t.decode})")

    def __call__(self, video: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        result = self.tracker.track(np.asarray(video), queries, online=False)
        return result.tracks, result.visible


def model_predictor(model: Any, device: str | torch.device | None = None, use_certainty: bool = False,
                    autocast_dtype: torch.dtype | None = None, batch_queries: int | None = None,
                    refine: str | None = None, window: int | None = None, decode: str = "axis") -> ModelPredictor:
    """A `Predictor` for a TAPNext (or a DDP / compiled wrapper of one).

    `device=None` runs on the device the model's parameters are on; a device moves the model
    there (`model.to(device)`, a no-op when it is already there).
    """
    return ModelPredictor(model, device=device, use_certainty=use_certainty, autocast_dtype=autocast_dtype,
                          batch_queries=batch_queries, refine=refine, window=window, decode=decode)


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
