"""Affine maps between raster images: construction, random sampling, and point transforms.

Conventions (method.md §B): raster coordinates, pixel i spans [i, i+1) with its centre at
i + 0.5, an image of size (H, W) spans [0, W] x [0, H]. Sizes are (height, width). A matrix is
a float64 3x3 array mapping homogeneous input raster points [x, y, 1] (column vectors) to
output raster points; per-frame maps are stacked as (T, 3, 3). Composition: warping by A then
by B is warping by B @ A.

The random view is a (possibly rotated, possibly larger-than-the-image) box in the input,
mapped onto the whole output. Its size is given as an area fraction and an aspect ratio
*relative to the full frame*: aspect 1 means the box has the frame's shape, so the student's
view differs from the teacher's plain full-frame resize by a zoom and a shift only.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

Size = tuple[int, int]  # (height, width)

_MAX_ATTEMPTS = 100  # rejection-sampling attempts for a box that fits, then fall back


@dataclasses.dataclass(frozen=True)
class Box:
    """A rectangle in input raster coordinates: centre, size, rotation, and a mirror flag.

    The box is rotated by `angle_deg` (counter-clockwise on screen, i.e. from +x towards -y)
    about its centre; `hflip` mirrors the output horizontally.
    """

    cx: float
    cy: float
    w: float
    h: float
    angle_deg: float = 0.0
    hflip: bool = False

    def extent(self) -> tuple[float, float]:
        """Width and height of the axis-aligned bounding box of the (rotated) box."""
        c, s = abs(math.cos(math.radians(self.angle_deg))), abs(math.sin(math.radians(self.angle_deg)))
        return c * self.w + s * self.h, s * self.w + c * self.h


def translate_matrix(tx: float, ty: float) -> np.ndarray:
    return np.array([[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]])


def scale_matrix(sx: float, sy: float) -> np.ndarray:
    return np.array([[sx, 0.0, 0.0], [0.0, sy, 0.0], [0.0, 0.0, 1.0]])


def rotation_matrix(angle_deg: float) -> np.ndarray:
    """Rotation about the origin by angle_deg, counter-clockwise on screen (y points down)."""
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def resize_matrix(in_size: Size, out_size: Size) -> np.ndarray:
    """The plain full-frame resize: x' = x * W'/W, y' = y * H'/H."""
    return scale_matrix(out_size[1] / in_size[1], out_size[0] / in_size[0])


def box_matrix(box: Box, out_size: Size) -> np.ndarray:
    """The map sending `box` (input raster) onto the whole output image [0, W'] x [0, H'].

    For an unrotated box with top-left (x0, y0) this is x' = (x - x0) * W'/w, y' = (y - y0) * H'/h
    (method.md §E.4 step 4).
    """
    oh, ow = out_size
    m = translate_matrix(ow / 2, oh / 2) @ scale_matrix(ow / box.w, oh / box.h)
    m = m @ rotation_matrix(-box.angle_deg) @ translate_matrix(-box.cx, -box.cy)
    if box.hflip:
        m = np.array([[-1.0, 0.0, ow], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) @ m
    return m


def crop_matrix(x0: float, y0: float, w: float, h: float, out_size: Size) -> np.ndarray:
    """Axis-aligned crop box (top-left x0, y0; size w x h in input pixels) resized to out_size."""
    return box_matrix(Box(x0 + w / 2, y0 + h / 2, w, h), out_size)


def invert_affine(matrix: Any) -> Any:
    """Inverse of an affine matrix (3, 3) or a stack (..., 3, 3); numpy or torch in, same out."""
    if _is_torch(matrix):
        import torch

        m, inv, zeros = matrix, torch.linalg.inv, torch.zeros_like
    else:
        m, inv, zeros = np.asarray(matrix, dtype=np.float64), np.linalg.inv, np.zeros_like
    lin_inv = inv(m[..., :2, :2])
    out = zeros(m)
    out[..., :2, :2] = lin_inv
    out[..., :2, 2] = -(lin_inv @ m[..., :2, 2:3])[..., 0]
    out[..., 2, 2] = 1
    return out


def homogeneous_points(points: Any, matrix: Any) -> Any:
    """matrix @ [x, y, 1] for (x, y) points [..., 2] -> [..., 3] (numpy float64, or torch).

    matrix: (3, 3), or a stack (..., 3, 3) whose leading shape broadcasts against
    points.shape[:-1] (numpy rules, aligned from the right). Torch points give a torch result in
    their dtype on their device; anything else is computed in float64.
    """
    if _is_torch(points):
        import torch

        m = torch.as_tensor(matrix, dtype=points.dtype, device=points.device)
        return (m[..., :2] @ points[..., None])[..., 0] + m[..., 2]
    if _is_torch(matrix):
        matrix = matrix.detach().cpu().numpy()
    m = np.asarray(matrix, dtype=np.float64)
    return (m[..., :2] @ np.asarray(points, dtype=np.float64)[..., None])[..., 0] + m[..., 2]


def warp_points(points: Any, matrix: Any) -> Any:
    """Map (x, y) raster points through a 3x3 matrix: affine, or projective (divided by w).

    points: [..., 2] numpy array or torch tensor. matrix: (3, 3), or a stack (..., 3, 3) whose
    leading shape broadcasts against points.shape[:-1] (numpy rules, aligned from the right).
    So a per-frame (T, 3, 3) applies along the points' axis -2: tracks [N, T, 2] map frame t
    through matrix[t]. Floating dtypes are kept (the maths is float64 for numpy); integer
    points come back float64. Torch points give a torch result on their device. The one
    implementation of "a point through a matrix" in the project (an affine matrix's w is
    exactly 1, so the division changes nothing there).
    """
    h = homogeneous_points(points, matrix)
    out = h[..., :2] / h[..., 2:]
    if _is_torch(points):
        return out
    p = np.asarray(points)
    return out.astype(p.dtype if np.issubdtype(p.dtype, np.floating) else np.float64, copy=False)


def unwarp_points(points: Any, matrix: Any) -> Any:
    """Inverse of warp_points: map output raster points back to the input."""
    return warp_points(points, invert_affine(matrix))


def inside_view(points: Any, size: Size, margin: float = 0.0) -> Any:
    """Bool mask [...]: the (x, y) point lies in [margin, W - margin) x [margin, H - margin).

    The project's one border rule (raster pixels, method.md §B): pixel i spans [i, i+1), so a
    point is inside a W x H view when 0 <= x < W and 0 <= y < H; x = W is past the last pixel.
    Points outside (or NaN) become "not visible" targets; their coordinates are left as they are.
    """
    h, w = size
    x, y = points[..., 0], points[..., 1]
    return (x >= margin) & (x < w - margin) & (y >= margin) & (y < h - margin)


def _is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch")


# ---------------------------------------------------------------------------------------------
# Random sampling


def _check_range(name: str, r: tuple[float, float], lo_min: float = -math.inf) -> tuple[float, float]:
    lo, hi = float(r[0]), float(r[1])
    if not lo <= hi or lo < lo_min:
        raise ValueError(f"{name}: expected a range lo <= hi with lo >= {lo_min}, got {r}")
    return lo, hi


def _place(rng: np.random.Generator, extent: float, size: float) -> float:
    """Centre coordinate of a box of this extent, uniform wherever it fits in [0, size].

    A box larger than the image (zoom-out) is placed anywhere it still contains the image.
    """
    a, b = extent / 2, size - extent / 2
    return float(rng.uniform(min(a, b), max(a, b)))


def sample_box(
    rng: np.random.Generator,
    in_size: Size,
    *,
    crop_area: tuple[float, float] = (0.3, 1.0),
    aspect: tuple[float, float] = (0.5, 2.0),
    zoom_out: float = 1.0,
    zoom_out_p: float = 0.5,
    rotation_deg: float = 0.0,
    hflip_p: float = 0.0,
) -> Box:
    """A random view box; see sample_affine for the meaning of the ranges."""
    a_lo, a_hi = _check_range("crop_area", crop_area, 0.0)
    r_lo, r_hi = _check_range("aspect", aspect, 0.0)
    if a_lo <= 0 or a_hi > 1:
        raise ValueError(f"crop_area: fractions must lie in (0, 1], got {crop_area}")
    if r_lo <= 0:
        raise ValueError(f"aspect: ratios must be > 0, got {aspect}")
    if zoom_out < 1:
        raise ValueError(f"zoom_out: max scale must be >= 1, got {zoom_out}")
    H, W = float(in_size[0]), float(in_size[1])

    angle = float(rng.uniform(-rotation_deg, rotation_deg)) if rotation_deg > 0 else 0.0
    hflip = bool(rng.random() < hflip_p) if hflip_p > 0 else False
    zoomed = zoom_out > 1 and zoom_out_p > 0 and bool(rng.random() < zoom_out_p)

    if zoomed:
        # Zoom-out: the box is the whole frame scaled up by s, with aspect jitter; padded.
        s = float(rng.uniform(1.0, zoom_out))
        r = math.exp(rng.uniform(math.log(r_lo), math.log(r_hi)))
        w, h = W * s * math.sqrt(r), H * s / math.sqrt(r)
    else:
        # Crop: rejection-sample (area, aspect) until the (rotated) box fits in the image.
        for _ in range(_MAX_ATTEMPTS):
            a = float(rng.uniform(a_lo, a_hi))
            r = math.exp(rng.uniform(math.log(r_lo), math.log(r_hi)))
            w, h = W * math.sqrt(a * r), H * math.sqrt(a / r)
            ex, ey = Box(0, 0, w, h, angle).extent()
            if ex <= W * (1 + 1e-9) and ey <= H * (1 + 1e-9):
                break
        else:  # nothing fitted: shrink the last box until it does (keeps its aspect)
            ex, ey = Box(0, 0, w, h, angle).extent()
            k = min(W / ex, H / ey)
            w, h = w * k, h * k

    ex, ey = Box(0, 0, w, h, angle).extent()
    return Box(_place(rng, ex, W), _place(rng, ey, H), w, h, angle, hflip)


def sample_affine(rng: np.random.Generator, in_size: Size, out_size: Size, **ranges: Any) -> np.ndarray:
    """A random affine map (3, 3) from input raster (x, y) to output raster (x, y).

    ranges (all optional):
      crop_area=(0.3, 1.0)  area of the box as a fraction of the frame, uniform;
      aspect=(0.5, 2.0)     box aspect relative to the frame's, log-uniform;
      zoom_out=1.0          max linear scale of a zoomed-out view (> 1 enables it): the box is the
                            whole frame scaled by U[1, zoom_out] (with the aspect jitter), padded;
      zoom_out_p=0.5        probability of a zoomed-out view when zoom_out > 1;
      rotation_deg=0.0      rotation uniform in [-rotation_deg, rotation_deg] about the box centre;
      hflip_p=0.0           probability of a horizontal mirror of the view.
    A cropped box is placed uniformly wherever its (rotated) bounding box fits in the frame.
    """
    return box_matrix(sample_box(rng, in_size, **ranges), out_size)


def sample_affine_path(
    rng: np.random.Generator,
    in_size: Size,
    out_size: Size,
    num_frames: int,
    *,
    drift: float = 0.1,
    zoom: float = 0.1,
    **ranges: Any,
) -> np.ndarray:
    """One matrix per frame (T, 3, 3) along a smooth, linear-in-time path of view boxes.

    A start box is drawn as in sample_affine. The end box is scaled by a factor log-uniform in
    [1/(1+zoom), 1+zoom] and its centre moved by up to `drift` times the box size along each
    axis (uniform), then clamped to where it fits; frame t uses the linear interpolation of the
    two boxes' centres and sizes at t / (T - 1). Rotation and flip stay fixed over the clip.
    """
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    if drift < 0 or zoom < 0:
        raise ValueError(f"drift and zoom must be >= 0, got drift={drift}, zoom={zoom}")
    b0 = sample_box(rng, in_size, **ranges)
    H, W = float(in_size[0]), float(in_size[1])
    z = math.exp(rng.uniform(-math.log1p(zoom), math.log1p(zoom)))
    ex0, ey0 = b0.extent()
    if ex0 <= W * (1 + 1e-9) and ey0 <= H * (1 + 1e-9):  # a crop stays a crop
        z = min(z, W / ex0, H / ey0)
    w1, h1 = b0.w * z, b0.h * z
    ex1, ey1 = ex0 * z, ey0 * z
    dx, dy = rng.uniform(-drift, drift, size=2) * (b0.w, b0.h)
    cx1 = float(np.clip(b0.cx + dx, *sorted((ex1 / 2, W - ex1 / 2))))
    cy1 = float(np.clip(b0.cy + dy, *sorted((ey1 / 2, H - ey1 / 2))))
    u = np.linspace(0.0, 1.0, num_frames) if num_frames > 1 else np.zeros(1)
    mats = [
        box_matrix(
            Box(
                b0.cx + t * (cx1 - b0.cx),
                b0.cy + t * (cy1 - b0.cy),
                b0.w + t * (w1 - b0.w),
                b0.h + t * (h1 - b0.h),
                b0.angle_deg,
                b0.hflip,
            ),
            out_size,
        )
        for t in u
    ]
    return np.stack(mats)


def similarity_matrix(scale: float, angle_deg: float, shift: tuple[float, float], in_size: Size,
                      out_size: Size) -> np.ndarray:
    """Scale and rotate (counter-clockwise on screen) about the input centre, which lands at the
    output centre + shift (x, y, output pixels)."""
    (h, w), (oh, ow) = in_size, out_size
    return (translate_matrix(ow / 2 + shift[0], oh / 2 + shift[1]) @ scale_matrix(scale, scale)
            @ rotation_matrix(angle_deg) @ translate_matrix(-w / 2, -h / 2))


def sample_similarity_path(
    rng: np.random.Generator,
    in_size: Size,
    out_size: Size,
    num_frames: int,
    *,
    max_rotation_deg: float = 10.0,
    scale_range: tuple[float, float] = (0.85, 1.15),
    max_shift_frac: float = 0.08,
) -> np.ndarray:
    """(T, 3, 3) similarity maps whose parameters move linearly from a random start to a random end.

    Each end draws a scale (uniform in scale_range; > 1 zooms in), a rotation (uniform in
    ±max_rotation_deg) and a shift of the centre (uniform in ±max_shift_frac of the output size,
    per axis); frame t interpolates them at t / (T - 1). A tracker that never moves is then
    not equivariant, which a constant warp would let pass.
    """
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    oh, ow = out_size
    ends = [(rng.uniform(*scale_range), rng.uniform(-max_rotation_deg, max_rotation_deg),
             rng.uniform(-1, 1, size=2) * max_shift_frac * np.array([ow, oh])) for _ in range(2)]
    (s0, a0, d0), (s1, a1, d1) = ends
    u = np.linspace(0.0, 1.0, num_frames) if num_frames > 1 else np.zeros(1)
    return np.stack([similarity_matrix(s0 + k * (s1 - s0), a0 + k * (a1 - a0), d0 + k * (d1 - d0), in_size, out_size)
                     for k in u])
