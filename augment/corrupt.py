"""Optional photometric corruptions of the student view: blur, colour, brightness/contrast, noise.

All are off by default. `sample_corruptions` draws one set of values per clip from the
generator; `apply_corruptions` is a pure function of (video, values), so a view is reproduced
exactly from its recorded `CorruptParams` (the noise field is regenerated from its seed).
Order: blur (optics), then contrast/brightness, saturation and channel gains, then sensor noise;
rounded to uint8 once.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from .config import AugmentConfig


@dataclasses.dataclass(frozen=True)
class CorruptParams:
    """Sampled corruption values; None = that corruption is not applied."""

    blur_sigma: float | None = None
    contrast: float | None = None
    brightness: float | None = None  # additive, fraction of 255
    saturation: float | None = None
    channel_gain: tuple[float, float, float] | None = None
    noise_std: float | None = None  # 0..255 units
    noise_seed: int | None = None

    @property
    def any(self) -> bool:
        return any(getattr(self, f.name) is not None for f in dataclasses.fields(self))


def _hit(rng: np.random.Generator, p: float) -> bool:
    # No draw at all for a disabled corruption, so the defaults leave the generator's stream alone.
    return p > 0 and bool(rng.random() < p)


def sample_corruptions(rng: np.random.Generator, cfg: AugmentConfig) -> CorruptParams:
    values: dict = {}
    if _hit(rng, cfg.blur_p):
        values["blur_sigma"] = float(rng.uniform(*cfg.blur_sigma))
    if _hit(rng, cfg.brightness_p):
        values["contrast"] = float(np.exp(rng.uniform(*np.log(cfg.contrast))))
        values["brightness"] = float(rng.uniform(*cfg.brightness))
    if _hit(rng, cfg.color_p):
        values["saturation"] = float(rng.uniform(*cfg.saturation))
        values["channel_gain"] = tuple(float(g) for g in rng.uniform(*cfg.channel_gain, size=3))
    if _hit(rng, cfg.noise_p):
        values["noise_std"] = float(rng.uniform(*cfg.noise_std))
        values["noise_seed"] = int(rng.integers(0, 2**63 - 1))
    return CorruptParams(**values)


def apply_corruptions(video: np.ndarray, params: CorruptParams) -> np.ndarray:
    """Apply the recorded corruptions to an RGB uint8 video [T, H, W, 3]."""
    if not params.any:
        return video
    out = video
    if params.blur_sigma is not None:
        s = params.blur_sigma
        out = np.stack([cv2.GaussianBlur(f, (0, 0), sigmaX=s, sigmaY=s, borderType=cv2.BORDER_REFLECT) for f in out])
    photometric = (params.contrast, params.saturation, params.channel_gain, params.noise_std)
    if all(v is None for v in photometric):
        return out
    x = out.astype(np.float32)
    if params.contrast is not None:
        mean = np.float32(x.mean())
        x = (x - mean) * np.float32(params.contrast) + mean + np.float32(255.0 * (params.brightness or 0.0))
    if params.saturation is not None:
        grey = x @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
        x = grey[..., None] + (x - grey[..., None]) * np.float32(params.saturation)
    if params.channel_gain is not None:
        x = x * np.asarray(params.channel_gain, dtype=np.float32)
    if params.noise_std is not None:
        noise = np.random.default_rng(params.noise_seed).standard_normal(x.shape, dtype=np.float32)
        x = x + noise * np.float32(params.noise_std)
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)
