"""Camera nuisances without geometry, for labeled clips: the corruptions, the changes over time and JPEG.

The student view (`augment.pipeline`) warps first and then runs the same photometric chain;
supervised clips (the generator, real textures) get only the chain, so their exact tracks stay
as they are. `render_photometric` is that one chain:

    constant corruptions (augment.corrupt) -> changes over time (augment.drift) -> JPEG
"""

from __future__ import annotations

import dataclasses
from typing import Optional, Tuple

import numpy as np

from .config import AugmentConfig
from .corrupt import CorruptParams, apply_corruptions, sample_corruptions
from .drift import DriftConfig, DriftParams, apply_drift, sample_drift
from .jpeg import jpeg, sample_quality

_SHARED = ("blur_p", "blur_sigma", "noise_p", "noise_std", "color_p", "saturation", "channel_gain",
           "brightness_p", "brightness", "contrast", "jpeg_p", "jpeg_quality", "jpeg_per_frame")


@dataclasses.dataclass
class NuisanceConfig:
    """Per-clip nuisances of a labeled clip; the fields mean what they mean in AugmentConfig. All off by default."""

    blur_p: float = 0.0
    blur_sigma: Tuple[float, float] = (0.3, 1.5)
    noise_p: float = 0.0
    noise_std: Tuple[float, float] = (1.0, 8.0)
    color_p: float = 0.0
    saturation: Tuple[float, float] = (0.7, 1.3)
    channel_gain: Tuple[float, float] = (0.9, 1.1)
    brightness_p: float = 0.0
    brightness: Tuple[float, float] = (-0.1, 0.1)
    contrast: Tuple[float, float] = (0.75, 1.33)
    jpeg_p: float = 0.0
    jpeg_quality: Tuple[int, int] = (30, 95)
    jpeg_per_frame: bool = False
    drift: DriftConfig = dataclasses.field(default_factory=DriftConfig)

    def __post_init__(self) -> None:
        if isinstance(self.drift, dict):
            self.drift = DriftConfig(**self.drift)
        try:  # the shared fields are checked by the one validator that knows them
            checked = AugmentConfig(enabled=False, **{k: getattr(self, k) for k in _SHARED})
        except ValueError as e:
            raise ValueError(str(e).replace("AugmentConfig.", "NuisanceConfig.", 1)) from None
        for k in _SHARED:
            setattr(self, k, getattr(checked, k))

    @property
    def enabled(self) -> bool:
        return self.drift.enabled or any(getattr(self, k) > 0 for k in _SHARED if k.endswith("_p"))


@dataclasses.dataclass(frozen=True)
class NuisanceParams:
    """One clip's recorded nuisances; `render` reproduces the clip exactly."""

    corrupt: CorruptParams = dataclasses.field(default_factory=CorruptParams)
    drift: DriftParams = dataclasses.field(default_factory=DriftParams)
    jpeg_quality: Optional[np.ndarray] = None  # int (T,), None = no JPEG

    def render(self, video: np.ndarray) -> np.ndarray:
        return render_photometric(video, self.corrupt, self.drift, self.jpeg_quality)


def render_photometric(video: np.ndarray, corrupt: CorruptParams, drift: DriftParams,
                       jpeg_quality: Optional[np.ndarray]) -> np.ndarray:
    """uint8 [T, H, W, 3] through the constant corruptions, the changes over time and JPEG."""
    out = apply_corruptions(video, corrupt)
    out = apply_drift(out, drift)
    if jpeg_quality is not None:
        out = jpeg(out, np.asarray(jpeg_quality))
    return out


def sample_jpeg(rng: np.random.Generator, cfg, num_frames: int) -> Optional[np.ndarray]:
    """Per-frame qualities when this clip is JPEG-corrupted (cfg.jpeg_p), else None; no draw at p = 0 or 1."""
    if cfg.jpeg_p >= 1 or (cfg.jpeg_p > 0 and rng.random() < cfg.jpeg_p):
        return sample_quality(rng, cfg.jpeg_quality, num_frames, cfg.jpeg_per_frame)
    return None


def sample_nuisance(rng: np.random.Generator, cfg: NuisanceConfig, num_frames: int) -> NuisanceParams:
    """Draw one clip's nuisances (nothing is drawn for what is off)."""
    quality = sample_jpeg(rng, cfg, num_frames)
    return NuisanceParams(sample_corruptions(rng, cfg), sample_drift(rng, cfg.drift, num_frames), quality)
