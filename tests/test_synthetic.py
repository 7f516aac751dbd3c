"""Synthetic generator: exact labels (rendered dot == track), z-order occlusion, queries, sources."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from bootstap.data.core.queries import eligible_frames, sample_training_queries
from bootstap.data.labeled.synth_scene import project_points, render
from bootstap.data.labeled.synthetic import (
    SyntheticConfig, SyntheticRealSource, SyntheticSource, build_scene, generate_clip, target_domain_config,
    validation_set,
)
from bootstap.data.core.types import Clip, ClipSource, LabeledClip

SMALL = SyntheticConfig(height=64, width=64, length=12, num_layers=3, num_points=48)


def dot_texture(h: int, w: int, x: float, y: float, sigma: float = 1.0) -> np.ndarray:
    """Black texture with a Gaussian dot centred at raster (x, y)."""
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    g = 255.0 * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma**2))
    return np.repeat(g[..., None], 3, axis=2).astype(np.float32)


def centroid(img: np.ndarray) -> np.ndarray:
    g = img[..., 0].astype(np.float64)
    g = np.where(g > 0.02 * g.max(), g, 0.0)
    yy, xx = np.mgrid[0 : g.shape[0], 0 : g.shape[1]] + 0.5
    return np.array([(g * xx).sum() / g.sum(), (g * yy).sum() / g.sum()])


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="SyntheticConfig.height"):
        SyntheticConfig(height=8)
    with pytest.raises(ValueError, match="SyntheticConfig.textures"):
        SyntheticConfig(textures=("photo",))
    with pytest.raises(ValueError, match="SyntheticConfig.sprite_min"):
        SyntheticConfig(sprite_min=0.6, sprite_max=0.5)


def test_deterministic_per_seed_and_well_formed():
    a, b, c = generate_clip(SMALL, 5), generate_clip(SMALL, 5), generate_clip(SMALL, 6)
    for f in ("video", "tracks", "occluded", "query_points"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    assert not np.array_equal(a.video, c.video)
    assert a.video.shape == (12, 64, 64, 3) and a.video.dtype == np.uint8
    assert a.tracks.shape == (48, 12, 2) and a.occluded.dtype == bool
    t = a.query_points[:, 0].astype(int)
    assert np.array_equal(a.query_points[:, 0], t)
    rows = np.arange(48)
    assert not a.occluded[rows, t].any()  # queried where visible
    np.testing.assert_allclose(a.query_points[:, 1:], a.tracks[rows, t])  # (x, y) of the track
    after = np.array([(~a.occluded[i, t[i] + 1 :]).any() for i in rows])
    assert after.all()  # every track is visible again after its query


@pytest.mark.parametrize("projective", [False, True])
def test_rendered_dot_lands_on_track(projective):
    cfg = SyntheticConfig(height=96, width=128, length=12, num_layers=1, motion_scale=1.5, projective=projective)
    checked = 0
    for seed in range(4):
        # background dot, layer invisible
        scene = build_scene(cfg, np.random.default_rng(seed))
        bh, bw = scene.background.texture.shape[:2]
        p = np.array([bw / 2 + 3.3, bh / 2 - 2.7])
        scene.background.texture = dot_texture(bh, bw, *p)
        scene.layers[0].alpha[:] = 0
        frames = render(scene, np.arange(12.0))
        tr, occ = project_points(scene, np.array([-1]), p[None], np.arange(12.0))
        # layer dot on an opaque square sprite over a black background
        scene2 = build_scene(cfg, np.random.default_rng(seed))
        scene2.background.texture[:] = 0
        layer = scene2.layers[0]
        lh, lw = layer.alpha.shape
        q = np.array([lw / 2 + 1.3, lh / 2 - 0.6])
        layer.texture, layer.alpha = dot_texture(lh, lw, *q), np.ones_like(layer.alpha)
        frames2 = render(scene2, np.arange(12.0))
        tr2, occ2 = project_points(scene2, np.array([0]), q[None], np.arange(12.0))
        for video, track, o in ((frames, tr[0], occ[0]), (frames2, tr2[0], occ2[0])):
            for k in range(12):
                x, y = track[k]
                if o[k] or not (5 < x < cfg.width - 5 and 5 < y < cfg.height - 5):
                    continue
                err = np.hypot(*(centroid(video[k]) - track[k]))
                assert err < 0.25, f"seed {seed} frame {k}: dot {centroid(video[k])} vs track {track[k]}"
                checked += 1
    assert checked > 40


def test_motion_blurred_dot_centred_on_track():
    cfg = SyntheticConfig(height=96, width=128, length=8, num_layers=0, projective=False, motion_scale=1.0)
    scene = build_scene(cfg, np.random.default_rng(2))
    bh, bw = scene.background.texture.shape[:2]
    p = np.array([bw / 2, bh / 2])
    scene.background.texture = dot_texture(bh, bw, *p, sigma=1.5)
    frames = render(scene, np.arange(8.0), blur_samples=7, shutter=0.5)
    tr, _ = project_points(scene, np.array([-1]), p[None], np.arange(8.0))
    errs = [np.hypot(*(centroid(frames[k]) - tr[0, k])) for k in range(8)]
    assert max(errs) < 0.25


def test_occlusion_flags_follow_z_order():
    """A visible point shows its own plane's colour; an occluded in-frame point does not."""
    cfg = SyntheticConfig(height=80, width=80, length=10, num_layers=4, motion_scale=1.5, sprite_min=0.3)
    palette = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 0], [255, 0, 255]], np.float32)
    own, other, n_vis, n_occ = 0, 0, 0, 0
    for seed in range(5):
        scene = build_scene(cfg, np.random.default_rng(seed))
        scene.background.texture[:] = palette[0]
        for li, layer in enumerate(scene.layers):
            layer.texture[:] = palette[li + 1]
        video = render(scene, np.arange(10.0))
        from bootstap.data.labeled.synthetic import sample_surface_points

        owner, src = sample_surface_points(scene, cfg, 400, np.random.default_rng(seed))
        tracks, occ = project_points(scene, owner, src, np.arange(10.0))
        x, y = tracks[..., 0], tracks[..., 1]
        inside = (x >= 0) & (x < cfg.width) & (y >= 0) & (y < cfg.height)
        n, t = np.nonzero(inside)
        pix = video[t, y[n, t].astype(int), x[n, t].astype(int)]
        nearest = np.argmin(((pix[:, None, :] - palette[None]) ** 2).sum(-1), axis=1)
        is_own = nearest == owner[n] + 1
        vis = ~occ[n, t]
        own += int((is_own & vis).sum())
        n_vis += int(vis.sum())
        other += int((~is_own & ~vis).sum())
        n_occ += int((~vis).sum())
    assert n_vis > 1000 and n_occ > 300
    assert own / n_vis > 0.98 and other / n_occ > 0.95


def test_points_leave_and_reenter_view():
    cfg = SyntheticConfig(height=64, width=64, length=24, num_layers=2, num_points=64, motion_scale=2.0)
    count = 0
    for seed in range(10):
        c = generate_clip(cfg, seed)
        x, y = c.tracks[..., 0], c.tracks[..., 1]
        outside = (x < 0) | (x >= 64) | (y < 0) | (y >= 64)
        assert c.occluded[outside].all()
        for row_out, row_occ in zip(outside, c.occluded):
            k = np.flatnonzero(row_out)
            if len(k) and (~row_occ[: k[0]]).any() and (~row_occ[k[-1] + 1 :]).any():
                count += 1
    assert count > 0


def test_static_scene_when_motion_scale_zero():
    c = generate_clip(SyntheticConfig(height=48, width=48, length=6, num_points=32, motion_scale=0.0), 1)
    assert np.array_equal(c.video[0], c.video[-1])
    np.testing.assert_allclose(c.tracks, c.tracks[:, :1].repeat(6, axis=1), atol=1e-4)


def test_query_mixture_proportions():
    cfg = SyntheticConfig(height=64, width=64, length=16, num_layers=3, num_points=64)
    t = np.concatenate([generate_clip(cfg, s).query_points[:, 0] for s in range(40)])
    assert len(t) == 40 * 64
    assert abs((t == 0).mean() - 0.8) < 0.03
    assert (t > 0).sum() > 0.15 * len(t)


def test_sample_training_queries_rules():
    occ = np.array([
        [0, 0, 0, 0],  # visible throughout: either component
        [0, 1, 1, 1],  # visible only at 0, never after: unusable
        [1, 0, 1, 0],  # later only, query must be t=1 (t=3 has nothing after)
        [1, 1, 1, 0],  # visible only at the last frame: unusable
    ], dtype=bool)
    tracks = np.arange(4 * 4 * 2, dtype=np.float32).reshape(4, 4, 2)
    assert eligible_frames(occ).tolist() == [[1, 1, 1, 0], [0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0]]
    rng = np.random.default_rng(0)
    for _ in range(50):
        idx, q = sample_training_queries(tracks, occ, 4, rng)
        assert sorted(idx.tolist()) == [0, 2]  # fewer than asked, no padding by default
        for i, (t, x, y) in zip(idx, q):
            assert (x, y) == tuple(tracks[i, int(t)])
            if i == 2:
                assert t == 1
    idx, q = sample_training_queries(tracks, occ, 5, rng, pad=True)
    assert len(idx) == 5 and set(idx.tolist()) == {0, 2}
    idx, _ = sample_training_queries(tracks, np.ones((4, 4), bool), 3, rng, pad=True)
    assert len(idx) == 0
    with pytest.raises(ValueError, match="p_first"):
        sample_training_queries(tracks, occ, 2, rng, p_first=1.5)


def test_sources_resume_disjoint_and_val_split():
    src = SyntheticSource(SMALL, seed=3)
    assert isinstance(src, ClipSource)
    it = iter(src)
    [next(it) for _ in range(3)]
    state = src.state_dict()
    expect = [next(it) for _ in range(2)]
    fresh = SyntheticSource(SMALL, seed=3)
    fresh.load_state_dict(state)
    it2 = iter(fresh)
    for e in expect:
        g = next(it2)
        assert np.array_equal(e.video, g.video) and np.array_equal(e.tracks, g.tracks)
    names = set()
    for rank in range(2):
        for worker in range(2):
            s = SyntheticSource(SMALL, seed=3, rank=rank, world_size=2, worker=worker, num_workers=2)
            names |= {s.global_index(k) for k in range(5)}
    assert names == set(range(20))
    val = validation_set(SMALL, 2, seed=3)
    val_src = iter(SyntheticSource(SMALL, seed=3, split="val"))
    for v in val:
        assert np.array_equal(v.video, next(val_src).video)
    train0 = next(iter(SyntheticSource(SMALL, seed=3)))
    assert not np.array_equal(val[0].video, train0.video)


def _saturation(frames: np.ndarray) -> float:
    return float(np.mean([cv2.cvtColor(f, cv2.COLOR_RGB2HSV)[..., 1].mean() for f in frames]))


def test_synthetic_real_source_is_unlabeled_and_differently_styled():
    tcfg = target_domain_config(64, 64, 8)
    real = iter(SyntheticRealSource(tcfg, seed=0))
    clips = [next(real) for _ in range(6)]
    assert all(isinstance(c, Clip) and not isinstance(c, LabeledClip) for c in clips)
    assert clips[0].frames.shape == (8, 64, 64, 3)
    np.testing.assert_allclose(np.diff(clips[0].timestamps), 1 / tcfg.fps)
    train = [generate_clip(SyntheticConfig(height=64, width=64, length=8, num_points=16), s).video for s in range(6)]
    assert np.mean([_saturation(c.frames) for c in clips]) < 0.7 * np.mean([_saturation(v) for v in train])
    # sensor noise: neighbouring pixels differ even in flat regions
    assert np.abs(np.diff(clips[0].frames.astype(int), axis=2)).mean() > 1.0
