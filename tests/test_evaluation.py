"""Labeled evaluation: strided forward+backward runs, support points, static and LK baselines."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from bootstap.data.core.types import LabeledClip
from bootstap.evaluation.labeled import (
    evaluate_labeled,
    lucas_kanade_predictor,
    static_predictor,
    support_grid,
    with_support_points,
)

VELOCITY = np.array([1.5, -0.75])  # (x, y) px per frame


def texture(rng: np.random.Generator, size: int) -> np.ndarray:
    noise = (rng.random((size, size, 3)) * 255).astype(np.uint8)
    return cv2.GaussianBlur(noise, (0, 0), 2.0)


def translating_video(num_frames: int = 10, size: int = 64, velocity=VELOCITY, seed: int = 0) -> np.ndarray:
    """Frame t shows a smooth random texture shifted by velocity·t (sub-pixel, cubic warp)."""
    big = texture(np.random.default_rng(seed), size + 64)
    frames = []
    for t in range(num_frames):
        # Raster shift (dx, dy) is the same shift in cv2 indices: translation needs no half-pixel care.
        m = np.float32([[1, 0, velocity[0] * t], [0, 1, velocity[1] * t]])
        frames.append(cv2.warpAffine(big, m, (size + 64, size + 64), flags=cv2.INTER_CUBIC)[32:-32, 32:-32])
    return np.stack(frames)


def true_tracks(queries: np.ndarray, num_frames: int, velocity=VELOCITY) -> np.ndarray:
    """(x, y) [Q, T, 2] of points moving with `velocity` from their (t, x, y) queries."""
    dt = np.arange(num_frames)[None, :, None] - queries[:, 0, None, None]
    return (queries[:, None, 1:] + dt * np.asarray(velocity)).astype(np.float32)


def labeled_clip(size: int = 64, num_frames: int = 10, stride: int = 5) -> LabeledClip:
    """A translating clip with strided queries (frames 0, 5) and some labelled occlusions."""
    video = translating_video(num_frames, size)
    rng = np.random.default_rng(3)
    xy = rng.uniform(16, size - 16, size=(12, 2))
    t_q = np.repeat(np.arange(0, num_frames, stride), len(xy) // len(range(0, num_frames, stride)))
    queries = np.concatenate([t_q[:, None], xy], axis=1).astype(np.float32)
    tracks = true_tracks(queries, num_frames)
    occluded = np.zeros(tracks.shape[:2], bool)
    occluded[::3, 2:4] = True
    occluded[np.arange(len(queries)), t_q] = False  # visible at their query frames
    return LabeledClip(video=video, tracks=tracks, occluded=occluded, query_points=queries, source="translate")


def ground_truth_predictor(clip: LabeledClip, causal_only: bool = False, forward_only: bool = False):
    """Returns the labels for the clip or its time-reversed copy, for the clip's own queries.

    causal_only: frames before each query (in the time of the video it is given) are wrong.
    forward_only: the reversed clip gets a static answer.
    """
    num_frames = len(clip.video)

    def predict(video, queries):
        reversed_ = not np.array_equal(video, clip.video)
        assert not reversed_ or np.array_equal(video, clip.video[::-1]), "unknown video"
        expect_t = num_frames - 1 - clip.query_points[:, 0] if reversed_ else clip.query_points[:, 0]
        np.testing.assert_array_equal(queries[:, 0], expect_t)
        np.testing.assert_array_equal(queries[:, 1:], clip.query_points[:, 1:])
        if reversed_ and forward_only:
            return static_predictor(video, queries)
        tracks, visible = clip.tracks.copy(), ~clip.occluded
        if reversed_:
            tracks, visible = tracks[:, ::-1].copy(), visible[:, ::-1].copy()
        if causal_only:
            before = np.arange(num_frames)[None, :] < queries[:, 0, None]
            tracks[before] += 30.0
            visible = visible | before
        return tracks, visible

    return predict


def test_first_mode_oracle_scores_one():
    clip = labeled_clip()
    out = evaluate_labeled([clip], ground_truth_predictor(clip), query_mode="first")
    assert out["metrics"]["average_jaccard"] == pytest.approx(1.0)
    assert out["metrics"]["occlusion_accuracy"] == pytest.approx(1.0)
    assert out["per_video"][0]["source"] == "translate"
    assert out["predictions"][0]["tracks"].shape == clip.tracks.shape


def test_strided_uses_the_time_reversed_run_before_the_query():
    clip = labeled_clip()
    aj = lambda pred, **kw: evaluate_labeled([clip], pred, query_mode="strided", **kw)["metrics"]["average_jaccard"]
    assert aj(ground_truth_predictor(clip)) == pytest.approx(1.0)
    # A causal tracker, right only after its query in whatever clip it sees: the reversed run fixes it...
    assert aj(ground_truth_predictor(clip, causal_only=True)) == pytest.approx(1.0)
    # ...and one run alone (a non-causal tracker's treatment) does not.
    assert aj(ground_truth_predictor(clip, causal_only=True), causal=False) < 0.9
    # Right forward in time only: the frames before the queries at t=5 come out wrong.
    assert aj(ground_truth_predictor(clip, forward_only=True)) < 0.9
    # 'first' mode never looks before the query, so it cannot tell these apart.
    first = evaluate_labeled([clip], ground_truth_predictor(clip, causal_only=True), query_mode="first")
    assert first["metrics"]["average_jaccard"] == pytest.approx(1.0)


def test_metrics_are_measured_in_256_pixels():
    clip = labeled_clip(size=128)
    offset = lambda video, queries: (true_tracks(queries, len(video)) + np.float32([3.0, 0.0]),
                                     np.ones((len(queries), len(video)), bool))
    m256 = evaluate_labeled([clip], offset, query_mode="strided", causal=False)["metrics"]
    assert m256["pts_within_4"] == 0.0 and m256["pts_within_8"] == 1.0  # 3 px at 128 = 6 px at 256
    native = evaluate_labeled([clip], offset, query_mode="strided", causal=False, metric_size=None)["metrics"]
    assert native["pts_within_2"] == 0.0 and native["pts_within_4"] == 1.0


def test_support_grid_geometry():
    grid = support_grid(np.array([3.0, 40.0, 30.0]), (64, 96))  # (t, x, y)
    assert grid.shape == (81 + 16, 3) and grid.dtype == np.float32
    assert np.all(grid[:, 0] == 3.0)  # at the query's own frame
    local, glob = grid[:81], grid[81:]
    np.testing.assert_allclose(local[:, 1:].mean(0), [40.0, 30.0], atol=1e-4)  # centred on the query
    np.testing.assert_allclose([local[:, 2].min(), local[:, 2].max()], [18.0, 42.0], atol=1e-4)  # ±12 px
    np.testing.assert_allclose(np.unique(glob[:, 2]), [8, 24, 40, 56])  # cell centres over H=64
    np.testing.assert_allclose(np.unique(glob[:, 1]), [12, 36, 60, 84])  # over W=96
    corner = support_grid(np.array([0.0, 95.0, 1.0]), (64, 96), global_=0)
    assert corner.shape == (81, 3)
    assert corner[:, 2].min() >= 0 and corner[:, 1].max() < 96  # shifted inside the frame
    np.testing.assert_allclose(np.diff(np.unique(corner[:, 1])), 3.0, atol=1e-4)  # spacing kept


def test_support_point_wrapper_tracks_each_query_alone():
    calls = []
    oracle = lambda video, queries: (true_tracks(queries, len(video)), np.ones((len(queries), len(video)), bool))

    def spy(video, queries):
        calls.append(queries.copy())
        tracks, visible = oracle(video, queries)
        return tracks + 100.0 * (len(queries) > 1) * (np.arange(len(queries)) > 0)[:, None, None], visible

    clip = labeled_clip()
    wrapped = with_support_points(spy, local=3, local_extent=12, global_=2)
    tracks, visible = wrapped(clip.video, clip.query_points)
    assert len(calls) == len(clip.query_points)
    for query, sent in zip(clip.query_points, calls):
        assert sent.shape == (1 + 9 + 4, 3)
        np.testing.assert_array_equal(sent[0], query)
        np.testing.assert_array_equal(sent[:, 0], query[0])
    np.testing.assert_allclose(tracks, true_tracks(clip.query_points, len(clip.video)), atol=1e-5)
    out = evaluate_labeled([clip], wrapped, query_mode="first")  # the oracle knows forward motion only
    assert out["metrics"]["average_pts_within_thresh"] == pytest.approx(1.0)


def test_static_predictor_holds_query_positions():
    video = translating_video(6)
    queries = np.float32([[0, 10, 20], [3, 30.5, 40.25]])
    tracks, visible = static_predictor(video, queries)
    assert tracks.shape == (2, 6, 2) and visible.all()
    np.testing.assert_array_equal(tracks[1], np.tile([30.5, 40.25], (6, 1)))  # (t, x, y) -> (x, y)


def test_lucas_kanade_tracks_a_translation_within_half_a_pixel():
    num_frames = 10
    video = translating_video(num_frames, size=96)
    rng = np.random.default_rng(5)
    xy = rng.uniform(28, 68, size=(40, 2))
    t_q = np.repeat([0, 4], 20)
    queries = np.concatenate([t_q[:, None], xy], axis=1).astype(np.float32)
    tracks, visible = lucas_kanade_predictor(win=21, levels=3, fb_threshold=1.0)(video, queries)
    truth = true_tracks(queries, num_frames)
    after = np.arange(num_frames)[None, :] >= t_q[:, None]
    err = np.linalg.norm(tracks - truth, axis=-1)
    assert visible[after].mean() > 0.95
    assert np.all(err[after & visible] < 0.5), err[after & visible].max()
    assert np.all(err[after] < 0.5)
    # Before the query: held at the query position, occluded.
    assert not visible[~after].any()
    np.testing.assert_allclose(tracks[20:, :4], np.repeat(queries[20:, None, 1:], 4, axis=1))


def test_lucas_kanade_marks_a_vanished_texture_occluded():
    video = translating_video(6, size=64)
    video[3:] = texture(np.random.default_rng(9), 64)  # the scene changes completely at frame 3
    queries = np.float32([[0, x, y] for y in (20, 32, 44) for x in (20, 32, 44)])
    _, visible = lucas_kanade_predictor()(video, queries)
    assert visible[:, 1:3].mean() > 0.9
    assert visible[:, 3].mean() < 0.5


def test_baselines_on_a_labeled_clip_rank_lk_above_static():
    clip = labeled_clip(size=96)
    static = evaluate_labeled([clip], static_predictor, query_mode="strided")["metrics"]
    lk = evaluate_labeled([clip], lucas_kanade_predictor(), query_mode="strided")["metrics"]
    assert lk["average_pts_within_thresh"] > static["average_pts_within_thresh"] + 0.2
