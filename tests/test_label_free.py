"""Label-free metrics: exact zeros for an oracle that knows the motion, growth with noise."""

from __future__ import annotations

import hashlib

import cv2
import numpy as np
import pytest

from bootstap.evaluation.baselines import lucas_kanade_predictor, static_predictor
from bootstap.data.core.types import Clip
from augment import inside_view, warp_points
from bootstap.evaluation.label_free import (
    AffineJpegView,
    evaluate_clip,
    evaluate_unlabeled,
    format_label_free,
    jitter,
    sample_queries,
)

VELOCITY = np.array([2.0, -1.0])  # (x, y) px per frame; integer, so frames are exact crops
SIZE, FRAMES = 64, 12


def translating_clip(seed: int = 0) -> np.ndarray:
    """Frame t is a crop of a smooth random texture, moved by VELOCITY·t."""
    rng = np.random.default_rng(seed)
    big = cv2.GaussianBlur((rng.random((SIZE + 64, SIZE + 64, 3)) * 255).astype(np.uint8), (0, 0), 1.5)
    frames = [big[32 - int(VELOCITY[1]) * t:, 32 - int(VELOCITY[0]) * t:][:SIZE, :SIZE] for t in range(FRAMES)]
    return np.ascontiguousarray(np.stack(frames))


def _key(video: np.ndarray) -> str:
    return hashlib.sha1(np.ascontiguousarray(video).tobytes()).hexdigest()


class MotionOracle:
    """Knows the clean clip's motion, and so the motion in its reversal and in every view shown to it.

    Views are registered by `view_fn` (the real view function, wrapped) together with their matrices.
    Points are visible while inside the clean frame (and inside the view). `sigma` adds noise.
    """

    def __init__(self, clip: np.ndarray, sigma: float = 0.0, seed: int = 0, velocity=VELOCITY) -> None:
        self.velocity, self.sigma, self.rng = np.asarray(velocity), sigma, np.random.default_rng(seed)
        self.size = clip.shape[1:3]
        self.known = {_key(clip): ("clean", None, None), _key(clip[::-1]): ("reversed", None, None)}

    def view_fn(self, base=None):
        base = base or AffineJpegView()

        def view_fn(video, rng):
            view, mats, out_size = base(video, rng)
            self.known[_key(view)] = ("view", mats, out_size)
            return view, mats, out_size

        return view_fn

    def clean(self, t_q, xy_q):
        dt = np.arange(FRAMES)[None, :, None] - t_q[:, None, None]
        tracks = xy_q[:, None, :] + dt * self.velocity
        return tracks, inside_view(tracks, self.size)

    def __call__(self, video, queries):
        kind, mats, out_size = self.known[_key(video)]
        t_q, xy_q = queries[:, 0].astype(np.int64), queries[:, 1:].astype(np.float64)
        if kind == "clean":
            tracks, visible = self.clean(t_q, xy_q)
        elif kind == "reversed":
            tracks, visible = self.clean(FRAMES - 1 - t_q, xy_q)
            tracks, visible = tracks[:, ::-1], visible[:, ::-1]
        else:
            xy_clean = warp_points(xy_q, np.linalg.inv(mats[t_q]))
            clean_tracks, visible = self.clean(t_q, xy_clean)
            tracks = warp_points(clean_tracks, mats)
            visible = visible & inside_view(tracks, out_size)
        tracks = tracks + self.sigma * self.rng.normal(size=tracks.shape)
        return tracks.astype(np.float32), visible


def test_oracle_scores_zero():
    clip = translating_clip()
    oracle = MotionOracle(clip)
    out = evaluate_unlabeled([clip], oracle, num_queries=64, view_fn=oracle.view_fn())
    row = out["per_clip"][0]
    assert row["equivariance_count"] > 200 and row["cycle_count"] > 40
    for key in ("equivariance_px_mean", "cycle_px_mean", "jitter_px_mean"):
        assert row[key] < 1e-4, key
    assert row["visibility_agreement"] == 1.0
    assert row["cycle_return_visible"] == 1.0
    assert row["appearance_mean"] < 0.5  # grey levels; only interpolation rounding
    assert out["summary"]["num_clips"] == 1


def test_errors_grow_with_tracking_noise():
    clip = translating_clip()
    rows = []
    for sigma in (0.0, 1.0, 3.0):
        oracle = MotionOracle(clip, sigma=sigma)
        rows.append(evaluate_unlabeled([clip], oracle, num_queries=64, view_fn=oracle.view_fn())["summary"])
    for key in ("equivariance_px_median", "equivariance_px_mean", "cycle_px_median", "cycle_px_mean",
                "jitter_px_median", "jitter_px_mean", "appearance_mean"):
        values = [r[key] for r in rows]
        assert values[0] < values[1] < values[2], (key, values)
    assert rows[2]["equivariance_px_median"] > 2.0  # two independent σ=3 errors


def test_custom_view_fn_is_used():
    clip = translating_clip()
    identity = lambda video, rng: (video, np.tile(np.eye(3), (len(video), 1, 1)), video.shape[1:3])
    same = evaluate_unlabeled([clip], lucas_kanade_predictor(), num_queries=32, view_fn=identity)["summary"]
    assert same["equivariance_px_mean"] == 0.0  # the same clip twice: a deterministic tracker agrees
    assert same["visibility_agreement"] == 1.0
    bad = lambda video, rng: (video, np.eye(3), video.shape[1:3])
    with pytest.raises(ValueError, match="matrices"):
        evaluate_unlabeled([clip], static_predictor, num_queries=8, view_fn=bad)


def test_default_view_warp_is_half_pixel_exact():
    """A blob at raster point c lands at M·c in the view (cv2 indices are raster - 0.5)."""
    size = 96
    c = np.array([37.3, 52.8])  # (x, y) raster
    xs = np.arange(size) + 0.5
    blob = np.exp(-((xs[None, :] - c[0]) ** 2 + (xs[:, None] - c[1]) ** 2) / (2 * 3.0**2))
    video = np.repeat((blob * 255).round().astype(np.uint8)[None, :, :, None], 3, axis=-1)
    video = np.repeat(video, 4, axis=0)
    view_fn = AffineJpegView(scale_range=(1.6, 1.6), max_rotation_deg=20, jpeg_quality=None)
    view, mats, out_size = view_fn(video, np.random.default_rng(0))
    assert view.shape == (4, size, size, 3) and out_size == (size, size)
    assert not np.allclose(mats[0], mats[-1])  # the warp drifts over the clip
    for t in range(4):
        w = view[t, :, :, 0].astype(np.float64)
        centroid = np.array([(w * xs[None, :]).sum(), (w * xs[:, None]).sum()]) / w.sum()
        np.testing.assert_allclose(centroid, warp_points(c, mats[t]), atol=0.05)


def test_default_view_is_deterministic_and_jpeg_changes_pixels():
    clip = translating_clip()
    a = AffineJpegView()(clip, np.random.default_rng(4))
    b = AffineJpegView()(clip, np.random.default_rng(4))
    np.testing.assert_array_equal(a[0], b[0])
    no_jpeg = AffineJpegView(jpeg_quality=None)(clip, np.random.default_rng(4))
    np.testing.assert_array_equal(a[1], no_jpeg[1])
    assert np.abs(a[0].astype(int) - no_jpeg[0].astype(int)).mean() > 0.5


def test_cycle_error_of_a_drifting_tracker():
    """A tracker drifting d px/frame on a static scene comes back 2·d·(T-1-t_q) px off."""
    video = np.repeat(translating_clip()[:1], FRAMES, axis=0)
    drift = np.array([0.5, 0.0])

    def drifting(video, queries):
        dt = np.maximum(np.arange(len(video))[None, :] - queries[:, 0, None], 0)
        tracks = queries[:, None, 1:] + dt[..., None] * drift
        return tracks.astype(np.float32), np.ones(dt.shape, bool)

    queries = np.float32([[0, 20, 20], [4, 30, 30], [9, 40, 40]])
    identity = lambda v, rng: (v, np.tile(np.eye(3), (len(v), 1, 1)), v.shape[1:3])
    row = evaluate_clip(video, drifting, queries, identity, np.random.default_rng(0))
    expected = 2 * 0.5 * (FRAMES - 1 - queries[:, 0])
    assert row["cycle_count"] == 3
    assert row["cycle_px_mean"] == pytest.approx(expected.mean(), abs=1e-4)
    assert row["cycle_px_median"] == pytest.approx(np.median(expected), abs=1e-4)
    assert row["jitter_px_mean"] == pytest.approx(0.0, abs=1e-5)  # constant velocity is smooth


def test_jitter_measures_acceleration_on_visible_triples():
    tracks = np.zeros((2, 6, 2), np.float32)
    tracks[0, :, 0] = [0, 1, 0, 1, 0, 1]  # zig-zag: |accel| = 2 everywhere
    tracks[1, :, 1] = np.arange(6) ** 2  # parabola: |accel| = 2 as well
    visible = np.ones((2, 6), bool)
    visible[1, 3] = False  # breaks the triples around frame 3
    values = jitter(tracks, visible, np.array([0, 0]))
    assert len(values) == 4 + 1  # track 0: 4 triples; track 1: only frames 0-1-2
    np.testing.assert_allclose(values, 2.0)
    assert len(jitter(tracks, visible, np.array([2, 0]))) == 2 + 1  # triples start at the query


def test_queries_and_runs_are_deterministic():
    shape = (FRAMES, SIZE, SIZE)
    q1 = sample_queries(shape, 100, np.random.default_rng(0))
    q2 = sample_queries(shape, 100, np.random.default_rng(0))
    np.testing.assert_array_equal(q1, q2)
    assert (q1[:, 0] == 0).sum() == 50 and q1[:, 0].max() <= FRAMES - 2
    assert q1[:, 1:].max() < SIZE and q1[:, 1:].min() >= 0
    clips = [translating_clip(0), Clip(frames=translating_clip(1), timestamps=np.arange(FRAMES) / 10.0, source="b")]
    lk = lucas_kanade_predictor()
    a = evaluate_unlabeled(clips, lk, num_queries=32, seed=3)
    b = evaluate_unlabeled(clips, lk, num_queries=32, seed=3)
    c = evaluate_unlabeled(clips, lk, num_queries=32, seed=4)
    assert a["summary"] == b["summary"]
    assert a["summary"] != c["summary"]
    assert [r["source"] for r in a["per_clip"]] == ["clip 0", "b"]


def test_static_tracker_is_caught():
    """A tracker that never moves: perfect cycle and jitter, but the drifting view and the
    appearance error expose it."""
    clip = translating_clip()
    rows = {}
    for name, predict in (("static", static_predictor), ("lucas-kanade", lucas_kanade_predictor())):
        rows[name] = evaluate_unlabeled([clip], predict, num_queries=64)["summary"]
    assert rows["static"]["cycle_px_mean"] == 0.0 and rows["static"]["jitter_px_mean"] == 0.0
    assert rows["static"]["equivariance_px_median"] > rows["lucas-kanade"]["equivariance_px_median"]
    assert rows["static"]["appearance_mean"] > 3 * rows["lucas-kanade"]["appearance_mean"]
    table = format_label_free(rows)
    assert table.splitlines()[2].startswith("static") and "lucas-kanade" in table
