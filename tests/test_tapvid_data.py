"""TAP-Vid pickle readers (DAVIS, Kinetics JPEG shards, RGB-Stacking, RoboTAP splits) and the writer."""

from __future__ import annotations

import io
import pickle

import cv2
import numpy as np
import pytest
from PIL import Image

from bootstap.data.labeled.tapvid import detect_format, iter_tapvid, load_tapvid, write_tapvid_pickle

T, N, H, W = 11, 4, 40, 60
# track 0 always visible; 1 visible at 4..7; 2 never; 3 only at frame 10
OCC = np.ones((N, T), bool)
OCC[0] = False
OCC[1, 4:8] = False
OCC[3, 10] = False


def points() -> np.ndarray:
    n, t = np.meshgrid(np.arange(N), np.arange(T), indexing="ij")
    return np.stack([(n + 1) / 10 + t / 100, (n + 2) / 20 + t / 200], axis=-1).astype(np.float32)


def video(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(T, H, W, 3), dtype=np.uint8)


def entry(seed: int) -> dict:
    return {"video": video(seed), "points": points(), "occluded": OCC.copy()}


def jpeg(frame: np.ndarray, quality: int = 90) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(frame).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


def dump(path, obj):
    with open(path, "wb") as f:
        pickle.dump(obj, f)
    return path


def px(n: int, t: int, size=(256, 256)) -> tuple[float, float]:
    """Hand-computed (x, y) pixels of track n at frame t: normalised * (W, H)."""
    return ((n + 1) / 10 + t / 100) * size[1], ((n + 2) / 20 + t / 200) * size[0]


def test_davis_first_queries_match_hand_computation(tmp_path):
    path = dump(tmp_path / "tapvid_davis.pkl", {"bear": entry(0), "car": entry(1)})
    assert detect_format(path) == "davis"
    clips = load_tapvid(path, "first")
    assert [c.source for c in clips] == ["bear", "car"]
    c = clips[0]
    assert c.video.shape == (T, 256, 256, 3)
    np.testing.assert_array_equal(c.video[3], cv2.resize(video(0)[3], (256, 256), interpolation=cv2.INTER_LINEAR))
    # track 2 is never visible: dropped; first visible frames 0, 4, 10
    expect_q = [(0, *px(0, 0)), (4, *px(1, 4)), (10, *px(3, 10))]  # (t, x, y)
    np.testing.assert_allclose(c.query_points, np.array(expect_q), rtol=1e-6)
    np.testing.assert_array_equal(c.occluded, OCC[[0, 1, 3]])
    np.testing.assert_allclose(c.tracks[1, 7], px(1, 7), rtol=1e-6)


def test_davis_strided_queries_duplicate_tracks(tmp_path):
    path = dump(tmp_path / "any_name.pkl", {"bear": entry(0)})
    assert detect_format(path) == "davis"  # from the content
    c = load_tapvid(path, "strided")[0]
    # frame-major: t=0 -> [0]; t=5 -> [0, 1]; t=10 -> [0, 3]
    groups, times = [0, 0, 1, 0, 3], [0, 5, 5, 10, 10]
    expect_q = [(t, *px(g, t)) for g, t in zip(groups, times)]
    np.testing.assert_allclose(c.query_points, np.array(expect_q), rtol=1e-6)
    np.testing.assert_array_equal(c.occluded, OCC[groups])
    np.testing.assert_allclose(c.tracks[2], np.array([px(1, t) for t in range(T)]), rtol=1e-6)  # full track 1


def test_kinetics_jpeg_shards_glob_and_directory(tmp_path):
    shards = tmp_path / "kinetics"
    shards.mkdir()
    for i in range(2):
        vids = [{"video": [jpeg(f) for f in video(10 * i + k)], "points": points().astype(np.float64),
                 "occluded": OCC.copy()} for k in range(2)]
        dump(shards / f"{i:04d}_of_0010.pkl", vids)
    assert detect_format(shards / "*_of_0010.pkl") == "kinetics" == detect_format(shards)
    clips = list(iter_tapvid(shards / "*_of_0010.pkl", "first", size=(32, 48)))
    assert [c.source for c in clips] == ["0000_of_0010_0", "0000_of_0010_1", "0001_of_0010_0", "0001_of_0010_1"]
    frame = np.asarray(Image.open(io.BytesIO(jpeg(video(11)[2]))).convert("RGB"))
    np.testing.assert_array_equal(clips[3].video[2], cv2.resize(frame, (48, 32), interpolation=cv2.INTER_AREA))
    np.testing.assert_allclose(clips[0].query_points[1], [4, *px(1, 4, (32, 48))], rtol=1e-6)
    assert len(load_tapvid(shards, "strided")) == 4


def test_rgb_stacking_list_and_robotap_merged_splits(tmp_path):
    rgb = dump(tmp_path / "tapvid_rgb_stacking.pkl", [entry(0), entry(1), entry(2)])
    assert detect_format(rgb) == "rgb_stacking"
    assert detect_format(dump(tmp_path / "x.pkl", [entry(0)])) == "rgb_stacking"
    clips = load_tapvid(rgb, size=None)
    assert [c.source for c in clips] == ["tapvid_rgb_stacking_0", "tapvid_rgb_stacking_1", "tapvid_rgb_stacking_2"]
    assert clips[0].video.shape == (T, H, W, 3)
    np.testing.assert_allclose(clips[0].tracks[0, 0], px(0, 0, (H, W)), rtol=1e-6)  # scaled by source (W, H)
    robo = tmp_path / "robotap"
    robo.mkdir()
    dump(robo / "robotap_split0.pkl", {"a": entry(0), "b": entry(1)})
    dump(robo / "robotap_split1.pkl", {"c": entry(2), "a": entry(3)})
    assert detect_format(robo) == "robotap"
    merged = load_tapvid(robo)
    assert [c.source for c in merged] == ["a", "b", "c", "robotap_split1/a"]
    np.testing.assert_array_equal(merged[3].video[0], cv2.resize(video(3)[0], (256, 256), interpolation=cv2.INTER_LINEAR))


def test_write_tapvid_pickle_round_trips(tmp_path):
    src = dump(tmp_path / "davis.pkl", {"bear": entry(0), "car": entry(1)})
    clips = load_tapvid(src, "first", size=None)
    out = tmp_path / "out" / "eval.pkl"
    write_tapvid_pickle(out, clips)
    with open(out, "rb") as f:
        raw = pickle.load(f)
    assert sorted(raw) == ["bear", "car"]
    assert raw["bear"]["points"].dtype == np.float32 and raw["bear"]["occluded"].dtype == bool
    np.testing.assert_allclose(raw["bear"]["points"], points()[[0, 1, 3]], rtol=1e-6)
    np.testing.assert_array_equal(raw["car"]["video"], video(1))
    back = load_tapvid(out, "first", size=None)
    for a, b in zip(clips, back):
        np.testing.assert_array_equal(a.video, b.video)
        np.testing.assert_allclose(a.tracks, b.tracks, rtol=1e-6)
        np.testing.assert_allclose(a.query_points, b.query_points, rtol=1e-6)
    write_tapvid_pickle(tmp_path / "dicts.pkl", [dict(entry(2), name="x"), entry(3)])
    with open(tmp_path / "dicts.pkl", "rb") as f:
        assert sorted(pickle.load(f)) == ["video_0001", "x"]
    write_tapvid_pickle(tmp_path / "k" / "0000_of_0001.pkl", {"v": entry(4)}, layout="kinetics")
    kin = load_tapvid(tmp_path / "k", size=None)[0]
    decoded = np.asarray(Image.open(io.BytesIO(jpeg(video(4)[5], quality=95))).convert("RGB"))
    np.testing.assert_array_equal(kin.video[5], decoded)  # frames stored as quality-95 JPEG
    np.testing.assert_allclose(kin.tracks, points()[[0, 1, 3]] * [W, H], rtol=1e-6)


def test_errors_name_the_file(tmp_path):
    (tmp_path / "junk.pkl").write_bytes(b"definitely not a pickle")
    with pytest.raises(ValueError, match="junk.pkl"):
        load_tapvid(tmp_path / "junk.pkl")
    with pytest.raises(ValueError, match="missing.pkl"):
        load_tapvid(tmp_path / "missing.pkl")
    with pytest.raises(ValueError, match="not a TAP-Vid pickle"):
        load_tapvid(dump(tmp_path / "list.pkl", [1, 2, 3]))
    with pytest.raises(ValueError, match="layout"):
        write_tapvid_pickle(tmp_path / "o.pkl", [entry(0)], layout="mp4")
    with pytest.raises(ValueError, match="query_mode"):
        load_tapvid(dump(tmp_path / "d.pkl", {"a": entry(0)}), "every")


def test_tapvid_training_source_windows_queries_and_resume(tmp_path):
    from bootstap.data.labeled.tapvid import TapVidSource

    path = dump(tmp_path / "davis.pkl", {"bear": entry(0), "car": entry(1), "tiny": dict(entry(2), video=video(2)[:3],
                                         points=points()[:, :3], occluded=OCC[:, :3])})
    src = TapVidSource(path, size=(32, 32), num_points=6, length=5, seed=2)
    it = iter(src)
    clips = [next(it) for _ in range(4)]
    assert src.skips.counts == {"too short: 3 frames for a 5-frame clip": 1}
    for c in clips:
        name, t0 = c.source.split("@")
        t0 = int(t0)
        assert name in ("bear", "car") and 0 <= t0 <= T - 5
        assert c.video.shape == (5, 32, 32, 3) and c.tracks.shape == (6, 5, 2)
        t = c.query_points[:, 0].astype(int)
        assert not c.occluded[np.arange(6), t].any()
        np.testing.assert_allclose(c.query_points[:, 1:], c.tracks[np.arange(6), t])
    state = src.state_dict()
    expect = [next(it) for _ in range(3)]
    fresh = TapVidSource(path, size=(32, 32), num_points=6, length=5, seed=2)
    fresh.load_state_dict(state)
    for e, g in zip(expect, iter(fresh)):
        assert e.source == g.source and np.array_equal(e.query_points, g.query_points)
