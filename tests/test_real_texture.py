"""Real-texture clips: exact tracks (rendered dot == track), z-order occlusion, determinism, pickle."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from bootstap.data.labeled.real_texture import (
    RealTextureConfig, build_real_scene, clip_stats, load_frame_pool, make_real_texture_clip, render_scene,
    sample_tracks, to_uint8,
)
from bootstap.data.labeled.synth_scene import project_points
from bootstap.data.labeled.synth_textures import value_noise
from bootstap.data.labeled.tapvid import load_tapvid, write_tapvid_pickle

cv2.setNumThreads(1)

SMALL = RealTextureConfig(size=(96, 128), length=12, num_layers=2, num_points=64, motion_scale=1.5)


def fake_pool(seed: int = 0) -> list[np.ndarray]:
    """Stand-in "real" frames: smooth colour noise of assorted sizes (some smaller than the background)."""
    rng = np.random.default_rng(seed)
    sizes = [(120, 160), (200, 150), (260, 340), (90, 90)]
    return [(np.stack([value_noise(rng, h, w, cell=rng.uniform(8, 30)) for _ in range(3)], -1) * 255).astype(np.uint8)
            for h, w in sizes]


def gaussian_dot(h: int, w: int, x: float, y: float, sigma: float = 1.0, amp: float = 200.0) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    g = amp * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma**2))
    return np.repeat(g[..., None], 3, axis=2).astype(np.float32)


def centroid(img: np.ndarray) -> np.ndarray:
    g = img[..., 0].astype(np.float64)
    g = np.where(g > 0.02 * g.max(), g, 0.0)
    yy, xx = np.mgrid[0 : g.shape[0], 0 : g.shape[1]] + 0.5
    return np.array([(g * xx).sum() / g.sum(), (g * yy).sum() / g.sum()])


def dot_errors(scene, cfg: RealTextureConfig, rng: np.random.Generator) -> list[float]:
    """Paint a dot at a known texture point of every plane; |centroid(render difference) - GT track| per frame.

    Frames are skipped where the dot or a ring around it (radius 3 and 5 texture px) is occluded,
    out of view, or within 5 px of the frame border.
    """
    h, w = cfg.size
    times = np.arange(cfg.length, dtype=np.float64)
    base = render_scene(scene, cfg)
    ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    ring = np.concatenate([r * np.stack([np.cos(ang), np.sin(ang)], -1) for r in (3.0, 5.0)])
    errs = []
    for owner, plane in enumerate([scene.background, *scene.layers], start=-1):
        th, tw = plane.texture.shape[:2]
        if owner < 0:  # the texture point seen at the frame centre at t = 0, off the pixel grid
            inv = np.linalg.inv(plane.matrices(np.zeros(1))[0])
            q = inv @ [w / 2, h / 2, 1.0]
            p = q[:2] / q[2] + rng.uniform(-3, 3, size=2)
        else:  # a layer point at least 7 px inside its alpha mask
            inside = cv2.distanceTransform((plane.alpha >= 0.999).astype(np.uint8), cv2.DIST_L2, 5)
            ys, xs = np.nonzero(inside >= 7)
            if not len(ys):
                continue
            j = int(rng.integers(len(ys)))
            p = np.array([xs[j] + rng.uniform(0, 1), ys[j] + rng.uniform(0, 1)])
        original = plane.texture
        plane.texture = original + gaussian_dot(th, tw, *p)
        diff = render_scene(scene, cfg) - base
        plane.texture = original
        pts = np.concatenate([p[None], p + ring])
        tr, occ = project_points(scene, np.full(len(pts), owner), pts, times)
        for k in range(cfg.length):
            x, y = tr[0, k]
            if occ[:, k].any() or not (5 < x < w - 5 and 5 < y < h - 5):
                continue
            errs.append(float(np.hypot(*(centroid(diff[k]) - tr[0, k]))))
    return errs


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="RealTextureConfig.size"):
        RealTextureConfig(size=(8, 64))
    with pytest.raises(ValueError, match="RealTextureConfig.num_layers"):
        RealTextureConfig(num_layers=(3, 1))
    with pytest.raises(ValueError, match="RealTextureConfig.layer_crop"):
        RealTextureConfig(layer_crop=(0.5, 1.5))


@pytest.mark.parametrize("projective", [True, False])
def test_rendered_dot_lands_on_track(projective):
    cfg = RealTextureConfig(size=(96, 128), length=12, num_layers=2, num_points=32, motion_scale=1.5,
                            projective_camera=projective, projective_layers=projective, camera_tilt=0.15)
    pool, errs = fake_pool(), []
    for seed in range(3):
        errs += dot_errors(build_real_scene(pool, cfg, seed), cfg, np.random.default_rng(seed))
    assert len(errs) > 40
    assert max(errs) < 0.3, f"max dot-vs-track error {max(errs):.3f} px (mean {np.mean(errs):.3f})"


def test_occlusion_flags_follow_z_order():
    """A visible point shows its own plane's colour; an occluded in-frame point shows another plane's."""
    palette = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 0]], np.float32)
    cfg = RealTextureConfig(size=(96, 128), length=12, num_layers=3, num_points=96, motion_scale=1.5,
                            layer_min=0.35, layer_max=0.6)
    pool = fake_pool(1)
    own, other, n_vis, n_occ = 0, 0, 0, 0
    for seed in range(5):
        scene = build_real_scene(pool, cfg, seed)
        owner, _, tracks, occ = sample_tracks(scene, cfg, seed)  # sampled on the real textures
        for li, plane in enumerate([scene.background, *scene.layers]):
            plane.texture = np.broadcast_to(palette[li], plane.texture.shape).astype(np.float32)
        video = render_scene(scene, cfg)
        x, y = tracks[..., 0], tracks[..., 1]
        inside = (x >= 0) & (x < cfg.size[1]) & (y >= 0) & (y < cfg.size[0])
        n, t = np.nonzero(inside)
        pix = video[t, y[n, t].astype(int), x[n, t].astype(int)]
        nearest = np.argmin(((pix[:, None, :] - palette[None]) ** 2).sum(-1), axis=1)
        is_own, vis = nearest == owner[n] + 1, ~occ[n, t]
        own += int((is_own & vis).sum())
        other += int((~is_own & ~vis).sum())
        n_vis += int(vis.sum())
        n_occ += int((~vis).sum())
    assert n_vis > 1000 and n_occ > 100, (n_vis, n_occ)
    assert own / n_vis > 0.98 and other / n_occ > 0.95, (own / n_vis, other / n_occ)


def test_deterministic_per_seed_and_consistent_with_the_parts():
    pool = fake_pool()
    a, b, c = (make_real_texture_clip(pool, SMALL, s) for s in (4, 4, 5))
    for f in ("video", "tracks", "occluded", "query_points"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    assert not np.array_equal(a.video, c.video)
    assert a.video.shape == (12, 96, 128, 3) and a.video.dtype == np.uint8
    assert a.tracks.shape == (64, 12, 2) and a.tracks.dtype == np.float32 and a.occluded.dtype == bool
    assert ((~a.occluded).sum(axis=1) >= SMALL.min_visible).all()
    t = a.query_points[:, 0].astype(int)  # TAP-Vid 'first': the first visible frame
    assert np.array_equal(t, np.argmax(~a.occluded, axis=1))
    np.testing.assert_allclose(a.query_points[:, 1:], a.tracks[np.arange(64), t])
    # the clip is exactly the tested pieces: render of build_real_scene, tracks of sample_tracks
    scene = build_real_scene(pool, SMALL, 4)
    assert np.array_equal(a.video, to_uint8(render_scene(scene, SMALL)))
    owner, _, tracks, occ = sample_tracks(scene, SMALL, 4)
    assert np.array_equal(a.tracks, tracks) and np.array_equal(a.occluded, occ)
    assert (owner < 0).any() and (owner >= 0).any()
    # a different base seed in the config gives a different clip
    other = make_real_texture_clip(pool, RealTextureConfig(**{**SMALL.__dict__, "seed": 1}), 4)
    assert not np.array_equal(a.video, other.video)


def test_layers_prefer_other_videos_and_layer_range():
    from bootstap.data.labeled.real_texture import _pick_frames

    groups = [0, 0, 0, 1, 1]
    for s in range(20):
        bg, layers = _pick_frames(5, groups, 2, np.random.default_rng(s))
        assert all(groups[i] != groups[bg] for i in layers)  # two frames of the other video exist
        bg, layers = _pick_frames(5, groups, 4, np.random.default_rng(s))
        assert bg not in layers and len(set(layers)) == 4  # then other frames of the same video
    assert _pick_frames(1, None, 3, np.random.default_rng(0)) == (0, [0, 0, 0])  # tiny pool: repeats
    pool = fake_pool()
    cfg = RealTextureConfig(size=(64, 64), length=4, num_layers=(1, 3), num_points=16)
    counts = {len(build_real_scene(pool, cfg, s).layers) for s in range(12)}
    assert counts == {1, 2, 3}


def test_pickle_round_trip(tmp_path):
    cfg = RealTextureConfig(num_points=48)  # full size: 256 x 256, T = 24
    pool = fake_pool(2)
    clips = [make_real_texture_clip(pool, cfg, s, name=f"rt_{s:04d}") for s in range(2)]
    path = tmp_path / "real_texture.pkl"
    write_tapvid_pickle(path, clips, layout="davis")
    loaded = load_tapvid(path, "first", (256, 256))
    assert [c.source for c in loaded] == ["rt_0000", "rt_0001"]
    for got, want in zip(loaded, clips):
        assert np.array_equal(got.video, want.video)
        np.testing.assert_allclose(got.tracks, want.tracks, atol=1e-4)
        assert np.array_equal(got.occluded, want.occluded)
        np.testing.assert_allclose(got.query_points, want.query_points, atol=1e-4)


def test_real_videos(shared_videos):
    paths = [shared_videos / "backpack.mp4", shared_videos / "apple.mp4"]
    if not all(p.exists() for p in paths):
        pytest.skip(f"backpack.mp4 / apple.mp4 not found in {shared_videos}")
    pool, groups = load_frame_pool(paths, frames_per_video=3, max_side=640)
    assert sorted(set(groups)) == [0, 1] and all(f.dtype == np.uint8 and f.ndim == 3 for f in pool)
    cfg = RealTextureConfig(size=(128, 128), length=8, num_layers=2, num_points=32)
    clips = [make_real_texture_clip(pool, cfg, s, groups=groups) for s in range(2)]
    for c in clips:
        assert c.video.shape == (8, 128, 128, 3) and c.tracks.shape == (32, 8, 2)
    stats = clip_stats(clips)
    assert stats["points"] == 64 and stats["visible_fraction"] > 0.4 and stats["mean_motion_px"] > 0.2
    errs = dot_errors(build_real_scene(pool, cfg, 0, groups), cfg, np.random.default_rng(0))
    assert len(errs) > 5 and max(errs) < 0.3
