"""Procedural textures and sprite shapes for the synthetic clip generator (no photographs).

Every texture is float32 [H, W, 3] in [0, 255] and carries fine-grained noise, so no region
is flat enough to be untrackable. Families:

* ``noise``: multi-octave value noise (random grids upsampled bicubically) through a colour ramp.
* ``gradient``: a linear or radial ramp between random colours, plus noise.
* ``stripes``: a noise-warped sine grating through a colour ramp.
* ``checker``: a rotated checkerboard of two colours, plus noise.
* ``cells``: Worley-like cells (nearest seed point), one colour per cell, shaded by distance.
* ``marble``: a sine of position plus turbulence, through a colour ramp.

Palettes: ``vivid`` (uniform random RGB) and ``natural`` (low saturation, earthy hues, the
"target domain" look). Shapes (alpha masks in [0, 1], anti-aliased): ``ellipse``,
``polygon`` (3 to 8 vertices, star-like allowed) and ``blob`` (a smooth radial outline).
"""

from __future__ import annotations

import cv2
import numpy as np

FAMILIES = ("noise", "gradient", "stripes", "checker", "cells", "marble")
PALETTES = ("vivid", "natural")
SHAPES = ("ellipse", "polygon", "blob")


def random_colours(rng: np.random.Generator, n: int, palette: str = "vivid") -> np.ndarray:
    """float32 [n, 3] RGB in [0, 255]."""
    if palette == "vivid":
        return rng.uniform(0, 255, size=(n, 3)).astype(np.float32)
    if palette == "natural":
        hue = rng.uniform(10, 40, size=n)  # OpenCV hue units (0..180): browns, ochres, olives
        hue = np.where(rng.random(n) < 0.25, rng.uniform(80, 120, size=n), hue)  # some grey-blues
        sat = rng.uniform(20, 110, size=n)
        val = rng.uniform(50, 220, size=n)
        hsv = np.stack([hue, sat, val], axis=-1).astype(np.uint8)[None]
        return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0].astype(np.float32)
    raise ValueError(f"unknown palette {palette!r}; expected one of {PALETTES}")


def colour_ramp(values: np.ndarray, rng: np.random.Generator, palette: str, stops: int = 4) -> np.ndarray:
    """Map scalars in [0, 1] through a piecewise-linear ramp of random colours."""
    pos = np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0, 1, size=stops - 2)]))
    cols = random_colours(rng, stops, palette)
    v = np.clip(values, 0.0, 1.0)
    out = np.empty(v.shape + (3,), dtype=np.float32)
    for c in range(3):
        out[..., c] = np.interp(v, pos, cols[:, c])
    return out


def value_noise(rng: np.random.Generator, h: int, w: int, cell: float, octaves: int = 4) -> np.ndarray:
    """float32 [h, w] in [0, 1]: octaves of bicubically upsampled random grids (cell = coarsest period, px)."""
    total = np.zeros((h, w), dtype=np.float32)
    weight_sum = 0.0
    for o in range(octaves):
        c = max(cell / (2**o), 1.5)
        gh, gw = int(np.ceil(h / c)) + 3, int(np.ceil(w / c)) + 3
        grid = rng.random((gh, gw), dtype=np.float32)
        up = cv2.resize(grid, (int(gw * c), int(gh * c)), interpolation=cv2.INTER_CUBIC)
        oy, ox = int(rng.integers(0, up.shape[0] - h + 1)), int(rng.integers(0, up.shape[1] - w + 1))
        wgt = 0.55**o
        total += wgt * up[oy : oy + h, ox : ox + w]
        weight_sum += wgt
    total /= weight_sum
    lo, hi = float(total.min()), float(total.max())
    return (total - lo) / max(hi - lo, 1e-6)


def _coords(h: int, w: int, angle: float) -> tuple[np.ndarray, np.ndarray]:
    y, x = np.mgrid[0:h, 0:w].astype(np.float32) + 0.5
    c, s = np.cos(angle), np.sin(angle)
    return x * c + y * s, -x * s + y * c


def _noise_overlay(tex: np.ndarray, rng: np.random.Generator, amount: float) -> np.ndarray:
    h, w = tex.shape[:2]
    n = value_noise(rng, h, w, cell=float(rng.uniform(3, 10)), octaves=2) - 0.5
    return tex + amount * n[..., None]


def texture(rng: np.random.Generator, h: int, w: int, family: str, palette: str = "vivid") -> np.ndarray:
    """One procedural texture, float32 [h, w, 3] in [0, 255]."""
    scale = float(max(h, w))
    if family == "noise":
        tex = colour_ramp(value_noise(rng, h, w, cell=scale * rng.uniform(0.05, 0.3)), rng, palette)
    elif family == "gradient":
        if rng.random() < 0.5:
            u, _ = _coords(h, w, float(rng.uniform(0, 2 * np.pi)))
            v = (u - u.min()) / max(float(u.max() - u.min()), 1e-6)
        else:
            y, x = np.mgrid[0:h, 0:w].astype(np.float32)
            cy, cx = rng.uniform(0, h), rng.uniform(0, w)
            v = np.sqrt((x - cx) ** 2 + (y - cy) ** 2) / scale
        tex = colour_ramp(v, rng, palette, stops=3)
    elif family == "stripes":
        u, _ = _coords(h, w, float(rng.uniform(0, np.pi)))
        period = scale * rng.uniform(0.03, 0.15)
        warp = value_noise(rng, h, w, cell=scale * 0.3, octaves=2) * rng.uniform(0, 2 * np.pi)
        tex = colour_ramp(0.5 + 0.5 * np.sin(2 * np.pi * u / period + warp), rng, palette, stops=3)
    elif family == "checker":
        u, v = _coords(h, w, float(rng.uniform(0, np.pi / 2)))
        cell = scale * rng.uniform(0.04, 0.15)
        board = ((np.floor(u / cell) + np.floor(v / cell)) % 2).astype(np.float32)
        a, b = random_colours(rng, 2, palette)
        tex = board[..., None] * a + (1 - board[..., None]) * b
    elif family == "cells":
        tex = _cells(rng, h, w, palette)
    elif family == "marble":
        u, _ = _coords(h, w, float(rng.uniform(0, np.pi)))
        turb = value_noise(rng, h, w, cell=scale * 0.25, octaves=5)
        v = 0.5 + 0.5 * np.sin(2 * np.pi * u / (scale * rng.uniform(0.1, 0.4)) + 6.0 * turb)
        tex = colour_ramp(v, rng, palette, stops=3)
    else:
        raise ValueError(f"unknown texture family {family!r}; expected one of {FAMILIES}")
    tex = _noise_overlay(tex.astype(np.float32), rng, amount=float(rng.uniform(20, 60)))
    return np.clip(tex, 0, 255).astype(np.float32)


def _cells(rng: np.random.Generator, h: int, w: int, palette: str) -> np.ndarray:
    n = int(rng.integers(8, 40))
    seeds = np.full((h, w), 255, dtype=np.uint8)
    ys, xs = rng.integers(0, h, size=n), rng.integers(0, w, size=n)
    seeds[ys, xs] = 0
    dist, labels = cv2.distanceTransformWithLabels(seeds, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    cols = random_colours(rng, int(labels.max()) + 1, palette)
    shade = 1.0 - 0.5 * np.clip(dist / (0.5 * np.sqrt(h * w / n)), 0, 1)
    return cols[labels] * shade[..., None]


def random_texture(
    rng: np.random.Generator, h: int, w: int, families: tuple[str, ...], palette: str = "vivid"
) -> np.ndarray:
    """A texture from a random family; sometimes two families blended through a noise mask."""
    tex = texture(rng, h, w, str(rng.choice(families)), palette)
    if len(families) > 1 and rng.random() < 0.3:
        other = texture(rng, h, w, str(rng.choice(families)), palette)
        m = value_noise(rng, h, w, cell=max(h, w) * 0.3, octaves=2)[..., None]
        tex = m * tex + (1 - m) * other
    return tex


def shape_outline(rng: np.random.Generator, kind: str, n_vertices: int = 96) -> np.ndarray:
    """Closed outline, float [K, 2] (x, y) in the unit disc-ish box [-1, 1]^2."""
    if kind == "ellipse":
        th = np.linspace(0, 2 * np.pi, 64, endpoint=False)
        r = np.ones_like(th)
    elif kind == "polygon":
        k = int(rng.integers(3, 9))
        th = np.sort(rng.uniform(0, 2 * np.pi, size=k))
        r = rng.uniform(0.5, 1.0, size=k)
    elif kind == "blob":
        th = np.linspace(0, 2 * np.pi, n_vertices, endpoint=False)
        r = np.ones_like(th)
        for f in range(2, 6):
            r += rng.uniform(0, 0.25 / f * 2) * np.cos(f * th + rng.uniform(0, 2 * np.pi))
        r = r / r.max()
    else:
        raise ValueError(f"unknown shape {kind!r}; expected one of {SHAPES}")
    return np.stack([r * np.cos(th), r * np.sin(th)], axis=-1)


def shape_mask(rng: np.random.Generator, h: int, w: int, kind: str) -> np.ndarray:
    """Anti-aliased alpha mask float32 [h, w] in [0, 1] of a random shape filling the box."""
    pts = shape_outline(rng, kind)
    margin = 1.5
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pts = (pts - lo) / np.maximum(hi - lo, 1e-6)  # -> [0, 1]^2
    xy = np.stack([margin + pts[:, 0] * (w - 2 * margin), margin + pts[:, 1] * (h - 2 * margin)], axis=-1)
    # fillPoly works in pixel-index coordinates (pixel centres at integers): raster - 0.5
    shift = 4
    fixed = np.round((xy - 0.5) * (1 << shift)).astype(np.int32)
    mask = np.zeros((h, w), dtype=np.uint8)
    cv2.fillPoly(mask, [fixed], 255, lineType=cv2.LINE_AA, shift=shift)
    return mask.astype(np.float32) / 255.0
