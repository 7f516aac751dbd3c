"""Blob helpers for the augment geometry tests, and checks of the measuring instrument itself.

Gaussian blobs at sub-pixel raster positions (one per frame) and their intensity centroids.
"""

from __future__ import annotations

import numpy as np


def render_blob_video(size, centres, sigma, peak=250.0):
    """uint8 [K, H, W, 3]: frame k holds one isotropic Gaussian blob at raster centre centres[k].

    Computed independently of augment: pixel (i, j) has its centre at raster (j + 0.5, i + 0.5).
    """
    h, w = size
    xs = np.arange(w) + 0.5
    ys = np.arange(h) + 0.5
    c = np.asarray(centres, np.float64)
    gx = np.exp(-((xs[None, :] - c[:, :1]) ** 2) / (2 * sigma**2))  # [K, W]
    gy = np.exp(-((ys[None, :] - c[:, 1:]) ** 2) / (2 * sigma**2))  # [K, H]
    img = peak * gy[:, :, None] * gx[:, None, :]
    img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    return np.repeat(img[..., None], 3, axis=-1)


def centroids(video):
    """Intensity centroid (x, y) of each frame [K, H, W, C], raster coordinates, [K, 2]."""
    a = np.asarray(video, np.float64)
    if a.ndim == 4:
        a = a.mean(-1)
    xs = np.arange(a.shape[2]) + 0.5
    ys = np.arange(a.shape[1]) + 0.5
    m = a.sum((1, 2))
    return np.stack([(a.sum(1) * xs).sum(-1) / m, (a.sum(2) * ys).sum(-1) / m], -1)


def well_inside(points, matrices, sigma, out_size, k=5.0):
    """[K] bool: the warped blob (std sigma*||L[row]|| per output axis) lies k std inside the frame."""
    lin = np.broadcast_to(np.asarray(matrices)[..., :2, :2], (len(points), 2, 2))
    sx = k * sigma * np.linalg.norm(lin[:, 0, :], axis=-1) + 1
    sy = k * sigma * np.linalg.norm(lin[:, 1, :], axis=-1) + 1
    h, w = out_size
    x, y = points[:, 0], points[:, 1]
    return (x > sx) & (x < w - sx) & (y > sy) & (y < h - sy)


# --------------------------------------------------------------------------- self-checks


def test_centroid_recovers_subpixel_centres():
    rng = np.random.default_rng(0)
    centres = np.stack([rng.uniform(20, 180, 32), rng.uniform(20, 100, 32)], -1)
    for sigma in (1.0, 3.0, 8.0):
        got = centroids(render_blob_video((120, 200), centres if sigma < 8 else centres.clip(40, 80), sigma))
        want = centres if sigma < 8 else centres.clip(40, 80)
        assert np.abs(got - want).max() < 0.02, sigma


def test_centroid_sees_a_quarter_pixel_shift():
    c = np.array([[50.3, 40.7], [50.55, 40.7], [50.3, 40.95]])
    got = centroids(render_blob_video((80, 100), c, 2.0))
    np.testing.assert_allclose(got[1] - got[0], [0.25, 0.0], atol=0.01)
    np.testing.assert_allclose(got[2] - got[0], [0.0, 0.25], atol=0.01)
