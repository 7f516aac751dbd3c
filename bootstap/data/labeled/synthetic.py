"""Built-in labeled synthetic clips (no Blender, no downloads) and a synthetic "real" stream.

`generate_clip(cfg, seed)` builds a 2.5D scene (synth_scene.py) of ``num_layers`` textured
sprites (ellipses, polygons, blobs with anti-aliased alpha) on smooth random projective paths
over a background texture larger than the frame, seen through a moving affine camera window
(pan, zoom, roll). Ground truth is exact: each track is a surface point moved by its plane's
transform; it is occluded outside the frame or under a higher layer. Points are sampled on
the background and on every layer (about ``bg_fraction`` of them on the background), more
candidates than needed (2x); queries follow the §D.2 mixture (`queries.sample_training_queries`,
padded by repetition to exactly ``num_points`` in the rare case of too few usable tracks).

Sources:

* `SyntheticSource`: endless `LabeledClip`s. Clip ``k`` of global worker ``g`` is global index
  ``g + k * (world_size * num_workers)`` and is seeded by ``(split, seed, index)``, so workers
  are disjoint, resume needs only the next index, and ``split='val'`` is a separate fixed set
  (`validation_set`).
* `SyntheticRealSource`: endless unlabeled `Clip`s in a different style that stands in for real
  footage (`target_domain_config`): ``cells``/``marble``/``noise`` textures instead of
  ``noise``/``gradient``/``stripes``/``checker``; a muted ``natural`` palette instead of vivid
  random RGB; hand-held camera shake (1.5 px high-frequency jitter); always motion-blurred; and
  a sensor model: defocus blur (sigma 0.7 px), vignetting (-25 % at the corners) and Gaussian
  read noise (sigma 4 / 255). Its seeds use a third split code, so it never repeats a train or
  val clip.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Iterator

import cv2
import numpy as np

from bootstap.data.core.partition import SlotSource
from augment.affine import warp_points
from bootstap.data.core.queries import sample_training_queries
from bootstap.data.labeled.synth_scene import NUM_PARAMS, Path, Plane, Scene, project_points, render, sample_bilinear
from bootstap.data.labeled.synth_textures import FAMILIES, PALETTES, SHAPES, random_texture, shape_mask
from bootstap.data.core.types import Clip, LabeledClip, SkipLog

SPLITS = {"train": 0, "val": 1, "real": 2}
TextureFn = Callable[[np.random.Generator, int, int, str], np.ndarray]  # (rng, h, w, role) -> texture


@dataclasses.dataclass
class SyntheticConfig:
    """Generator settings. Sizes are pixels; motions are per frame and scale with motion_scale."""

    height: int = 256
    width: int = 256
    length: int = 24
    num_layers: int = 4  # sprites per clip, z-order = creation order
    num_points: int = 256  # tracks (= queries) per clip
    motion_scale: float = 1.0  # 0 = static scene; multiplies every velocity and wave amplitude
    projective: bool = True  # sprites get a mild perspective tilt (else affine only)
    motion_blur: bool = False
    blur_samples: int = 5  # sub-frame renders averaged per frame when motion_blur
    shutter: float = 0.5  # exposure as a fraction of the frame interval
    sprite_min: float = 0.15  # sprite size range, fraction of min(height, width)
    sprite_max: float = 0.5
    bg_fraction: float = 0.4  # share of candidate points on the background
    p_first: float = 0.8  # query mixture, method.md §D.2
    textures: tuple[str, ...] = ("noise", "gradient", "stripes", "checker")
    shapes: tuple[str, ...] = ("ellipse", "polygon", "blob")
    palette: str = "vivid"
    camera_shake: float = 0.0  # px amplitude of high-frequency camera jitter
    camera_tilt: float = 0.0  # smooth perspective tilt of the background: max change of scale across half the frame
    sensor_noise: float = 0.0  # Gaussian noise std, 0..255 units
    defocus: float = 0.0  # Gaussian blur sigma (px) applied to the rendered frames
    vignette: float = 0.0  # relative darkening at the image corners
    fps: float = 24.0  # nominal frame rate (timestamps of SyntheticRealSource clips)

    def __post_init__(self) -> None:
        self.textures, self.shapes = tuple(self.textures), tuple(self.shapes)
        checks = [
            ("height", self.height >= 16, "must be >= 16"),
            ("width", self.width >= 16, "must be >= 16"),
            ("length", self.length >= 2, "must be >= 2"),
            ("num_layers", self.num_layers >= 0, "must be >= 0"),
            ("num_points", self.num_points >= 1, "must be >= 1"),
            ("motion_scale", self.motion_scale >= 0, "must be >= 0"),
            ("blur_samples", self.blur_samples >= 2, "must be >= 2"),
            ("shutter", 0 < self.shutter <= 1, "must be in (0, 1]"),
            ("sprite_min", 0 < self.sprite_min <= self.sprite_max, "must be in (0, sprite_max]"),
            ("sprite_max", self.sprite_max <= 1, "must be <= 1"),
            ("bg_fraction", 0 <= self.bg_fraction <= 1, "must be in [0, 1]"),
            ("p_first", 0 <= self.p_first <= 1, "must be in [0, 1]"),
            ("textures", bool(self.textures) and set(self.textures) <= set(FAMILIES), f"must be a non-empty subset of {FAMILIES}"),
            ("shapes", bool(self.shapes) and set(self.shapes) <= set(SHAPES), f"must be a non-empty subset of {SHAPES}"),
            ("palette", self.palette in PALETTES, f"must be one of {PALETTES}"),
            ("camera_shake", self.camera_shake >= 0, "must be >= 0"),
            ("camera_tilt", 0 <= self.camera_tilt <= 0.3, "must be in [0, 0.3]"),
            ("sensor_noise", self.sensor_noise >= 0, "must be >= 0"),
            ("defocus", self.defocus >= 0, "must be >= 0"),
            ("vignette", 0 <= self.vignette < 1, "must be in [0, 1)"),
            ("fps", self.fps > 0, "must be > 0"),
        ]
        for name, ok, what in checks:
            if not ok:
                raise ValueError(f"SyntheticConfig.{name} {what}, got {getattr(self, name)!r}")


def target_domain_config(height: int = 256, width: int = 256, length: int = 24, **overrides: Any) -> SyntheticConfig:
    """The differently-styled stand-in for real footage (see the module docstring)."""
    base = dict(
        height=height, width=width, length=length, num_layers=3, textures=("cells", "marble", "noise"),
        palette="natural", camera_shake=1.5, motion_blur=True, blur_samples=3, sensor_noise=4.0,
        defocus=0.7, vignette=0.25, sprite_min=0.2, sprite_max=0.6,
    )
    base.update(overrides)
    return SyntheticConfig(**base)


# ---- scene sampling -----------------------------------------------------------------------


def _waves(rng: np.random.Generator, k: int, amp: np.ndarray, period: tuple[float, float]) -> tuple[np.ndarray, ...]:
    """k sinusoid components per parameter with amplitudes up to ``amp`` [P]."""
    a = rng.uniform(0, 1, size=(k, NUM_PARAMS)) * amp
    f = 2 * np.pi / rng.uniform(*period, size=(k, NUM_PARAMS))
    ph = rng.uniform(0, 2 * np.pi, size=(k, NUM_PARAMS))
    return a, f, ph


def _camera(cfg: SyntheticConfig, rng: np.random.Generator, *, texture_fn: TextureFn | None = None) -> Plane:
    h, w, t, s, ms = cfg.height, cfg.width, cfg.length, min(cfg.height, cfg.width), cfg.motion_scale
    speed, ang = ms * rng.uniform(0, 0.02) * s, rng.uniform(0, 2 * np.pi)
    vel = np.zeros(NUM_PARAMS)
    vel[:2] = speed * np.cos(ang), speed * np.sin(ang)
    vel[2] = ms * rng.normal(0, 0.002)
    vel[3] = vel[4] = ms * rng.normal(0, 0.002)
    amp = np.zeros(NUM_PARAMS)
    amp[:2], amp[2], amp[3] = ms * 0.03 * s, ms * 0.03, ms * 0.04
    gx, gy, m = cfg.camera_tilt / (w / 2), cfg.camera_tilt / (h / 2), min(ms, 1.0)
    amp[6], amp[7] = 0.15 * m * gx, 0.15 * m * gy  # perspective waves (zero without camera_tilt)
    a, f, ph = _waves(rng, 2, amp, (20, 80))
    a[:, 4], f[:, 4], ph[:, 4] = a[:, 3], f[:, 3], ph[:, 3]  # isotropic zoom
    if cfg.camera_shake > 0:  # hand-held jitter: periods of 2-4 frames
        shake = np.zeros(NUM_PARAMS)
        shake[:2] = cfg.camera_shake
        sa, sf, sp = _waves(rng, 3, shake, (2.0, 4.0))
        a, f, ph = np.concatenate([a, sa]), np.concatenate([f, sf]), np.concatenate([ph, sp])
    travel = speed * (t - 1) + 2 * amp[0] + 2 * cfg.camera_shake
    base = np.zeros(NUM_PARAMS)
    base[0], base[1] = w / 2 - vel[0] * (t - 1) / 2, h / 2 - vel[1] * (t - 1) / 2
    base[2] = ms * rng.normal(0, 0.05)
    base[3] = base[4] = rng.normal(0, 0.05)
    if cfg.camera_tilt > 0:  # perspective (g1, g2) about the texture centre: |g| * half-size <= tilt
        base[6], base[7] = rng.uniform(-0.4, 0.4, size=2) * [gx, gy]
        vel[6:8] = rng.uniform(-0.3, 0.3, size=2) * m * np.array([gx, gy]) / max(t - 1, 1)
        travel += cfg.camera_tilt * max(h, w)
    th, tw = int(h * 1.3 + 2 * travel), int(w * 1.3 + 2 * travel)
    tex = random_texture(rng, th, tw, cfg.textures, cfg.palette) if texture_fn is None else texture_fn(rng, th, tw, "background")
    return Plane(texture=tex, path=Path(base, vel, a, f, ph))


def _sprite(cfg: SyntheticConfig, rng: np.random.Generator, *, texture_fn: TextureFn | None = None) -> Plane:
    h, w, s, ms = cfg.height, cfg.width, min(cfg.height, cfg.width), cfg.motion_scale
    size = rng.uniform(cfg.sprite_min, cfg.sprite_max) * s
    aspect = rng.uniform(0.6, 1.6)
    sh, sw = max(4, int(round(size * np.sqrt(aspect)))), max(4, int(round(size / np.sqrt(aspect))))
    tex = random_texture(rng, sh, sw, cfg.textures, cfg.palette) if texture_fn is None else texture_fn(rng, sh, sw, "sprite")
    alpha = shape_mask(rng, sh, sw, str(rng.choice(cfg.shapes)))
    speed, ang = ms * rng.uniform(0, 0.04) * s, rng.uniform(0, 2 * np.pi)
    base = np.zeros(NUM_PARAMS)
    base[0], base[1] = rng.uniform(-0.1, 1.1) * w, rng.uniform(-0.1, 1.1) * h
    base[2] = rng.uniform(0, 2 * np.pi)
    base[3], base[4] = rng.normal(0, 0.1, size=2)
    base[5] = rng.normal(0, 0.1)
    vel = np.zeros(NUM_PARAMS)
    vel[:2] = speed * np.cos(ang), speed * np.sin(ang)
    vel[2] = ms * rng.normal(0, 0.02)
    vel[3] = vel[4] = ms * rng.normal(0, 0.004)
    amp = np.zeros(NUM_PARAMS)
    amp[:2], amp[2], amp[3:5], amp[5] = ms * 0.08 * s, ms * 0.2, ms * 0.1, ms * 0.05
    if cfg.projective:
        gx, gy = 0.2 / (sw / 2), 0.2 / (sh / 2)  # |g| * half-size <= 0.3 with the waves: denominators > 0
        base[6], base[7] = rng.uniform(-gx, gx), rng.uniform(-gy, gy)
        amp[6], amp[7] = min(ms, 1.0) * 0.5 * gx, min(ms, 1.0) * 0.5 * gy
    a, f, ph = _waves(rng, 2, amp, (15, 60))
    return Plane(texture=tex, alpha=alpha, path=Path(base, vel, a, f, ph))


def build_scene(cfg: SyntheticConfig, rng: np.random.Generator, *, texture_fn: TextureFn | None = None) -> Scene:
    """A random background camera path and ``num_layers`` sprites.

    ``texture_fn(rng, h, w, role)`` (role 'background' or 'sprite'), when given, supplies each
    plane's float32 [h, w, 3] texture instead of `random_texture` (real_texture.py); None keeps
    the procedural generator unchanged.
    """
    bg = _camera(cfg, rng, texture_fn=texture_fn)
    return Scene(cfg.height, cfg.width, bg, [_sprite(cfg, rng, texture_fn=texture_fn) for _ in range(cfg.num_layers)])


def sample_surface_points(scene: Scene, cfg: SyntheticConfig, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` candidate surface points: owner int [n] (-1 = background) and texture (x, y) [n, 2]."""
    n_layers = len(scene.layers)
    n_bg = n if n_layers == 0 else int(round(cfg.bg_fraction * n))
    owners, srcs = [], []
    # background: a frame position at t = 0 (70 %) or a random frame, pulled back into the texture
    t = np.where(rng.random(n_bg) < 0.7, 0, rng.integers(0, cfg.length, size=n_bg)).astype(np.float64)
    xy = rng.uniform(0, 1, size=(n_bg, 2)) * [scene.width, scene.height]
    inv = np.linalg.inv(scene.background.matrices(t))  # [n_bg, 3, 3]
    owners.append(np.full(n_bg, -1))
    srcs.append(warp_points(xy, inv))
    per_layer = np.full(n_layers, (n - n_bg) // max(n_layers, 1))
    per_layer[: (n - n_bg) - per_layer.sum()] += 1
    for li, (layer, k) in enumerate(zip(scene.layers, per_layer)):
        lh, lw = layer.alpha.shape
        got = np.zeros((0, 2))
        for _ in range(6):  # rejection sampling of interior points (alpha ~ 1)
            cand = rng.uniform(0, 1, size=(4 * k + 8, 2)) * [lw, lh]
            keep = sample_bilinear(layer.alpha, cand[:, 0], cand[:, 1]) >= 0.99
            got = np.concatenate([got, cand[keep]])
            if len(got) >= k:
                break
        got = got[:k]
        owners.append(np.full(len(got), li))
        srcs.append(got)
    return np.concatenate(owners), np.concatenate(srcs)


def _sensor(video: np.ndarray, cfg: SyntheticConfig, rng: np.random.Generator) -> np.ndarray:
    if cfg.defocus > 0:
        for k in range(len(video)):
            video[k] = cv2.GaussianBlur(video[k], (0, 0), cfg.defocus)
    if cfg.vignette > 0:
        y, x = np.mgrid[0 : cfg.height, 0 : cfg.width].astype(np.float32)
        r2 = ((x + 0.5) / cfg.width - 0.5) ** 2 + ((y + 0.5) / cfg.height - 0.5) ** 2
        video *= (1.0 - cfg.vignette * r2 / 0.5)[None, :, :, None]
    if cfg.sensor_noise > 0:
        video += rng.normal(0, cfg.sensor_noise, size=video.shape).astype(np.float32)
    return np.clip(np.rint(video), 0, 255).astype(np.uint8)


def render_video(scene: Scene, cfg: SyntheticConfig, rng: np.random.Generator) -> np.ndarray:
    """uint8 [T, H, W, 3] frames of a scene, with blur and the sensor model of ``cfg``."""
    blur = cfg.blur_samples if cfg.motion_blur else 1
    video = render(scene, np.arange(cfg.length, dtype=np.float64), blur, cfg.shutter,
                   perspective_background=cfg.camera_tilt > 0)
    return _sensor(video, cfg, rng)


def _rngs(seed: Any, n: int) -> list[np.random.Generator]:
    return [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]


def generate_clip(cfg: SyntheticConfig, seed: int | list[int]) -> LabeledClip:
    """One labeled clip; a pure function of (cfg, seed)."""
    scene_rng, point_rng, noise_rng = _rngs(seed, 3)
    scene = build_scene(cfg, scene_rng)
    video = render_video(scene, cfg, noise_rng)
    n_cand = max(2 * cfg.num_points, cfg.num_points + 64)
    owner, src = sample_surface_points(scene, cfg, n_cand, point_rng)
    tracks, occ = project_points(scene, owner, src, np.arange(cfg.length, dtype=np.float64))
    idx, query = sample_training_queries(tracks, occ, cfg.num_points, point_rng, cfg.p_first, pad=True)
    return LabeledClip(video=video, tracks=tracks[idx], occluded=occ[idx], query_points=query,
                       source=f"synthetic:{seed}")


def generate_video(cfg: SyntheticConfig, seed: int | list[int]) -> np.ndarray:
    """Only the frames of a clip (no labels), uint8 [T, H, W, 3]."""
    scene_rng, _, noise_rng = _rngs(seed, 3)
    return render_video(build_scene(cfg, scene_rng), cfg, noise_rng)


def validation_set(cfg: SyntheticConfig, n: int, seed: int = 0) -> list[LabeledClip]:
    """The first ``n`` clips of the fixed validation split."""
    return [generate_clip(cfg, [SPLITS["val"], seed, i]) for i in range(n)]


class SyntheticSource(SlotSource):
    """Endless, resumable `LabeledClip` stream (state = the next local index)."""

    def __init__(self, cfg: SyntheticConfig, seed: int = 0, rank: int = 0, world_size: int = 1, worker: int = 0,
                 num_workers: int = 1, split: str = "train") -> None:
        if split not in ("train", "val"):
            raise ValueError(f"split must be 'train' or 'val', got {split!r}")
        super().__init__(f"synthetic-{split}", rank, world_size, worker, num_workers)
        self.cfg, self.seed, self.split = cfg, int(seed), split
        self.index = 0

    def global_index(self, local: int) -> int:
        return self.reader.index + local * self.reader.count

    def make(self, global_index: int) -> Any:
        return generate_clip(self.cfg, [SPLITS[self.split], self.seed, global_index])

    def __iter__(self) -> Iterator[Any]:
        self.refresh_reader()  # a DataLoader worker's copy gets its own slot
        while True:
            g = self.global_index(self.index)
            self.index += 1
            yield self.make(g)

    def state_dict(self) -> dict[str, Any]:
        return {"index": self.index}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.index = int(state["index"])


class SyntheticRealSource(SyntheticSource):
    """Endless unlabeled `Clip`s in the target-domain style (a stand-in real stream)."""

    def __init__(self, cfg: SyntheticConfig | None = None, seed: int = 0, rank: int = 0, world_size: int = 1,
                 worker: int = 0, num_workers: int = 1) -> None:
        super().__init__(cfg or target_domain_config(), seed, rank, world_size, worker, num_workers)
        self.split = "real"
        self.skips = SkipLog("synthetic-real")

    def make(self, global_index: int) -> Clip:
        frames = generate_video(self.cfg, [SPLITS["real"], self.seed, global_index])
        ts = np.arange(self.cfg.length, dtype=np.float64) / self.cfg.fps
        return Clip(frames=frames, timestamps=ts, source=f"synthetic-real:{self.seed}:{global_index}")


__all__ = [
    "SyntheticConfig", "target_domain_config", "build_scene", "sample_surface_points", "render_video",
    "generate_clip", "generate_video", "validation_set", "SyntheticSource", "SyntheticRealSource",
]
