"""Geometry of augment: affine maps, point transforms, and image warps that match them exactly."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

import augment as A

sys.path.insert(0, str(Path(__file__).parent))
from test_augment_blobs import centroids, render_blob_video, well_inside  # noqa: E402

OUT = (256, 256)
STRONG = dict(crop_area=(0.05, 1.0), rotation_deg=20.0, hflip_p=0.5, zoom_out=1.5, zoom_out_p=0.3)


def _corners(w: float, h: float) -> np.ndarray:
    return np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float64)


# --------------------------------------------------------------------------- matrices


def test_crop_matrix_is_the_method_formula():
    rng = np.random.default_rng(0)
    x0, y0, w, h = 37.25, 12.5, 301.0, 177.5
    m = A.crop_matrix(x0, y0, w, h, OUT)
    p = rng.uniform(-50, 900, size=(100, 2))
    expect = np.stack([(p[:, 0] - x0) * 256 / w, (p[:, 1] - y0) * 256 / h], -1)
    np.testing.assert_allclose(A.warp_points(p, m), expect, atol=1e-9)


def test_box_matrix_sends_box_corners_to_output_corners():
    rng = np.random.default_rng(1)
    for _ in range(20):
        cx, cy, w, h = rng.uniform(50, 400), rng.uniform(50, 300), rng.uniform(20, 500), rng.uniform(20, 300)
        ang, flip = rng.uniform(-30, 30), bool(rng.random() < 0.5)
        a = math.radians(ang)
        # Independent construction: box corners rotated counter-clockwise on screen (y down).
        u = np.array([math.cos(a), -math.sin(a)])  # the box's +x axis in the image
        v = np.array([math.sin(a), math.cos(a)])  # the box's +y axis
        corners = np.array([[cx, cy] + sx * w / 2 * u + sy * h / 2 * v for sx, sy in [(-1, -1), (1, -1), (1, 1), (-1, 1)]])
        target = _corners(256, 192)
        if flip:
            target = target[[1, 0, 3, 2]]
        m = A.box_matrix(A.Box(cx, cy, w, h, ang, flip), (192, 256))
        np.testing.assert_allclose(A.warp_points(corners, m), target, atol=1e-9)


def test_sample_affine_default_ranges():
    rng = np.random.default_rng(2)
    H, W = 480, 854
    areas, aspects = [], []
    for _ in range(400):
        m = A.sample_affine(rng, (H, W), OUT)
        src = A.unwarp_points(_corners(256, 256), m)  # the crop box in the input
        assert (src >= -1e-6).all() and (src[:, 0] <= W + 1e-6).all() and (src[:, 1] <= H + 1e-6).all()
        bw, bh = src[1, 0] - src[0, 0], src[3, 1] - src[0, 1]
        assert abs(m[0, 1]) < 1e-12 and abs(m[1, 0]) < 1e-12 and m[0, 0] > 0 and m[1, 1] > 0
        areas.append(bw * bh / (W * H))
        aspects.append((bw / bh) / (W / H))
    areas, aspects = np.array(areas), np.array(aspects)
    assert areas.min() >= 0.3 - 1e-9 and areas.max() <= 1 + 1e-9
    assert areas.min() < 0.33 and areas.max() > 0.9  # the range is covered
    assert aspects.min() >= 0.5 - 1e-9 and aspects.max() <= 2 + 1e-9
    assert aspects.min() < 0.55 and aspects.max() > 1.8
    assert abs(np.median(np.log(aspects))) < 0.15  # log-uniform: symmetric about 1


def test_sample_affine_rotation_flip_zoom_out():
    rng = np.random.default_rng(3)
    H, W = 300, 400
    angles, dets, padded = [], [], 0
    for _ in range(300):
        m = A.sample_affine(rng, (H, W), OUT, rotation_deg=15, hflip_p=0.5, zoom_out=1.25, zoom_out_p=0.5)
        lin = m[:2, :2]
        dets.append(np.linalg.det(lin))
        src = A.unwarp_points(_corners(256, 256), m)
        inside = (src[:, 0] >= -1e-6) & (src[:, 0] <= W + 1e-6) & (src[:, 1] >= -1e-6) & (src[:, 1] <= H + 1e-6)
        area = 256 * 256 / abs(dets[-1]) / (W * H)  # box area / frame area
        if not inside.all():  # padding only ever comes from a zoomed-out view
            padded += 1
            assert 1 - 1e-9 <= area <= 1.25**2 + 1e-9
        else:
            assert 0.3 - 1e-9 <= area <= 1 + 1e-9
        # rotation of the view: angle of the box's x axis in the input
        bx = src[1] - src[0] if dets[-1] > 0 else src[0] - src[1]
        angles.append(math.degrees(math.atan2(-bx[1], bx[0])))
    angles, dets = np.array(angles), np.array(dets)
    assert np.abs(angles).max() <= 15 + 1e-6 and np.abs(angles).max() > 12
    assert 0.35 < (dets < 0).mean() < 0.65  # about half flipped
    assert 0.3 < padded / 300 < 0.7  # about half zoomed out


def test_sample_affine_deterministic_and_validated():
    a = A.sample_affine(np.random.default_rng(7), (100, 200), OUT, **STRONG)
    b = A.sample_affine(np.random.default_rng(7), (100, 200), OUT, **STRONG)
    assert np.array_equal(a, b)
    with pytest.raises(ValueError, match="crop_area"):
        A.sample_affine(np.random.default_rng(0), (100, 200), OUT, crop_area=(0.5, 1.5))
    with pytest.raises(ValueError, match="aspect"):
        A.sample_affine(np.random.default_rng(0), (100, 200), OUT, aspect=(2.0, 1.0))


def test_sample_affine_path_is_linear_and_fits():
    rng = np.random.default_rng(4)
    H, W, T = 480, 854, 24
    for _ in range(20):
        mats = A.sample_affine_path(rng, (H, W), OUT, T, drift=0.3, zoom=0.3)
        assert mats.shape == (T, 3, 3)
        centre = A.unwarp_points(np.broadcast_to([128.0, 128.0], (T, 2)), mats)  # box centres [T, 2]
        size = 256 / np.stack([mats[:, 0, 0], mats[:, 1, 1]], -1)  # box (w, h) [T, 2]
        for q in (centre, size):
            np.testing.assert_allclose(np.diff(q, 2, axis=0), 0, atol=1e-6)  # linear in t
        for t in range(T):
            src = A.unwarp_points(_corners(256, 256), mats[t])
            assert (src >= -1e-6).all() and (src[:, 0] <= W + 1e-6).all() and (src[:, 1] <= H + 1e-6).all()
    moving = A.sample_affine_path(np.random.default_rng(5), (H, W), OUT, T, drift=0.3, zoom=0.3)
    assert not np.allclose(moving[0], moving[-1])
    assert A.sample_affine_path(rng, (H, W), OUT, 1).shape == (1, 3, 3)


# --------------------------------------------------------------------------- points


def test_warp_points_roundtrip_composition_and_broadcast():
    rng = np.random.default_rng(5)
    a = A.sample_affine(rng, (480, 854), OUT, **STRONG)
    b = A.sample_affine(rng, (256, 256), (128, 192), **STRONG)
    p = rng.uniform(-100, 900, size=(7, 5, 2))
    np.testing.assert_allclose(A.unwarp_points(A.warp_points(p, a), a), p, atol=1e-5)
    np.testing.assert_allclose(A.warp_points(A.warp_points(p, a), b), A.warp_points(p, b @ a), atol=1e-9)
    np.testing.assert_allclose(A.invert_affine(a) @ a, np.eye(3), atol=1e-12)
    # independent evaluation of one point
    x, y = p[0, 0]
    np.testing.assert_allclose(A.warp_points(p[0, 0], a), [a[0, 0] * x + a[0, 1] * y + a[0, 2], a[1, 0] * x + a[1, 1] * y + a[1, 2]])
    # per-frame matrices apply along axis -2 of tracks [N, T, 2]
    T = 6
    path = A.sample_affine_path(rng, (480, 854), OUT, T, drift=0.3, zoom=0.3, **STRONG)
    tracks = rng.uniform(0, 800, size=(9, T, 2))
    got = A.warp_points(tracks, path)
    for t in range(T):
        np.testing.assert_allclose(got[:, t], A.warp_points(tracks[:, t], path[t]), atol=1e-12)
    np.testing.assert_allclose(A.unwarp_points(got, path), tracks, atol=1e-5)
    # float32 stays float32; torch in, torch out
    assert A.warp_points(tracks.astype(np.float32), a).dtype == np.float32
    tt = A.warp_points(torch.from_numpy(tracks), torch.from_numpy(path))
    assert torch.is_tensor(tt)
    np.testing.assert_allclose(tt.numpy(), got, atol=1e-9)
    np.testing.assert_allclose(A.invert_affine(torch.from_numpy(path)).numpy(), A.invert_affine(path), atol=1e-12)


def test_inside_view_edges_and_nan():
    pts = np.array([[0, 0], [255.999, 255.999], [256, 10], [10, 256], [-0.001, 10], [0.5, 0.5], [np.nan, 3], [254.9, 100]])
    np.testing.assert_array_equal(A.inside_view(pts, OUT), [1, 1, 0, 0, 0, 1, 0, 1])
    np.testing.assert_array_equal(A.inside_view(pts, OUT, margin=1.0), [0, 0, 0, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal(A.inside_view(np.array([[150.0, 90.0]]), (100, 200)), [1])  # sizes are (h, w)


# --------------------------------------------------------------------------- images


def _blob_errors(size, matrices, sigma, out_size, antialias=True, seed=0, k=4.0):
    """Warp one blob per frame with both implementations; centroid errors vs warp_points."""
    rng = np.random.default_rng(seed)
    mats = np.asarray(matrices)
    n = len(mats) if mats.ndim == 3 else 16
    h, w = size
    centres = np.stack([rng.uniform(4 * sigma, w - 4 * sigma, n), rng.uniform(4 * sigma, h - 4 * sigma, n)], -1)
    video = render_blob_video(size, centres, sigma)
    expect = A.warp_points(centres, mats)
    ok = well_inside(expect, mats, sigma, out_size, k)
    out_np = A.warp_video(video, mats, out_size, antialias=antialias)
    out_t = A.warp_video_torch(torch.from_numpy(video), mats, out_size, antialias=antialias).numpy()
    e_np = np.linalg.norm(centroids(out_np[ok]) - expect[ok], axis=-1)
    e_t = np.linalg.norm(centroids(out_t[ok]) - expect[ok], axis=-1)
    return e_np, e_t


def test_warp_matches_warp_points_random_maps():
    rng = np.random.default_rng(10)
    size = (240, 400)
    errs_np, errs_t = [], []
    for i in range(24):
        if i % 3 == 0:
            mats = A.sample_affine_path(rng, size, OUT, 16, drift=0.3, zoom=0.3, **STRONG)
        else:
            mats = np.broadcast_to(A.sample_affine(rng, size, OUT, **STRONG), (16, 3, 3))
        e_np, e_t = _blob_errors(size, mats, sigma=3.0, out_size=OUT, seed=i)
        errs_np.append(e_np)
        errs_t.append(e_t)
    e_np, e_t = np.concatenate(errs_np), np.concatenate(errs_t)
    print(f"\nblob centroid error, random maps: numpy max {e_np.max():.4f} mean {e_np.mean():.4f} (n={len(e_np)}); "
          f"torch max {e_t.max():.4f} mean {e_t.mean():.4f}")
    assert len(e_np) > 100
    assert e_np.max() < 0.25 and e_t.max() < 0.25
    assert e_np.mean() < 0.05 and e_t.mean() < 0.05


def test_warp_geometry_under_strong_downscale():
    rng = np.random.default_rng(11)
    size = (480, 854)
    errs = []
    for i, out_size in enumerate([(64, 96), (48, 48), (128, 128)]):
        mats = np.broadcast_to(A.sample_affine(rng, size, out_size, rotation_deg=15, crop_area=(0.6, 1.0)), (12, 3, 3))
        assert A.antialias_size(mats[0], size) != size  # the anti-aliasing path is taken
        e_np, e_t = _blob_errors(size, mats, sigma=8.0, out_size=out_size, seed=i, k=3.0)
        errs += [e_np, e_t]
    # and the plain full-frame resize (cv2.resize INTER_AREA / its torch twin)
    e_np, e_t = _blob_errors(size, np.broadcast_to(A.resize_matrix(size, (64, 64)), (12, 3, 3)), 8.0, (64, 64), seed=9, k=3.0)
    errs += [e_np, e_t]
    e = np.concatenate(errs)
    print(f"\nblob centroid error, 7-13x downscales: max {e.max():.4f} mean {e.mean():.4f} (n={len(e)})")
    assert len(e) > 40 and e.max() < 0.25


def test_antialias_suppresses_aliasing():
    # vertical stripes of period 2 px: any faithful 6x shrink is flat grey
    img = np.zeros((240, 480, 3), np.uint8)
    img[:, ::2] = 255
    video = img[None]
    m = A.crop_matrix(3.3, 1.7, 470.0, 230.0, (40, 80))
    for warp in (A.warp_video, lambda v, mm, s, antialias: A.warp_video_torch(torch.from_numpy(v), mm, s, antialias).numpy()):
        smooth = warp(video, m, (40, 80), antialias=True)[0, 2:-2, 2:-2].astype(np.float64)
        aliased = warp(video, m, (40, 80), antialias=False)[0, 2:-2, 2:-2].astype(np.float64)
        assert abs(smooth.mean() - 127.5) < 3 and smooth.std() < 8
        assert aliased.std() > 30 and aliased.std() > 5 * smooth.std()


def test_torch_and_numpy_warps_agree():
    rng = np.random.default_rng(12)
    # smooth texture: low-pass noise
    noise = rng.random((6, 60, 100, 3)).astype(np.float32)
    video = np.stack([cv2.resize(f, (400, 240), interpolation=cv2.INTER_CUBIC) for f in noise])
    video = np.clip(video * 255, 0, 255).astype(np.uint8)
    for i in range(6):
        m = A.sample_affine(rng, (240, 400), OUT, **STRONG) if i else A.crop_matrix(20.25, 10.5, 200, 150, OUT)
        a = A.warp_video(video, m, OUT).astype(np.float64)
        b = A.warp_video_torch(torch.from_numpy(video), m, OUT).numpy().astype(np.float64)
        shrinks = A.antialias_size(m, (240, 400)) != (240, 400)
        diff = np.abs(a - b).mean()
        assert diff < (2.0 if shrinks else 0.6), (i, diff)
    # float input gives float output, same geometry
    f = A.warp_video_torch(torch.from_numpy(video).float(), m, OUT)
    assert f.dtype == torch.float32 and np.abs(f.numpy() - b).max() < 0.51


def test_torch_batched_per_clip_and_per_frame():
    rng = np.random.default_rng(13)
    B, T = 3, 4
    video = rng.integers(0, 256, size=(B, T, 120, 200, 3), dtype=np.uint8)
    per_clip = np.stack([A.sample_affine(rng, (120, 200), (64, 64), **STRONG) for _ in range(B)])[:, None]  # (B,1,3,3)
    per_frame = np.stack([A.sample_affine_path(rng, (120, 200), (64, 64), T, drift=0.3, zoom=0.3) for _ in range(B)])
    vt = torch.from_numpy(video)
    for mats in (per_clip, per_frame):
        out = A.warp_video_torch(vt, mats, (64, 64))
        assert out.shape == (B, T, 64, 64, 3) and out.dtype == torch.uint8
        for b in range(B):
            single = A.warp_video_torch(vt[b], np.broadcast_to(mats[b], (T, 3, 3)), (64, 64))
            assert (out[b].int() - single.int()).abs().max() <= 1
    shared = A.warp_video_torch(vt, per_frame[0], (64, 64))  # (T,3,3) shared by all clips
    assert (shared[1].int() - A.warp_video_torch(vt[1], per_frame[0], (64, 64)).int()).abs().max() <= 1


def test_padding_starts_exactly_at_the_image_boundary():
    rng = np.random.default_rng(16)
    size = (150, 250)
    flat = np.full((1, *size, 3), 200, np.uint8)
    xs, ys = np.meshgrid(np.arange(256) + 0.5, np.arange(256) + 0.5)
    centres = np.stack([xs, ys], -1)
    for _ in range(4):
        m = A.sample_affine(rng, size, OUT, zoom_out=1.5, zoom_out_p=1.0, rotation_deg=20)
        src = A.unwarp_points(centres, m)
        inside = (src[..., 0] >= 0) & (src[..., 0] <= size[1]) & (src[..., 1] >= 0) & (src[..., 1] <= size[0])
        assert 0.05 < (~inside).mean() < 0.95
        for out in (A.warp_video(flat, m, OUT)[0], A.warp_video_torch(torch.from_numpy(flat), m, OUT)[0].numpy()):
            assert (out[inside] == 200).all() and (out[~inside] == 0).all()


def test_composed_warps_match_product_matrix():
    rng = np.random.default_rng(14)
    size, mid = (240, 400), (300, 300)
    a = A.sample_affine(rng, size, mid, crop_area=(0.5, 1.0), rotation_deg=10)
    b = A.sample_affine(rng, mid, OUT, crop_area=(0.6, 1.0), rotation_deg=10, hflip_p=1.0)
    centres = np.stack([rng.uniform(30, 370, 16), rng.uniform(30, 210, 16)], -1)
    video = render_blob_video(size, centres, 3.0)
    twice = A.warp_video(A.warp_video(video, a, mid), b, OUT)
    expect = A.warp_points(A.warp_points(centres, a), b)
    np.testing.assert_allclose(expect, A.warp_points(centres, b @ a), atol=1e-9)
    ok = well_inside(expect, np.broadcast_to(b @ a, (16, 3, 3)), 3.0, OUT)
    assert ok.sum() >= 4
    assert np.linalg.norm(centroids(twice[ok]) - expect[ok], axis=-1).max() < 0.25


@pytest.mark.gpu
def test_torch_warp_on_gpu_matches_cpu():
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    rng = np.random.default_rng(15)
    video = torch.from_numpy(rng.integers(0, 256, size=(2, 8, 240, 400, 3), dtype=np.uint8))
    mats = np.stack([A.sample_affine_path(rng, (240, 400), OUT, 8, **STRONG) for _ in range(2)])
    cpu = A.warp_video_torch(video, mats, OUT)
    gpu = A.warp_video_torch(video.cuda(), torch.from_numpy(mats).cuda(), OUT).cpu()
    assert (cpu.int() - gpu.int()).abs().float().mean() < 0.5  # CPU rounds its pre-resize to uint8
