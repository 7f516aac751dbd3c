"""AugmentConfig: every range and probability of the student view, validated on construction.

The field names are the keys of conf/augment/*.yaml (Hydra uses this dataclass as the schema;
Hydra itself is not imported here). Ranges are (lo, hi) pairs; lists from YAML are accepted
and turned into tuples.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Tuple

from .drift import DriftConfig


@dataclasses.dataclass
class AugmentConfig:
    enabled: bool = True  # False: plain full-frame resize to out_size, no corruption
    out_size: Tuple[int, int] = (256, 256)  # (height, width) of the student view
    antialias: bool = True  # area-resample before warps that shrink

    # affine view (augment.affine.sample_affine)
    crop_area: Tuple[float, float] = (0.3, 1.0)  # box area / frame area, uniform
    aspect: Tuple[float, float] = (0.5, 2.0)  # box aspect / frame aspect, log-uniform
    zoom_out: float = 1.0  # max linear scale of a zoomed-out (padded) view; 1.0 = off
    zoom_out_p: float = 0.5  # probability of zooming out, when zoom_out > 1
    rotation_deg: float = 0.0  # max |rotation|, degrees; 0 = off
    hflip_p: float = 0.0  # probability of a horizontal mirror

    # time-varying view (augment.affine.sample_affine_path)
    time_varying: bool = False
    path_drift: float = 0.1  # max centre drift over the clip, in box sizes
    path_zoom: float = 0.1  # max relative zoom change over the clip

    # JPEG
    jpeg_p: float = 1.0  # probability that a clip is JPEG-corrupted
    jpeg_quality: Tuple[int, int] = (15, 95)  # inclusive range of libjpeg qualities
    jpeg_per_frame: bool = False  # draw a quality per frame instead of per clip

    # optional corruptions (augment.corrupt), applied after the warp, before JPEG
    blur_p: float = 0.0
    blur_sigma: Tuple[float, float] = (0.3, 1.5)  # Gaussian sigma, output pixels
    noise_p: float = 0.0
    noise_std: Tuple[float, float] = (1.0, 8.0)  # Gaussian sensor noise std, in 0..255 units
    color_p: float = 0.0
    saturation: Tuple[float, float] = (0.7, 1.3)  # saturation factor
    channel_gain: Tuple[float, float] = (0.9, 1.1)  # per-channel (white-balance) gain
    brightness_p: float = 0.0
    brightness: Tuple[float, float] = (-0.1, 0.1)  # additive shift, fraction of 255
    contrast: Tuple[float, float] = (0.75, 1.33)  # factor about the clip's mean intensity
    # photometric changes over the clip (augment.drift): exposure / contrast / gamma / white balance drift,
    # flicker, per-frame blur and noise; after the corruptions above, before JPEG
    drift: DriftConfig = dataclasses.field(default_factory=DriftConfig)

    # where the student view is rendered (augment.device_view): cpu = numpy/cv2 in the data path;
    # cuda = the batch carries the source crop + parameters, warp and JPEG run in torch on the GPU
    device: str = "cpu"

    def __post_init__(self) -> None:
        if isinstance(self.drift, dict):
            self.drift = DriftConfig(**self.drift)
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, list) or (not isinstance(v, (str, tuple, DriftConfig)) and hasattr(v, "__len__")):
                setattr(self, f.name, tuple(v))  # YAML lists / ListConfig -> tuples
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the first invalid field."""
        h, w = _pair(self, "out_size")
        if int(h) != h or int(w) != w or h < 1 or w < 1:
            _fail("out_size", f"must be two positive integers (height, width), got {self.out_size}")
        self.out_size = (int(h), int(w))

        lo, hi = _range(self, "crop_area")
        if lo <= 0 or hi > 1:
            _fail("crop_area", f"fractions must lie in (0, 1], got {self.crop_area}")
        lo, hi = _range(self, "aspect")
        if lo <= 0:
            _fail("aspect", f"ratios must be > 0, got {self.aspect}")
        _finite(self, "zoom_out", lo=1.0)
        _finite(self, "rotation_deg", lo=0.0, hi=90.0)
        _finite(self, "path_drift", lo=0.0)
        _finite(self, "path_zoom", lo=0.0)

        lo, hi = _range(self, "jpeg_quality")
        if int(lo) != lo or int(hi) != hi or lo < 1 or hi > 100:
            _fail("jpeg_quality", f"must be integers in [1, 100], got {self.jpeg_quality}")
        self.jpeg_quality = (int(lo), int(hi))

        for name in ("zoom_out_p", "hflip_p", "jpeg_p", "blur_p", "noise_p", "color_p", "brightness_p"):
            _finite(self, name, lo=0.0, hi=1.0, what="probability")
        lo, _ = _range(self, "blur_sigma")
        if lo <= 0:
            _fail("blur_sigma", f"must be > 0, got {self.blur_sigma}")
        lo, _ = _range(self, "noise_std")
        if lo < 0:
            _fail("noise_std", f"must be >= 0, got {self.noise_std}")
        lo, _ = _range(self, "saturation")
        if lo < 0:
            _fail("saturation", f"must be >= 0, got {self.saturation}")
        lo, _ = _range(self, "channel_gain")
        if lo <= 0:
            _fail("channel_gain", f"must be > 0, got {self.channel_gain}")
        lo, hi = _range(self, "brightness")
        if lo < -1 or hi > 1:
            _fail("brightness", f"must lie in [-1, 1], got {self.brightness}")
        lo, _ = _range(self, "contrast")
        if lo <= 0:
            _fail("contrast", f"must be > 0, got {self.contrast}")
        if self.device not in ("cpu", "cuda"):
            _fail("device", f"must be cpu or cuda, got {self.device!r}")
        on = [n for n in ("blur_p", "noise_p", "color_p", "brightness_p") if getattr(self, n) > 0]
        on += [f"drift.{f.name}" for f in dataclasses.fields(self.drift)
               if f.name.endswith("_p") and getattr(self.drift, f.name) > 0]
        if self.device != "cpu" and on:
            _fail("device", f"device={self.device} renders the warp and JPEG only; set {', '.join(on)} to 0 "
                            "or use device=cpu")

    def affine_ranges(self) -> dict:
        """Keyword ranges for affine.sample_affine / sample_affine_path."""
        return dict(
            crop_area=self.crop_area,
            aspect=self.aspect,
            zoom_out=self.zoom_out,
            zoom_out_p=self.zoom_out_p,
            rotation_deg=self.rotation_deg,
            hflip_p=self.hflip_p,
        )


def _fail(name: str, msg: str) -> None:
    raise ValueError(f"AugmentConfig.{name}: {msg}")


def _pair(cfg: AugmentConfig, name: str) -> tuple[float, float]:
    v = getattr(cfg, name)
    try:
        a, b = v
        a, b = float(a), float(b)
    except (TypeError, ValueError):
        _fail(name, f"must be a pair of numbers, got {v!r}")
    if not (math.isfinite(a) and math.isfinite(b)):
        _fail(name, f"must be finite, got {v!r}")
    return a, b


def _range(cfg: AugmentConfig, name: str) -> tuple[float, float]:
    lo, hi = _pair(cfg, name)
    if lo > hi:
        _fail(name, f"empty range, lo > hi: {getattr(cfg, name)!r}")
    return lo, hi


def _finite(cfg: AugmentConfig, name: str, lo: float = -math.inf, hi: float = math.inf, what: str = "value") -> None:
    v = getattr(cfg, name)
    try:
        x = float(v)
    except (TypeError, ValueError):
        _fail(name, f"must be a number, got {v!r}")
    if not (math.isfinite(x) and lo <= x <= hi):
        _fail(name, f"{what} must lie in [{lo}, {hi}], got {v!r}")
