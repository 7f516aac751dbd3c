"""Photometric changes over time: exposure, contrast and gamma drift, white-balance drift, flicker,
and per-frame blur and noise strength (what auto-exposure and auto-white-balance cameras do).

`sample_drift` draws smooth per-frame curves from the generator (no draw at all for a disabled
change, so the defaults leave its stream alone); `apply_drift` is a pure function of
(video, params): a view is reproduced exactly from its recorded `DriftParams`, the noise field
from its seed. Purely photometric, so tracks and occlusion are unchanged.

Per frame t, on float32 values in 0..255, rounded to uint8 once at the end:

    blur      Gaussian, sigma blur_sigma[t] (output pixels; < 0.05 = none), reflected borders
    contrast  x = (x - 127.5) * contrast[t] + 127.5
    exposure  x = x * gain[t] + 255 * offset[t]
    gamma     x = 255 * (clip(x, 0, 255) / 255) ** gamma[t]
    white bal x[..., c] = x[..., c] * white_balance[t, c]
    flicker   x = x * flicker[t]
    noise     x = x + noise_std[t] * N(0, 1)  (one field for the clip, from noise_seed)

A drifting curve moves through `knots` values drawn in its range, placed evenly over the clip
and joined by cosine easing, so it starts, turns and ends smoothly; flicker is a sinusoid of a
random period (frames) and phase, 1 + amp * sin(...).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional, Tuple

import cv2
import numpy as np

PIVOT = np.float32(127.5)
_CURVES = ("blur_sigma", "contrast", "gain", "offset", "gamma", "white_balance", "flicker", "noise_std")


@dataclasses.dataclass
class DriftConfig:
    """Probabilities (per clip) and ranges of the changes over time; all off by default."""

    exposure_p: float = 0.0
    gain: Tuple[float, float] = (0.5, 2.0)  # exposure gain, log-uniform per knot
    offset: Tuple[float, float] = (-0.1, 0.1)  # black-level shift, fraction of 255, per knot
    contrast_p: float = 0.0
    contrast: Tuple[float, float] = (0.6, 1.6)  # about mid-grey, log-uniform per knot
    gamma_p: float = 0.0
    gamma: Tuple[float, float] = (0.6, 1.6)  # log-uniform per knot
    white_balance_p: float = 0.0
    white_balance: Tuple[float, float] = (0.8, 1.25)  # per-channel gain, log-uniform per knot and channel
    flicker_p: float = 0.0
    flicker_amp: Tuple[float, float] = (0.02, 0.15)  # relative amplitude
    flicker_period: Tuple[float, float] = (2.0, 12.0)  # frames
    blur_p: float = 0.0
    blur_sigma: Tuple[float, float] = (0.0, 2.0)  # per knot, output pixels
    noise_p: float = 0.0
    noise_std: Tuple[float, float] = (0.0, 12.0)  # per knot, 0..255 units
    knots: Tuple[int, int] = (2, 4)  # control values per curve, inclusive range

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (str, tuple, float, int)) and hasattr(v, "__len__"):
                setattr(self, f.name, tuple(v))  # YAML lists / ListConfig -> tuples
        self.validate()

    @property
    def enabled(self) -> bool:
        return any(getattr(self, f.name) > 0 for f in dataclasses.fields(self) if f.name.endswith("_p"))

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name.endswith("_p"):
                if not isinstance(v, (int, float)) or not 0 <= v <= 1:
                    _fail(f.name, f"probability must lie in [0, 1], got {v!r}")
                continue
            try:
                lo, hi = (float(x) for x in v)
            except (TypeError, ValueError):
                _fail(f.name, f"must be a (lo, hi) pair of numbers, got {v!r}")
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
                _fail(f.name, f"must be a finite range with lo <= hi, got {v!r}")
            positive = ("gain", "contrast", "gamma", "white_balance", "flicker_period")
            if f.name in positive and lo <= 0:
                _fail(f.name, f"must be > 0, got {v!r}")
            if f.name in ("blur_sigma", "noise_std", "flicker_amp") and lo < 0:
                _fail(f.name, f"must be >= 0, got {v!r}")
            if f.name == "flicker_amp" and hi >= 1:
                _fail(f.name, f"must be < 1 (a negative brightness otherwise), got {v!r}")
            if f.name == "offset" and (lo < -1 or hi > 1):
                _fail(f.name, f"must lie in [-1, 1], got {v!r}")
            if f.name == "knots" and (int(lo) != lo or int(hi) != hi or lo < 1):
                _fail(f.name, f"must be integers >= 1, got {v!r}")


def _fail(name: str, msg: str) -> None:
    raise ValueError(f"DriftConfig.{name}: {msg}")


@dataclasses.dataclass(frozen=True)
class DriftParams:
    """Per-frame values of one clip's changes; None = that change is not applied."""

    blur_sigma: Optional[np.ndarray] = None  # (T,)
    contrast: Optional[np.ndarray] = None  # (T,)
    gain: Optional[np.ndarray] = None  # (T,)
    offset: Optional[np.ndarray] = None  # (T,), fraction of 255
    gamma: Optional[np.ndarray] = None  # (T,)
    white_balance: Optional[np.ndarray] = None  # (T, 3)
    flicker: Optional[np.ndarray] = None  # (T,), multiplicative
    noise_std: Optional[np.ndarray] = None  # (T,)
    noise_seed: Optional[int] = None

    @property
    def any(self) -> bool:
        return any(getattr(self, name) is not None for name in _CURVES)

    def as_dict(self) -> dict:
        """Plain lists (JSON-ready); `DriftParams.from_dict` inverts it exactly."""
        out = {k: (None if v is None else np.asarray(v).tolist()) for k in _CURVES for v in [getattr(self, k)]}
        out["noise_seed"] = self.noise_seed
        return out

    @classmethod
    def from_dict(cls, d: dict) -> "DriftParams":
        vals = {k: (None if d.get(k) is None else np.asarray(d[k], dtype=np.float64)) for k in _CURVES}
        return cls(**vals, noise_seed=d.get("noise_seed"))


def smooth_curve(rng: np.random.Generator, num_frames: int, lo: float, hi: float, knots: int,
                 log: bool = False, channels: int | None = None) -> np.ndarray:
    """(T,) or (T, channels) values moving smoothly through `knots` draws in [lo, hi]."""
    shape = (knots,) if channels is None else (knots, channels)
    if log:
        vals = np.exp(rng.uniform(math.log(lo), math.log(hi), size=shape))
    else:
        vals = rng.uniform(lo, hi, size=shape)
    if knots == 1 or num_frames == 1:
        return np.broadcast_to(vals[:1], (num_frames,) + shape[1:]).astype(np.float64).copy()
    pos = np.linspace(0.0, knots - 1.0, num_frames)  # knot coordinate of each frame
    i = np.minimum(np.floor(pos).astype(int), knots - 2)
    u = pos - i
    w = 0.5 - 0.5 * np.cos(np.pi * u)  # cosine easing: zero slope at every knot
    if channels is not None:
        w = w[:, None]
    return (vals[i] * (1 - w) + vals[i + 1] * w).astype(np.float64)


def sample_drift(rng: np.random.Generator, cfg: DriftConfig, num_frames: int) -> DriftParams:
    """Draw one clip's curves. A change with probability 0 draws nothing from `rng`."""
    vals: dict = {}
    T = int(num_frames)

    def knots() -> int:
        return int(rng.integers(cfg.knots[0], cfg.knots[1], endpoint=True))

    if _hit(rng, cfg.blur_p):
        vals["blur_sigma"] = smooth_curve(rng, T, *cfg.blur_sigma, knots())
    if _hit(rng, cfg.contrast_p):
        vals["contrast"] = smooth_curve(rng, T, *cfg.contrast, knots(), log=True)
    if _hit(rng, cfg.exposure_p):
        vals["gain"] = smooth_curve(rng, T, *cfg.gain, knots(), log=True)
        vals["offset"] = smooth_curve(rng, T, *cfg.offset, knots())
    if _hit(rng, cfg.gamma_p):
        vals["gamma"] = smooth_curve(rng, T, *cfg.gamma, knots(), log=True)
    if _hit(rng, cfg.white_balance_p):
        vals["white_balance"] = smooth_curve(rng, T, *cfg.white_balance, knots(), log=True, channels=3)
    if _hit(rng, cfg.flicker_p):
        amp = rng.uniform(*cfg.flicker_amp)
        period = rng.uniform(*cfg.flicker_period)
        phase = rng.uniform(0, 2 * np.pi)
        vals["flicker"] = 1.0 + amp * np.sin(2 * np.pi * np.arange(T) / period + phase)
    if _hit(rng, cfg.noise_p):
        vals["noise_std"] = smooth_curve(rng, T, *cfg.noise_std, knots())
        vals["noise_seed"] = int(rng.integers(0, 2**63 - 1))
    return DriftParams(**vals)


def _hit(rng: np.random.Generator, p: float) -> bool:
    return p > 0 and bool(rng.random() < p)


def apply_drift(video: np.ndarray, params: DriftParams) -> np.ndarray:
    """Apply the recorded changes to an RGB uint8 video [T, H, W, 3] (see the module docstring)."""
    if not params.any:
        return video
    T = len(video)
    for name in _CURVES:
        v = getattr(params, name)
        if v is not None and len(v) != T:
            raise ValueError(f"DriftParams.{name} has {len(v)} frames, the video {T}")
    x = video.astype(np.float32)
    if params.blur_sigma is not None:
        for t, s in enumerate(params.blur_sigma):
            if s >= 0.05:
                x[t] = cv2.GaussianBlur(x[t], (0, 0), sigmaX=float(s), sigmaY=float(s), borderType=cv2.BORDER_REFLECT)
    per_frame = (slice(None), None, None, None)
    if params.contrast is not None:
        x = (x - PIVOT) * params.contrast.astype(np.float32)[per_frame] + PIVOT
    if params.gain is not None:
        x = x * params.gain.astype(np.float32)[per_frame]
        if params.offset is not None:
            x = x + np.float32(255.0) * params.offset.astype(np.float32)[per_frame]
    if params.gamma is not None:
        x = np.float32(255.0) * np.power(np.clip(x, 0, 255) / np.float32(255.0), params.gamma.astype(np.float32)[per_frame])
    if params.white_balance is not None:
        x = x * params.white_balance.astype(np.float32)[:, None, None, :]
    if params.flicker is not None:
        x = x * params.flicker.astype(np.float32)[per_frame]
    if params.noise_std is not None:
        noise = np.random.default_rng(params.noise_seed).standard_normal(x.shape, dtype=np.float32)
        x = x + noise * params.noise_std.astype(np.float32)[per_frame]
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)
