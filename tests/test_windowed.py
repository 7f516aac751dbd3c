"""Long footage in windows (model.windowed): re-anchoring, the refined anchors, lost matches occluded and re-acquired."""

from __future__ import annotations

import numpy as np
import pytest

from test_refine import moving_clip


@pytest.fixture(scope="module")
def small_model():
    from model.weights import load_model

    model, _ = load_model("bundled:ego-small")
    return model


def _rgb(frames) -> np.ndarray:
    return np.repeat(np.clip(np.asarray(frames), 0, 255).astype(np.uint8)[..., None], 3, -1)


def test_each_window_is_a_fresh_run_from_the_points_the_last_one_ended_on(small_model):
    from model.tracker import Tracker

    frames, queries, _ = moving_clip(size=(64, 80), t=11, q=6, gain=False)
    rgb, q = _rgb(frames), queries.numpy()
    q[4:, 0] = 6  # two tracks start in the second window
    win = Tracker(small_model, window=5).track(rgb, q, online=True)
    assert win.tracks.shape == (6, 11, 2)
    plain = Tracker(small_model).track(rgb[:5], q, online=True)  # the first window: a plain run
    np.testing.assert_allclose(win.tracks[:, :5], plain.tracks, atol=1e-5)
    np.testing.assert_array_equal(win.visible[:, :5], plain.visible)
    # frames 4..8: a fresh run from frame 4, queries at the points the first window gave there; the late
    # tracks keep their own query (frame 6 -> 2 of this window)
    q2 = np.concatenate([np.concatenate([np.zeros((4, 1)), win.tracks[:4, 4]], 1), q[4:] - [4, 0, 0]])
    second = Tracker(small_model).track(rgb[4:9], q2.astype(np.float32), online=True)
    np.testing.assert_allclose(win.tracks[:, 5:9], second.tracks[:, 1:], atol=1e-4)
    # offline runs the same session
    off = Tracker(small_model, window=5).track(rgb, q, online=False)
    np.testing.assert_array_equal(off.tracks, win.tracks)


def test_refined_anchors_hold_the_track_where_the_network_alone_drifts(small_model):
    from model.tracker import Tracker

    frames, queries, truth = moving_clip(size=(96, 128), t=24, q=12, gain=False, step=1.0)
    rgb, q = _rgb(frames), queries.numpy()
    err = lambda r: np.median(np.linalg.norm(r.tracks[:, 1:] - truth.numpy().transpose(1, 0, 2)[:, 1:], axis=-1))
    refined = Tracker(small_model, refine="zncc", window=8).track(rgb, q)
    net = Tracker(small_model, window=8).track(rgb, q)
    assert err(refined) < 0.3 < err(net)
    assert (refined.score[:, 1:] > 0.9).all() and refined.visible.all()


def test_a_lost_match_is_reported_occluded_and_the_point_re_acquired(small_model):
    from model.refine import RefineConfig
    from model.tracker import Tracker

    frames, queries, truth = moving_clip(size=(96, 128), t=14, q=8, gain=False, step=0.5)
    f = np.asarray(frames).copy()
    f[6:9] = 128.0  # three flat frames: nothing to match
    rgb, q = _rgb(f), queries.numpy()
    r = Tracker(small_model, refine="zncc", window=6).track(rgb, q)
    assert not r.visible[:, 6:9].any()  # the match is lost: occluded, not guessed
    assert r.visible[:, 10:].mean() > 0.9  # the texture is back: re-acquired
    err = np.linalg.norm(r.tracks[:, 10:] - truth.numpy().transpose(1, 0, 2)[:, 10:], axis=-1)
    assert np.median(err) < 1.0
    keep = Tracker(small_model, refine=RefineConfig(kind="zncc", occlude_below=None), window=6).track(rgb, q)
    assert keep.visible[:, 6:9].mean() > r.visible[:, 6:9].mean()  # occlude_below=None: the network's call


def test_a_strong_match_says_visible_and_a_lost_one_occluded():
    """RefineConfig.occluded: below occlude_below the point is occluded, at visible_above or more it is visible
    whatever the network said, in between (and where no match was made: nan) the network's call stands."""
    from model.refine import RefineConfig

    net = np.array([True, False, True, False, True, False, False])
    score = np.array([0.2, 0.2, 0.7, 0.7, 0.95, 0.95, np.nan])
    got = RefineConfig(kind="zncc").occluded(net, score)
    assert got.tolist() == [False, False, True, False, True, True, False]
    assert RefineConfig(kind="zncc", visible_above=None).occluded(net, score).tolist() == [
        False, False, True, False, True, False, False]
    assert RefineConfig(kind="zncc", occlude_below=None, visible_above=None).occluded(net, score).tolist() == net.tolist()
    with pytest.raises(ValueError, match="visible_above"):
        RefineConfig(kind="zncc", visible_above=1.5)


def test_window_settings_are_checked(small_model, tmp_path):
    from bootstap.cli.video.track_cmd import main as track_main
    from model.refine import RefineConfig
    from model.tracker import Tracker

    with pytest.raises(ValueError, match="window must be >= 2"):
        Tracker(small_model, window=1)
    with pytest.raises(ValueError, match="occlude_below"):
        RefineConfig(kind="zncc", occlude_below=2.0)
    video = tmp_path / "v.mp4"
    video.write_bytes(b"")
    assert track_main([str(video), "--window", "1"]) == 2
