"""KubricSource on a tiny fake CoTracker kubric_movif folder."""

from __future__ import annotations

import logging

import cv2
import numpy as np
import pytest

from bootstap.data.labeled.kubric import KubricSource, list_sequences
from bootstap.data.core.types import ClipSource

T, N, H, W = 12, 20, 48, 64


def index_image(i: int) -> np.ndarray:
    img = np.zeros((H, W, 3), np.uint8)
    for b in range(8):
        if (i >> b) & 1:
            img[:, b * 8 : (b + 1) * 8] = 255
    return img


def read_index(img: np.ndarray) -> int:
    w = img.shape[1] // 8
    return sum(int(img[:, b * w + 1 : (b + 1) * w - 1].mean() > 127) << b for b in range(8))


def coords() -> np.ndarray:
    n, t = np.meshgrid(np.arange(N), np.arange(T), indexing="ij")
    xy = np.stack([5.0 + 2 * n + t, 3.0 + n + 0.5 * t], axis=-1)
    xy[19, :, 0] = 70.0  # outside the 64-px frame: must come out occluded whatever the flag says
    return xy


def flags(seed: int) -> np.ndarray:
    """The file's 'visibility' array, which holds occlusion flags (True = occluded)."""
    f = np.random.default_rng(seed).random((N, T)) < 0.3
    f[0] = True  # occluded throughout: never a query
    f[1] = False  # visible throughout
    f[19] = False
    return f


@pytest.fixture()
def root(tmp_path):
    for s in range(10):
        d = tmp_path / f"seq_{s:03d}"
        (d / "frames").mkdir(parents=True)
        for t in range(T):
            cv2.imwrite(str(d / "frames" / f"{t:03d}.png"), index_image(t + 16 * s))
        np.save(d / f"seq_{s:03d}.npy", {"coords": coords(), "visibility": flags(s)})
    return tmp_path


def seq_of(clip) -> tuple[int, int]:
    path, start = clip.source.rsplit("@", 1)
    return int(path[-3:]), int(start)


def take(src, n):
    it = iter(src)
    return [next(it) for _ in range(n)]


def test_reads_window_scales_points_and_negates_flags(root):
    src = KubricSource(root, length=6, num_points=16, size=(32, 48), seed=1, num_val=2)
    assert isinstance(src, ClipSource) and len(src.sequences) == 8
    for clip in take(src, 8):
        s, start = seq_of(clip)
        assert s >= 2 and 0 <= start <= T - 6
        assert clip.video.shape == (6, 32, 48, 3)
        assert [read_index(f) for f in clip.video] == [t + 16 * s for t in range(start, start + 6)]
        sc = np.array([48 / 64, 32 / 48])
        full = coords()[:, start : start + 6] * sc
        expect_occ = flags(s)[:, start : start + 6] | (full[..., 0] >= 48)
        # every returned track is one of the file's tracks, with its own occlusion (negation handled)
        rows = [int(np.argmin(np.abs(full[:, 0, 0] - tr[0, 0]) + np.abs(full[:, 0, 1] - tr[0, 1]))) for tr in clip.tracks]
        np.testing.assert_allclose(clip.tracks, full[rows], rtol=1e-5)
        np.testing.assert_array_equal(clip.occluded, expect_occ[rows])
        assert 0 not in rows and 19 not in rows  # always occluded / always outside
        t = clip.query_points[:, 0].astype(int)
        assert not clip.occluded[np.arange(16), t].any()
        np.testing.assert_allclose(clip.query_points[:, 1:], clip.tracks[np.arange(16), t])


def test_query_mixture_and_pixel_centre_option(root):
    t = np.concatenate([c.query_points[:, 0] for c in take(KubricSource(root, length=8, num_points=8, num_val=2), 40)])
    assert 0.68 < (t == 0).mean() < 0.92
    a = take(KubricSource(root, length=6, num_points=4, size=(H, W), num_val=2), 1)[0]
    b = take(KubricSource(root, length=6, num_points=4, size=(H, W), num_val=2, pixel_centre=True), 1)[0]
    np.testing.assert_allclose(b.tracks - a.tracks, 0.5)


def test_resume_and_epochs(root):
    src = KubricSource(root, length=6, num_points=8, size=(32, 32), seed=4, num_val=2)
    it = iter(src)
    for _ in range(11):  # into the second epoch of 8 sequences
        next(it)
    state = src.state_dict()
    expect = [next(it) for _ in range(4)]
    fresh = KubricSource(root, length=6, num_points=8, size=(32, 32), seed=4, num_val=2)
    fresh.load_state_dict(state)
    for e, g in zip(expect, take(fresh, 4)):
        assert e.source == g.source
        np.testing.assert_array_equal(e.video, g.video)
        np.testing.assert_array_equal(e.query_points, g.query_points)
    epoch = [seq_of(c)[0] for c in take(KubricSource(root, length=6, num_points=8, num_val=2), 8)]
    assert sorted(epoch) == list(range(2, 10))


def test_val_split_fixed_and_disjoint_train_shards(root):
    val = KubricSource(root, length=6, num_points=8, num_val=3, split="val")
    first, second = take(val, 3), take(val, 3)
    assert [seq_of(c) for c in first] == [(0, 0), (1, 0), (2, 0)]
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a.query_points, b.query_points)
    shards = [set(KubricSource(root, num_val=2, rank=r, world_size=2, worker=w, num_workers=2).sequences)
              for r in range(2) for w in range(2)]
    assert set().union(*shards) == set(list_sequences(root)[2:]) and sum(map(len, shards)) == 8


def test_bad_sequences_skipped_and_empty_root_raises(root, tmp_path, caplog):
    (root / "seq_005" / "seq_005.npy").write_bytes(b"garbage")
    caplog.set_level(logging.WARNING)
    src = KubricSource(root, length=6, num_points=8, num_val=2)
    clips = take(src, 15)
    assert all(seq_of(c)[0] != 5 for c in clips)
    assert src.skips.total == 1 and "unreadable annotations" in src.skips.items[0]["reason"]
    assert sum("seq_005" in r.getMessage() for r in caplog.records) == 1
    empty = tmp_path / "nothing_here"
    empty.mkdir()
    with pytest.raises(ValueError, match="nothing_here"):
        next(iter(KubricSource(empty)))
    with pytest.raises(ValueError, match="too short"):
        KubricSource(root, length=20, num_val=2).read_clip("seq_003", np.random.default_rng(0))


def test_fewer_sequences_than_readers_split_by_clip(root):
    readers = [KubricSource(root, length=6, num_points=4, num_val=7, rank=r, world_size=2, worker=w, num_workers=2)
               for r in range(2) for w in range(2)]
    assert not readers[0].by_unit and readers[0].sequences == ["seq_007", "seq_008", "seq_009"]
    clips = [take(src, 1)[0] for src in readers]  # every reader gets clips, from one shared list
    assert {seq_of(c)[0] for c in clips} <= {7, 8, 9}
    assert len({(c.source, c.query_points.tobytes()) for c in clips}) == 4
