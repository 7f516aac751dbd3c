"""A 2.5D synthetic scene: textured layers on smooth projective paths over a panning background.

Geometry (raster convention, method.md §B: pixel i spans [i, i+1), centre i + 0.5):

* Each plane (the background and every sprite layer) has a texture in its own raster
  coordinates and a path: a 3x3 homography ``M(t)`` from texture raster coordinates to frame
  raster coordinates, a smooth function of continuous time t (in frames).
* A surface point ``p`` of a plane is at ``M(t) p`` in frame t: that *is* the ground-truth
  track, so it is exact by construction (points go through matrices with `augment.affine`).
* Rendering uses OpenCV, whose coordinates are pixel indices (pixel centre at the integer):
  index = raster - 0.5, so OpenCV gets ``T(-0.5) M T(+0.5)`` (`to_cv`). tests/test_synthetic.py
  checks that a rendered dot lands on its track within 0.25 px.
* Z-order is the layer order (layer 0 just above the background). A point is occluded when it
  is outside the frame or when a higher layer's alpha at that frame position is > 0.5.
* Motion blur averages renders at sub-frame times ``t + shutter * (k / (K-1) - 1/2)``; the
  labels are at the frame time t (the centre of the exposure).

Paths: each transform parameter is ``base + velocity * t + sum_k a_k sin(w_k t + phi_k)``.
Parameters are (tx, ty, rotation, log-scale x, log-scale y, shear, g1, g2) composed as
``T(tx, ty) R Sh S P T(-anchor)`` where P = [[1,0,0],[0,1,0],[g1,g2,1]] is a mild perspective
tilt about the anchor (the plane's centre).
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from augment.affine import homogeneous_points, inside_view, warp_points

NUM_PARAMS = 8  # tx, ty, rot, log_sx, log_sy, shear, g1, g2


@dataclasses.dataclass
class Path:
    """Smooth random transform parameters as functions of time (frames)."""

    base: np.ndarray  # [P]
    velocity: np.ndarray  # [P] per frame
    amp: np.ndarray  # [K, P]
    freq: np.ndarray  # [K, P] radians per frame
    phase: np.ndarray  # [K, P]

    def params(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)[:, None, None]  # [T,1,1]
        wave = (self.amp * np.sin(self.freq * t + self.phase)).sum(axis=1)  # [T,P]
        return self.base + self.velocity * t[:, 0] + wave


def compose(params: np.ndarray, anchor: np.ndarray) -> np.ndarray:
    """[T, P] parameters -> [T, 3, 3] homographies (texture raster -> frame raster)."""
    n = len(params)
    tx, ty, rot, lsx, lsy, sh, g1, g2 = (params[:, i] for i in range(NUM_PARAMS))
    c, s = np.cos(rot), np.sin(rot)
    sx, sy = np.exp(lsx), np.exp(lsy)
    # linear part L = R @ Sh @ S with Sh = [[1, sh], [0, 1]]
    a = np.empty((n, 2, 2))
    a[:, 0, 0] = c * sx
    a[:, 0, 1] = (c * sh - s) * sy
    a[:, 1, 0] = s * sx
    a[:, 1, 1] = (s * sh + c) * sy
    m = np.zeros((n, 3, 3))
    m[:, :2, :2] = a
    m[:, 0, 2], m[:, 1, 2], m[:, 2, 2] = tx, ty, 1.0
    p = np.tile(np.eye(3), (n, 1, 1))
    p[:, 2, 0], p[:, 2, 1] = g1, g2
    centre = np.eye(3)
    centre[:2, 2] = -np.asarray(anchor, dtype=np.float64)
    return m @ p @ centre


def to_cv(m: np.ndarray) -> np.ndarray:
    """Raster-coordinate homography -> OpenCV pixel-index homography (index = raster - 0.5)."""
    shift = np.array([[1.0, 0, -0.5], [0, 1.0, -0.5], [0, 0, 1.0]])
    unshift = np.array([[1.0, 0, 0.5], [0, 1.0, 0.5], [0, 0, 1.0]])
    return shift @ m @ unshift


@dataclasses.dataclass
class Plane:
    """A textured plane: background (alpha None) or a sprite layer."""

    texture: np.ndarray  # float32 [h, w, 3] in [0, 255]
    path: Path
    alpha: np.ndarray | None = None  # float32 [h, w] in [0, 1]; None = opaque, infinite (background)

    @property
    def anchor(self) -> np.ndarray:
        h, w = self.texture.shape[:2]
        return np.array([w / 2.0, h / 2.0])

    def matrices(self, t: np.ndarray) -> np.ndarray:
        return compose(self.path.params(t), self.anchor)


@dataclasses.dataclass
class Scene:
    """Background plane + sprite layers, bottom to top."""

    height: int
    width: int
    background: Plane
    layers: list[Plane]


def sample_bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear lookup of a 2D array at raster coordinates (x, y); 0 outside the image."""
    h, w = img.shape
    u, v = np.asarray(x) - 0.5, np.asarray(y) - 0.5
    x0, y0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    fx, fy = u - x0, v - y0
    pad = np.pad(img, 1)  # zero border: indices clipped to it read 0 outside the image
    out = np.zeros(np.shape(u), dtype=np.float64)
    for dy, wy in ((0, 1 - fy), (1, fy)):
        for dx, wx in ((0, 1 - fx), (1, fx)):
            yy = np.clip(y0 + dy + 1, 0, h + 1)
            xx = np.clip(x0 + dx + 1, 0, w + 1)
            out += pad[yy, xx] * wy * wx
    return out


def _render_at(scene: Scene, t: np.ndarray, *, perspective_background: bool = False) -> np.ndarray:
    """float32 [len(t), H, W, 3]: one render per time, no blur.

    The background is warped affinely (its projective row ignored) unless ``perspective_background``.
    """
    h, w = scene.height, scene.width
    bg = scene.background
    bg_m = bg.matrices(t)
    layer_ms = [layer.matrices(t) for layer in scene.layers]
    premult = [np.dstack([layer.texture * layer.alpha[..., None], layer.alpha]) for layer in scene.layers]
    out = np.empty((len(t), h, w, 3), dtype=np.float32)
    for k in range(len(t)):
        if perspective_background:
            img = cv2.warpPerspective(bg.texture, to_cv(bg_m[k]), (w, h), flags=cv2.INTER_LINEAR,
                                      borderMode=cv2.BORDER_REFLECT_101)
        else:
            img = cv2.warpAffine(bg.texture, to_cv(bg_m[k])[:2], (w, h), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_REFLECT_101)
        for layer, rgba, ms in zip(scene.layers, premult, layer_ms):
            _composite(img, rgba, ms[k], layer.texture.shape[:2])
        out[k] = img
    return out


def _composite(img: np.ndarray, rgba: np.ndarray, m: np.ndarray, size: tuple[int, int]) -> None:
    """Warp a premultiplied RGBA sprite into its frame bounding box and blend it over ``img``."""
    fh, fw = img.shape[:2]
    sh, sw = size
    corners = warp_points(np.array([[0, 0], [sw, 0], [0, sh], [sw, sh]], dtype=np.float64), m)
    x0, y0 = np.floor(corners.min(axis=0)).astype(int) - 1
    x1, y1 = np.ceil(corners.max(axis=0)).astype(int) + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, fw), min(y1, fh)
    if x1 <= x0 or y1 <= y0:
        return
    roi = np.array([[1.0, 0, -x0], [0, 1.0, -y0], [0, 0, 1.0]]) @ m
    warped = cv2.warpPerspective(rgba, to_cv(roi), (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    region = img[y0:y1, x0:x1]
    region *= 1.0 - warped[..., 3:4]
    region += warped[..., :3]


def render(scene: Scene, times: np.ndarray, blur_samples: int = 1, shutter: float = 0.5, *,
           perspective_background: bool = False) -> np.ndarray:
    """float32 [T, H, W, 3] in [0, 255]; motion blur = mean of ``blur_samples`` sub-frame renders.

    ``perspective_background``: warp the background with its full homography (a projective
    camera, real_texture.py); the default affine warp is what the procedural generator uses.
    """
    times = np.asarray(times, dtype=np.float64)
    if blur_samples <= 1 or shutter <= 0:
        return _render_at(scene, times, perspective_background=perspective_background)
    offs = shutter * (np.arange(blur_samples) / (blur_samples - 1) - 0.5)
    acc = np.zeros((len(times), scene.height, scene.width, 3), dtype=np.float32)
    for o in offs:
        acc += _render_at(scene, times + o, perspective_background=perspective_background)
    return acc / blur_samples


def project_points(
    scene: Scene, owner: np.ndarray, src: np.ndarray, times: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Tracks and occlusion of surface points.

    Args:
      owner: int [N]: -1 = background, l = layer l.
      src: [N, 2] (x, y) raster coordinates in the owner's texture.
      times: [T] frame times.

    Returns: tracks float32 [N, T, 2] (x, y) frame raster; occluded bool [N, T].
    """
    owner = np.asarray(owner)
    n, t = len(owner), len(times)
    tracks = np.zeros((n, t, 2))
    planes = [scene.background, *scene.layers]
    mats = [p.matrices(times) for p in planes]
    for o in np.unique(owner):
        sel = owner == o
        tracks[sel] = warp_points(src[sel][:, None], mats[o + 1])  # [n, 1, 2] through [T, 3, 3]
    occ = ~inside_view(tracks, (scene.height, scene.width))
    for li, layer in enumerate(scene.layers):
        above = owner < li
        if not above.any():
            continue
        inv = np.linalg.inv(mats[li + 1])  # frame -> layer texture
        pts = tracks[above]  # [n', T, 2]
        hom = homogeneous_points(pts, inv)
        den = hom[..., 2]
        safe = np.where(den > 1e-9, den, 1.0)
        covered = sample_bilinear(layer.alpha, hom[..., 0] / safe, hom[..., 1] / safe) > 0.5
        occ[above] |= covered & (den > 1e-9)
    return tracks.astype(np.float32), occ
