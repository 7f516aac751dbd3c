"""Clip cutting (bootstap/data/core/sampling.py): length, stride, fps resampling, padding, max_side."""

import numpy as np
import pytest

from bootstap.data.core.sampling import clip_starts, cut_clip, estimate_fps, order_frames, select_indices, valid_starts
from bootstap.data.core.types import ClipSampling


def stream(n, fps=30.0, h=6, w=8):
    frames = np.zeros((n, h, w, 3), np.uint8)
    frames[:, :, :, 0] = np.arange(n, dtype=np.uint8)[:, None, None]  # R = frame index
    return frames, np.arange(n) / fps


def ids(clip):
    return clip.frames[:, 0, 0, 0].tolist()


def test_stride_and_random_start_stay_inside():
    frames, ts = stream(40)
    s = ClipSampling(length=5, stride=3, random_start=True)
    rng = np.random.default_rng(0)
    starts = set()
    for _ in range(50):
        c = cut_clip(frames, ts, s, rng, source="x")
        d = np.diff(ids(c))
        assert d.tolist() == [3, 3, 3, 3]
        assert ids(c)[-1] <= 39 and c.valid is None
        np.testing.assert_allclose(c.timestamps, np.array(ids(c)) / 30.0)
        assert c.start == c.timestamps[0]
        starts.add(ids(c)[0])
    assert starts <= set(range(0, 40 - 12)) and len(starts) > 10  # 28 legal starts, spread out


def test_fps_resampling_picks_nearest_frames():
    frames, ts = stream(60, fps=30.0)
    c = cut_clip(frames, ts, ClipSampling(length=6, fps=10.0), start_index=3)
    assert ids(c) == [3, 6, 9, 12, 15, 18]
    np.testing.assert_allclose(np.diff(c.timestamps), 0.1)
    # upsampling repeats frames; irregular source timestamps are resampled by nearest time
    jitter = ts + np.where(np.arange(60) % 2, 0.004, -0.004)
    c = cut_clip(frames, jitter, ClipSampling(length=4, fps=15.0), start_index=10)
    assert ids(c) == [10, 12, 14, 16]
    c = cut_clip(frames, ts, ClipSampling(length=4, fps=60.0), start_index=0)
    assert ids(c)[0] == 0 and ids(c)[-1] == 2 and len(set(ids(c))) == 3


def test_short_stream_skip_or_pad():
    frames, ts = stream(5)
    assert cut_clip(frames, ts, ClipSampling(length=8, pad_short=False), np.random.default_rng(0)) is None
    c = cut_clip(frames, ts, ClipSampling(length=8, pad_short=True), np.random.default_rng(0))
    assert ids(c) == [0, 1, 2, 3, 4, 4, 4, 4]
    assert c.valid.tolist() == [True] * 5 + [False] * 3
    assert np.all(np.diff(c.timestamps) > 0)  # padded frames continue the clock
    c = cut_clip(frames, ts, ClipSampling(length=4, fps=10.0, pad_short=True), start_index=0)
    assert ids(c) == [0, 3, 3, 3] and c.valid.tolist() == [True, True, False, False]


def test_max_side_area_downscale_keeps_aspect():
    frames = np.full((3, 60, 100, 3), 200, np.uint8)
    c = cut_clip(frames, np.arange(3.0), ClipSampling(length=3, max_side=50, random_start=False))
    assert c.frames.shape == (3, 30, 50, 3) and int(c.frames.min()) == 200
    c = cut_clip(frames, np.arange(3.0), ClipSampling(length=3, max_side=500, random_start=False))
    assert c.frames.shape == (3, 60, 100, 3)  # never upscaled


def test_consecutive_starts_and_lazy_getter():
    frames, ts = stream(50)
    s = ClipSampling(length=8, stride=2, random_start=False)
    assert clip_starts(ts, s) == [0, 16, 32]  # 32 + 14 = 46 <= 49; 48 would need 62
    assert clip_starts(ts, ClipSampling(length=10, fps=10.0)) == [0]  # a 0.9 s clip every 1 s; 1.63 s of video
    assert clip_starts(stream(60)[1], ClipSampling(length=10, fps=10.0)) == [0, 30]  # 1.97 s
    fetched = []
    c = cut_clip(lambda i: fetched.append(i) or frames[i], ts, s, start_index=16)
    assert ids(c) == list(range(16, 32, 2)) and fetched == list(range(16, 32, 2))
    assert clip_starts(ts[:3], ClipSampling(length=8, pad_short=True)) == [0]
    assert clip_starts(ts[:3], ClipSampling(length=8)) == []
    assert len(valid_starts(ts, ClipSampling(length=8, stride=2))) == 50 - 14


def test_order_frames_and_fps_estimate():
    ts = np.array([0.2, 0.0, 0.1, 0.1, 0.3])
    assert order_frames(ts).tolist() == [1, 2, 0, 4]  # duplicate 0.1 (index 3) dropped
    assert estimate_fps(np.array([0, 0.1, 0.2, 0.5, 0.6])) == pytest.approx(10.0)  # median, not mean
    assert select_indices(np.zeros(0), ClipSampling(length=2)) is None
    with pytest.raises(ValueError, match="rng"):
        select_indices(np.arange(10.0), ClipSampling(length=2, random_start=True))
