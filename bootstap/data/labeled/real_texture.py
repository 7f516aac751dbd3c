"""Labeled real-texture clips: real photographs moved by known motions, with exact tracks.

The scene is the procedural generator's (synthetic.py / synth_scene.py) with real textures:

* Background: one real still frame, cropped and resized to cover every camera position with a
  margin (at least ``bg_scale`` times the output), seen through the generator's smooth camera
  path (pan, zoom, roll) plus, with ``projective_camera``, a mild smooth perspective tilt.
* Layers: ``num_layers`` patches cut from other real frames (other videos first, when the pool
  says which frame came from which video), each with a random shape alpha mask
  (`synth_textures.shape_mask`, via `synthetic.build_scene`) and its own smooth projective
  path; z-order = layer order.
* Labels: surface points of the background and of the layers, moved by their plane's
  homography, so tracks are exact by construction (`synth_scene.project_points`); a point is
  occluded outside the frame or under a higher layer (alpha > 0.5). Points are kept on
  textured spots (local grey std >= ``min_texture``) and visible in >= ``min_visible`` frames.
  Query points follow TAP-Vid's 'first' convention (the pickle reader recomputes them).

`make_real_texture_clip(frames_pool, cfg, seed)` is a pure function of (pool, cfg, seed):
`build_real_scene` + `render_scene` + `sample_tracks`, exposed separately for the tests.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path as FsPath
from typing import Any, Sequence

import cv2
import numpy as np

from augment.affine import homogeneous_points
from bootstap.data.core.sampling import resize_max_side
from bootstap.data.labeled.synth_scene import Scene, project_points, render, sample_bilinear
from bootstap.data.labeled.synthetic import SyntheticConfig, build_scene, sample_surface_points
from bootstap.data.labeled.tapvid import sample_queries_first
from bootstap.data.core.types import LabeledClip


@dataclasses.dataclass
class RealTextureConfig:
    """Clip settings. Sizes in pixels; motions scale with ``motion_scale`` as in SyntheticConfig."""

    size: tuple[int, int] = (256, 256)  # output (H, W)
    length: int = 24  # frames T
    num_layers: int | tuple[int, int] = 2  # pasted layers, or an inclusive (lo, hi) range drawn per clip
    num_points: int = 128  # tracks per clip (fewer only if too few candidates qualify)
    motion_scale: float = 1.0  # multiplies every velocity and wave amplitude (0 = static)
    projective_camera: bool = True  # smooth perspective tilt of the background (else affine camera)
    camera_tilt: float = 0.08  # max projective change of scale across half the frame
    projective_layers: bool = True  # layers get a mild perspective tilt (else affine)
    layer_min: float = 0.25  # layer size range, fraction of min(H, W)
    layer_max: float = 0.55
    layer_crop: tuple[float, float] = (0.25, 0.7)  # patch window, fraction of the largest window in its frame
    bg_crop: tuple[float, float] = (0.7, 1.0)  # background window, fraction of the largest window
    bg_scale: float = 1.5  # background texture at least this many times the output size
    bg_fraction: float = 0.4  # share of tracks on the background
    min_texture: float = 3.0  # min local grey std (7x7, 0..255) at a tracked point
    min_visible: int = 2  # min visible frames per track
    camera_shake: float = 0.0  # px, high-frequency jitter (synthetic camera model)
    motion_blur: bool = False
    blur_samples: int = 5
    shutter: float = 0.5
    seed: int = 0  # base seed, combined with the per-clip seed

    def __post_init__(self) -> None:
        self.size = (int(self.size[0]), int(self.size[1]))
        nl = self.num_layers
        self.num_layers = (int(nl[0]), int(nl[1])) if isinstance(nl, (tuple, list)) else int(nl)
        self.layer_crop, self.bg_crop = tuple(self.layer_crop), tuple(self.bg_crop)
        lo_hi = self.num_layers if isinstance(self.num_layers, tuple) else (self.num_layers,) * 2
        crop_ok = lambda c: len(c) == 2 and 0 < c[0] <= c[1] <= 1  # noqa: E731
        checks = [
            ("size", min(self.size) >= 16, "must be >= 16 on both sides"),
            ("length", self.length >= 2, "must be >= 2"),
            ("num_layers", 0 <= lo_hi[0] <= lo_hi[1], "must be >= 0 (or a range lo <= hi)"),
            ("num_points", self.num_points >= 1, "must be >= 1"),
            ("motion_scale", self.motion_scale >= 0, "must be >= 0"),
            ("camera_tilt", 0 <= self.camera_tilt <= 0.3, "must be in [0, 0.3]"),
            ("layer_min", 0 < self.layer_min <= self.layer_max, "must be in (0, layer_max]"),
            ("layer_max", self.layer_max <= 1, "must be <= 1"),
            ("layer_crop", crop_ok(self.layer_crop), "must be (lo, hi) with 0 < lo <= hi <= 1"),
            ("bg_crop", crop_ok(self.bg_crop), "must be (lo, hi) with 0 < lo <= hi <= 1"),
            ("bg_scale", self.bg_scale >= 1, "must be >= 1"),
            ("bg_fraction", 0 <= self.bg_fraction <= 1, "must be in [0, 1]"),
            ("min_texture", self.min_texture >= 0, "must be >= 0"),
            ("min_visible", 1 <= self.min_visible <= self.length, "must be in [1, length]"),
            ("camera_shake", self.camera_shake >= 0, "must be >= 0"),
            ("blur_samples", self.blur_samples >= 2, "must be >= 2"),
            ("shutter", 0 < self.shutter <= 1, "must be in (0, 1]"),
        ]
        for name, ok, what in checks:
            if not ok:
                raise ValueError(f"RealTextureConfig.{name} {what}, got {getattr(self, name)!r}")


def synthetic_config(cfg: RealTextureConfig, num_layers: int) -> SyntheticConfig:
    """The procedural generator's settings that drive the motions and the point sampler."""
    return SyntheticConfig(
        height=cfg.size[0], width=cfg.size[1], length=cfg.length, num_layers=num_layers,
        num_points=cfg.num_points, motion_scale=cfg.motion_scale, projective=cfg.projective_layers,
        sprite_min=cfg.layer_min, sprite_max=cfg.layer_max, bg_fraction=cfg.bg_fraction,
        camera_shake=cfg.camera_shake,
    )


def _rngs(cfg: RealTextureConfig, seed: Any) -> tuple[np.random.Generator, np.random.Generator]:
    entropy = [int(cfg.seed), *(int(s) for s in np.atleast_1d(seed))]
    a, b = np.random.SeedSequence(entropy).spawn(2)
    return np.random.default_rng(a), np.random.default_rng(b)


# ---- real textures ------------------------------------------------------------------------


def real_crop(img: np.ndarray, h: int, w: int, rng: np.random.Generator, window: tuple[float, float]) -> np.ndarray:
    """float32 [h, w, 3]: a random window of ``img`` (same aspect as (h, w)) resized to (h, w).

    The window's linear size is a random fraction in ``window`` of the largest one that fits.
    """
    ih, iw = img.shape[:2]
    f = rng.uniform(*window)
    s = max(h / ih, w / iw) / f  # texture px per source px
    wh, ww = min(ih, max(1, int(round(h / s)))), min(iw, max(1, int(round(w / s))))
    y0, x0 = int(rng.integers(0, ih - wh + 1)), int(rng.integers(0, iw - ww + 1))
    crop = img[y0 : y0 + wh, x0 : x0 + ww]
    interp = cv2.INTER_AREA if (wh >= h and ww >= w) else cv2.INTER_CUBIC
    out = cv2.resize(crop.astype(np.float32), (w, h), interpolation=interp)
    return np.clip(out, 0, 255).astype(np.float32)


def _pick_frames(n_pool: int, groups: Sequence[int] | None, n_layers: int, rng: np.random.Generator) -> tuple[int, list[int]]:
    """A background frame and one source frame per layer: other videos first, then other frames."""
    if n_pool == 0:
        raise ValueError("make_real_texture_clip: the frame pool is empty")
    g = np.asarray(groups if groups is not None else np.arange(n_pool))
    if len(g) != n_pool:
        raise ValueError(f"make_real_texture_clip: {len(g)} group ids for {n_pool} pool frames")
    bg = int(rng.integers(n_pool))
    others = [np.flatnonzero(g != g[bg]), np.setdiff1d(np.flatnonzero(g == g[bg]), [bg]), np.array([bg])]
    picks: list[int] = []
    for cand in others:
        picks += [int(c) for c in rng.permutation(cand)[: n_layers - len(picks)]]
    picks = (picks * n_layers)[:n_layers]  # tiny pools: repeat frames
    return bg, [int(p) for p in rng.permutation(picks)]


def _background_extent(scene: Scene, cfg: RealTextureConfig) -> tuple[int, int]:
    """Texture (h, w) that covers the frame at every time (blur sub-frames included), with margin."""
    t = np.linspace(-0.5, cfg.length - 0.5, 4 * cfg.length + 1)
    inv = np.linalg.inv(scene.background.matrices(t))  # frame -> texture
    h, w = cfg.size
    corners = np.array([[0, 0], [w, 0], [0, h], [w, h]], dtype=np.float64)
    hom = homogeneous_points(corners, inv[:, None])  # [T', 4, 3]
    if (hom[..., 2] <= 0.05).any():
        raise ValueError("camera path too projective: the frame sees the plane's horizon")
    rel = np.abs(hom[..., :2] / hom[..., 2:3] - scene.background.anchor)  # from the texture centre
    margin = 3.0  # bilinear support and rounding
    th = max(int(np.ceil(2 * (rel[..., 1].max() + margin))), int(np.ceil(cfg.bg_scale * h)))
    tw = max(int(np.ceil(2 * (rel[..., 0].max() + margin))), int(np.ceil(cfg.bg_scale * w)))
    return th, tw


def _add_camera_tilt(scene: Scene, cfg: RealTextureConfig, rng: np.random.Generator) -> None:
    """Smooth perspective tilt (params g1, g2) on the background path, about the texture centre."""
    h, w = cfg.size
    gx, gy = cfg.camera_tilt / (w / 2), cfg.camera_tilt / (h / 2)
    path = scene.background.path
    m, k = min(cfg.motion_scale, 1.0), path.amp.shape[0]  # |g| <= (0.4 + 0.3 + 0.3) * (gx, gy)
    path.base[6], path.base[7] = rng.uniform(-0.4, 0.4, size=2) * [gx, gy]
    path.amp[:, 6] = rng.uniform(0, 1, size=k) * 0.3 * m * gx / k
    path.amp[:, 7] = rng.uniform(0, 1, size=k) * 0.3 * m * gy / k
    path.velocity[6:8] = rng.uniform(-0.3, 0.3, size=2) * m * np.array([gx, gy]) / max(cfg.length - 1, 1)


def build_real_scene(frames_pool: Sequence[np.ndarray], cfg: RealTextureConfig, seed: Any,
                     groups: Sequence[int] | None = None) -> Scene:
    """The clip's scene: synthetic motions, real textures (the scene half of `make_real_texture_clip`)."""
    rng, _ = _rngs(cfg, seed)
    nl = cfg.num_layers
    n_layers = int(rng.integers(nl[0], nl[1] + 1)) if isinstance(nl, tuple) else nl
    bg_i, layer_is = _pick_frames(len(frames_pool), groups, n_layers, rng)
    pool = [np.asarray(f) for f in frames_pool]
    for i in {bg_i, *layer_is}:
        if pool[i].dtype != np.uint8 or pool[i].ndim != 3 or pool[i].shape[2] != 3:
            raise ValueError(f"frames_pool[{i}] must be uint8 [H,W,3] RGB, got {pool[i].dtype} {pool[i].shape}")
    sprites = iter(layer_is)

    def texture_fn(r: np.random.Generator, h: int, w: int, role: str) -> np.ndarray:
        if role == "background":  # replaced below once the full camera path is known
            return np.zeros((h, w, 3), np.float32)
        return real_crop(pool[next(sprites)], h, w, r, cfg.layer_crop)

    scene = build_scene(synthetic_config(cfg, n_layers), rng, texture_fn=texture_fn)
    if cfg.projective_camera and cfg.camera_tilt > 0:
        _add_camera_tilt(scene, cfg, rng)
    th, tw = _background_extent(scene, cfg)
    scene.background.texture = real_crop(pool[bg_i], th, tw, rng, cfg.bg_crop)  # anchor = centre: path unchanged
    return scene


def render_scene(scene: Scene, cfg: RealTextureConfig) -> np.ndarray:
    """float32 [T, H, W, 3] in [0, 255] (full homographies, optional motion blur)."""
    blur = cfg.blur_samples if cfg.motion_blur else 1
    return render(scene, np.arange(cfg.length, dtype=np.float64), blur, cfg.shutter, perspective_background=True)


def local_std(texture: np.ndarray, k: int = 7) -> np.ndarray:
    """float32 [h, w]: std of the grey texture over a k x k window."""
    g = texture.mean(axis=-1).astype(np.float32)
    m = cv2.boxFilter(g, -1, (k, k), borderType=cv2.BORDER_REFLECT_101)
    m2 = cv2.boxFilter(g * g, -1, (k, k), borderType=cv2.BORDER_REFLECT_101)
    return np.sqrt(np.maximum(m2 - m * m, 0))


def sample_tracks(scene: Scene, cfg: RealTextureConfig, seed: Any) -> tuple[np.ndarray, ...]:
    """(owner int [N] (-1 = background), src [N, 2] texture (x, y), tracks [N, T, 2], occluded [N, T])."""
    _, rng = _rngs(cfg, seed)
    n, n_layers = cfg.num_points, len(scene.layers)
    owner, src = sample_surface_points(scene, synthetic_config(cfg, n_layers), 6 * n + 64, rng)
    tracks, occ = project_points(scene, owner, src, np.arange(cfg.length, dtype=np.float64))
    planes = [scene.background, *scene.layers]
    textured = np.zeros(len(owner), bool)
    for o in np.unique(owner):
        sel = owner == o
        textured[sel] = sample_bilinear(local_std(planes[o + 1].texture), src[sel, 0], src[sel, 1]) >= cfg.min_texture
    ok = textured & ((~occ).sum(axis=1) >= cfg.min_visible)
    bg, fg = np.flatnonzero(ok & (owner < 0)), np.flatnonzero(ok & (owner >= 0))
    want_bg = n if n_layers == 0 else int(round(cfg.bg_fraction * n))
    k_fg = min(n - min(want_bg, len(bg)), len(fg))
    k_bg = min(n - k_fg, len(bg))
    idx = np.sort(np.concatenate([rng.choice(bg, k_bg, replace=False), rng.choice(fg, k_fg, replace=False)]))
    if len(idx) == 0:
        raise ValueError("no trackable point: the pool frames are too flat (lower min_texture)")
    return owner[idx], src[idx], tracks[idx], occ[idx]


def to_uint8(video: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(video), 0, 255).astype(np.uint8)


def make_real_texture_clip(frames_pool: Sequence[np.ndarray], cfg: RealTextureConfig | None = None, seed: Any = 0,
                           groups: Sequence[int] | None = None, name: str | None = None) -> LabeledClip:
    """One labeled clip from real frames (uint8 RGB images of any size); a pure function of its inputs.

    ``groups``: optional video id per pool frame, so layers come from other videos than the
    background when possible. ``name`` becomes the clip's source (its TAP-Vid pickle key).
    """
    cfg = cfg or RealTextureConfig()
    scene = build_real_scene(frames_pool, cfg, seed, groups)
    video = to_uint8(render_scene(scene, cfg))
    _, _, tracks, occ = sample_tracks(scene, cfg, seed)
    query, tracks, occ = sample_queries_first(tracks, occ)
    tag = "-".join(str(int(s)) for s in np.atleast_1d(seed))
    return LabeledClip(video=video, tracks=tracks.astype(np.float32), occluded=occ, query_points=query,
                       source=name or f"real_texture_{cfg.seed}_{tag}")


def spaced_ranks(n: int, k: int, skip_ends: float = 0.05) -> np.ndarray:
    """k evenly spaced positions (float ranks) among n frames, ``skip_ends`` of them left out at either end."""
    lo, hi = int(skip_ends * n), max(int(skip_ends * n) + 1, n - int(skip_ends * n))
    return np.linspace(lo, hi - 1, min(k, hi - lo))


def load_frame_pool(paths: Sequence[str | FsPath], frames_per_video: int = 12, max_side: int | None = 960,
                    skip_ends: float = 0.05) -> tuple[list[np.ndarray], list[int]]:
    """Evenly spaced frames of each video (decoding only those): (frames, video index per frame)."""
    from bootstap.data.media.video_streams import StreamError, decode_frames, probe

    frames, groups = [], []
    for g, p in enumerate(paths):
        try:
            info = probe(str(p))
            want = np.unique(spaced_ranks(info.num_frames, frames_per_video, skip_ends).round().astype(int))
            got = decode_frames(info, want)
        except StreamError as e:
            raise ValueError(f"{p}: {e}") from None
        frames += [resize_max_side(got[int(i)], max_side) for i in want]
        groups += [g] * len(want)
    return frames, groups


def clip_stats(clips: Sequence[LabeledClip]) -> dict[str, float]:
    """Points, visible fraction and mean visible motion (px/frame) over clips."""
    pts = sum(len(c.tracks) for c in clips)
    vis = np.concatenate([(~c.occluded).ravel() for c in clips]) if clips else np.zeros(0, bool)
    steps = []
    for c in clips:
        both = ~c.occluded[:, 1:] & ~c.occluded[:, :-1]
        steps.append(np.linalg.norm(np.diff(c.tracks, axis=1), axis=-1)[both])
    steps_all = np.concatenate(steps) if steps else np.zeros(0)
    return {"clips": len(clips), "points": pts, "visible_fraction": float(vis.mean()) if vis.size else 0.0,
            "mean_motion_px": float(steps_all.mean()) if steps_all.size else 0.0,
            "p95_motion_px": float(np.percentile(steps_all, 95)) if steps_all.size else 0.0}


__all__ = [
    "RealTextureConfig", "synthetic_config", "real_crop", "build_real_scene", "render_scene", "sample_tracks",
    "make_real_texture_clip", "load_frame_pool", "spaced_ranks", "clip_stats", "local_std", "to_uint8",
]
