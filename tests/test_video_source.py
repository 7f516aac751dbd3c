"""VideoClipSource / read_video on tiny videos whose frames encode their own index."""

from __future__ import annotations

import fractions
import logging
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from bootstap.data.media import video as video_mod
from bootstap.data.core.types import ClipSampling, ClipSource
from bootstap.data.media.video import VideoClipSource
from bootstap.data.media.video_streams import discover, read_video

H, W = 48, 64
REAL_VIDEOS = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "videos"


def index_image(i: int) -> np.ndarray:
    """8 vertical bars = the 8 bits of i (white = 1); survives lossy coding."""
    img = np.zeros((H, W, 3), np.uint8)
    for b in range(8):
        if (i >> b) & 1:
            img[:, b * 8 : (b + 1) * 8] = 255
    return img


def read_index(img: np.ndarray) -> int:
    w = img.shape[1] // 8
    return sum(int(img[:, b * w : (b + 1) * w].mean() > 127) << b for b in range(8))


def write_video(path: Path, n: int, fps: int = 30, codec: str = "libx264", pts: list[int] | None = None,
                tb: fractions.Fraction | None = None, gop: int = 10) -> Path:
    tb = tb or fractions.Fraction(1, fps)
    with av.open(str(path), "w") as c:
        s = c.add_stream(codec, rate=fps)
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        s.codec_context.time_base = tb
        s.gop_size = gop
        for i in range(n):
            f = av.VideoFrame.from_ndarray(index_image(i), format="rgb24")
            f.pts, f.time_base = (i if pts is None else pts[i]), tb
            for p in s.encode(f):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return path


def write_folder(folder: Path, n: int, ext: str = ".png") -> Path:
    folder.mkdir(parents=True)
    for i in range(n):  # unpadded names: natural sort must put 2 before 10
        cv2.imwrite(str(folder / f"frame_{i}{ext}"), cv2.cvtColor(index_image(i), cv2.COLOR_RGB2BGR))
    return folder


def indices(clip) -> list[int]:
    return [read_index(f) for f in clip.frames]


def take(src, n):
    it = iter(src)
    return [next(it) for _ in range(n)]


@pytest.mark.parametrize("ext,codec", [(".mp4", "libx264"), (".mkv", "ffv1"), (".webm", "libvpx"),
                                       (".avi", "mpeg4"), (".mov", "libx264")])
def test_read_video_all_containers(tmp_path, ext, codec):
    path = write_video(tmp_path / f"v{ext}", 12, fps=25, codec=codec)
    frames, ts = read_video(path)
    assert frames.shape == (12, H, W, 3) and frames.dtype == np.uint8
    assert [read_index(f) for f in frames] == list(range(12))
    np.testing.assert_allclose(ts - ts[0], np.arange(12) / 25, atol=1e-3)
    small, _ = read_video(path, max_side=32)
    assert small.shape == (12, 24, 32, 3)


def test_read_video_image_folder_and_errors(tmp_path):
    folder = write_folder(tmp_path / "seq", 12)
    frames, ts = read_video(folder, image_fps=10)
    assert [read_index(f) for f in frames] == list(range(12))  # natural order: frame_2 < frame_10
    np.testing.assert_allclose(ts, np.arange(12) / 10)
    (tmp_path / "bad.mp4").write_bytes(b"not a video at all" * 10)
    with pytest.raises(ValueError, match="bad.mp4"):
        read_video(tmp_path / "bad.mp4")


def test_stride_consecutive_clips_and_timestamps(tmp_path):
    path = write_video(tmp_path / "a.mp4", 40, fps=30)
    src = VideoClipSource(path, ClipSampling(length=4, stride=3, random_start=False))
    assert isinstance(src, ClipSource)
    clips = take(src, 3)  # 40 frames hold 3 clips of span 12: starts 0, 12, 24
    assert sorted(indices(c) for c in clips) == [[0, 3, 6, 9], [12, 15, 18, 21], [24, 27, 30, 33]]
    for c in clips:
        idx = np.array(indices(c))
        np.testing.assert_allclose(c.timestamps, idx / 30, atol=1e-6)
        assert c.start == pytest.approx(c.timestamps[0]) and c.source == str(path) and c.valid is None
    assert src.epoch == 0 and src.pos == 3
    next(iter(src))
    assert src.epoch == 1  # repeats forever


def test_fps_resampling_constant_and_variable_rate(tmp_path):
    cfr = write_video(tmp_path / "cfr.mp4", 30, fps=30)
    c = take(VideoClipSource(cfr, ClipSampling(length=5, fps=10, random_start=False)), 1)[0]
    assert indices(c) == [0, 3, 6, 9, 12]
    np.testing.assert_allclose(c.timestamps, np.arange(5) / 10)
    # variable frame rate: pts in ms; nearest frame to each 0.1 s grid point
    pts = [0, 40, 90, 100, 180, 260, 270, 320, 410, 500, 560, 630, 700, 720]  # no ties
    vfr = write_video(tmp_path / "vfr.mp4", len(pts), pts=pts, tb=fractions.Fraction(1, 1000))
    c = take(VideoClipSource(vfr, ClipSampling(length=7, fps=10, random_start=False)), 1)[0]
    grid = np.arange(7) * 100
    expect = [int(np.argmin(np.abs(np.array(pts) - g))) for g in grid]
    assert expect == [0, 3, 4, 7, 8, 9, 11]
    assert indices(c) == expect


def test_random_start_deterministic_and_in_bounds(tmp_path):
    path = write_video(tmp_path / "a.mp4", 60)
    s = ClipSampling(length=8, stride=2)
    a = [indices(c) for c in take(VideoClipSource(path, s, seed=3), 8)]
    b = [indices(c) for c in take(VideoClipSource(path, s, seed=3), 8)]
    other = [indices(c) for c in take(VideoClipSource(path, s, seed=4), 8)]
    assert a == b and a != other
    for idx in a:
        assert idx == list(range(idx[0], idx[0] + 16, 2)) and 0 <= idx[0] <= 60 - 15
    assert len({idx[0] for idx in a}) > 2


def test_short_streams_skipped_or_padded(tmp_path, caplog):
    long = write_video(tmp_path / "long.mp4", 20)
    short = write_video(tmp_path / "short.mp4", 5)
    caplog.set_level(logging.WARNING)
    src = VideoClipSource([long, short], ClipSampling(length=8, random_start=False))
    clips = take(src, 4)
    assert all(c.source == str(long) for c in clips)
    assert src.skips.counts == {"too short: 5 frames for a 8-frame clip": 1}
    assert sum("short.mp4" in r.getMessage() for r in caplog.records) == 1
    padded = take(VideoClipSource(short, ClipSampling(length=8, pad_short=True)), 1)[0]
    assert indices(padded) == [0, 1, 2, 3, 4, 4, 4, 4]
    assert padded.valid.tolist() == [True] * 5 + [False] * 3
    assert np.all(np.diff(padded.timestamps) > 0)


def test_image_folders_discovered_recursively(tmp_path):
    write_folder(tmp_path / "data" / "a" / "cam0", 10)
    write_folder(tmp_path / "data" / "b", 10, ext=".jpg")
    write_video(tmp_path / "data" / "b" / "nested.mkv", 10, codec="ffv1")
    (tmp_path / "data" / "notes.txt").write_text("ignored")
    items = discover([tmp_path / "data"])
    assert items == sorted([str(tmp_path / "data" / "a" / "cam0"), str(tmp_path / "data" / "b"),
                            str(tmp_path / "data" / "b" / "nested.mkv")])
    src = VideoClipSource(tmp_path / "data" / "a", ClipSampling(length=5, random_start=False), image_fps=15)
    clips = take(src, 2)
    assert sorted(indices(c) for c in clips) == [[0, 1, 2, 3, 4], [5, 6, 7, 8, 9]]
    np.testing.assert_allclose(sorted(c.start for c in clips), [0.0, 5 / 15])


def test_corrupt_files_skipped_once_and_all_bad_raises(tmp_path, caplog):
    good = write_video(tmp_path / "good.mp4", 16)
    (tmp_path / "random.mp4").write_bytes(np.random.default_rng(0).bytes(3000))
    (tmp_path / "empty.avi").write_bytes(b"")
    data = good.read_bytes()
    (tmp_path / "truncated.mov").write_bytes(data[: len(data) // 3])
    caplog.set_level(logging.WARNING)
    src = VideoClipSource(tmp_path, ClipSampling(length=8, random_start=False))
    clips = take(src, 6)  # three epochs of the good file
    assert {c.source for c in clips} == {str(good)}
    assert src.skips.total == 3
    assert {i["item"] for i in src.skips.items} == {str(tmp_path / n) for n in ("random.mp4", "empty.avi", "truncated.mov")}
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 3  # one line per bad file, not per epoch

    bad_only = VideoClipSource([tmp_path / "random.mp4", tmp_path / "empty.avi"], ClipSampling(length=8))
    with pytest.raises(ValueError, match=r"no usable video.*random\.mp4.*empty\.avi"):
        next(iter(bad_only))
    with pytest.raises(ValueError, match="does not exist"):
        next(iter(VideoClipSource(tmp_path / "empty_dir_does_not_exist", ClipSampling(length=8))))


def test_decode_error_mid_stream_costs_its_frames_once(tmp_path, caplog):
    good = write_video(tmp_path / "good.mp4", 12)
    data = bytearray(write_video(tmp_path / "tmp.mkv", 30, codec="ffv1").read_bytes())
    n = len(data)
    data[n // 3 : 2 * (n // 3)] = np.random.default_rng(0).bytes(n // 3)  # probe still sees 9 frames
    (tmp_path / "tmp.mkv").unlink()
    (tmp_path / "broken.mkv").write_bytes(bytes(data))
    caplog.set_level(logging.WARNING)
    src = VideoClipSource([good, tmp_path / "broken.mkv"], ClipSampling(length=3, random_start=False))
    assert src.info(str(tmp_path / "broken.mkv")).num_frames == 9
    clips = take(src, 20)
    broken = [c for c in clips if c.source.endswith("broken.mkv")]
    # issue 16: the stream is not dropped; its clips of good frames go on (frame 8 does not decode)
    assert len(broken) >= 4 and all(indices(c) in ([0, 1, 2], [3, 4, 5]) for c in broken), [indices(c) for c in broken]
    assert src.skips.total == 1 and src.skips.items[0]["reason"].startswith("damaged: 1 of 9 frames undecodable")
    assert sum("broken.mkv" in r.getMessage() for r in caplog.records) == 1
    assert src.state_dict()["bad"] == [] and src.state_dict()["damaged"] == {str(tmp_path / "broken.mkv"): 0}


def test_resume_next_clips_identical(tmp_path):
    paths = [write_video(tmp_path / f"v{i}.mp4", 30 + 7 * i) for i in range(3)]
    s = ClipSampling(length=6, stride=2)
    ref = VideoClipSource(paths, s, seed=11)
    it = iter(ref)
    for _ in range(9):  # crosses an epoch boundary (epoch = 2 + 2 + 3 clips)
        next(it)
    state = ref.state_dict()
    expect = [next(it) for _ in range(6)]
    fresh = VideoClipSource(paths, s, seed=11)
    fresh.load_state_dict(state)
    got = take(fresh, 6)
    for e, g in zip(expect, got):
        assert e.source == g.source and np.array_equal(e.frames, g.frames)
        np.testing.assert_array_equal(e.timestamps, g.timestamps)


def test_disjoint_over_ranks_and_workers_and_reshuffle(tmp_path):
    paths = [str(write_video(tmp_path / f"v{i}.mp4", 8)) for i in range(8)]
    s = ClipSampling(length=8)
    seen = []
    for rank in range(2):
        for worker in range(2):
            src = VideoClipSource(paths, s, rank=rank, world_size=2, worker=worker, num_workers=2)
            assert len(src.items) == 2
            clips = take(src, 6)
            assert {c.source for c in clips} == set(src.items)
            seen.append(set(src.items))
    assert set().union(*seen) == set(paths) and sum(len(x) for x in seen) == 8
    # fewer streams than readers: every reader plans the same epoch and keeps every 4th clip
    few = paths[:3]
    s4 = ClipSampling(length=4, random_start=False)  # 2 clips per file, 6 per epoch
    got = []
    for rank in range(2):
        for worker in range(2):
            src = VideoClipSource(few, s4, seed=1, rank=rank, world_size=2, worker=worker, num_workers=2)
            assert not src.by_unit and src.items == few
            got.append([(c.source, indices(c)[0]) for c in take(src, len(src.plan(0)))])
    flat = [x for g in got for x in g]
    assert len(flat) == len(set(flat)) == 6  # disjoint, and together the whole epoch
    # every epoch visits every file, in a new order
    src = VideoClipSource(paths, s, seed=5)
    orders = [[c.source for c in take(src, 8)] for _ in range(3)]
    assert all(sorted(o) == sorted(paths) for o in orders) and len({tuple(o) for o in orders}) == 3


def test_probe_cached_and_decode_stops_early(tmp_path, monkeypatch):
    path = write_video(tmp_path / "long.mp4", 200, gop=10)
    probes, decoded = [], []
    real_probe, real_open = video_mod.probe, av.open
    monkeypatch.setattr(video_mod, "probe", lambda p, fps=30.0: probes.append(p) or real_probe(p, fps))

    class Counting:
        def __init__(self, c):
            self.c = c

        def __enter__(self):
            return self

        def __exit__(self, *a):
            self.c.close()

        def __getattr__(self, k):
            return getattr(self.c, k)

        def decode(self, *a, **k):
            for f in self.c.decode(*a, **k):
                decoded.append(f.pts)
                yield f

    monkeypatch.setattr(av, "open", lambda *a, **k: Counting(real_open(*a, **k)))
    src = VideoClipSource(path, ClipSampling(length=4, random_start=False))
    clip = src.read_clip(str(path), 170)
    assert indices(clip) == [170, 171, 172, 173]
    assert len(decoded) <= 14  # seek to the keyframe at or before 170, stop at 173; not 174 frames
    take(src, 100)  # two epochs of 50 clips
    assert probes == [str(path)]


@pytest.mark.skipif(not REAL_VIDEOS.is_dir(), reason=f"no real footage at {REAL_VIDEOS}")
def test_real_footage(tmp_path):
    files = sorted(REAL_VIDEOS.glob("*.mp4"))[:2]
    src = VideoClipSource(files, ClipSampling(length=16, stride=2, max_side=128), seed=0)
    for c in take(src, 3):
        assert c.frames.shape[0] == 16 and max(c.frames.shape[1:3]) == 128
        dt = np.diff(c.timestamps)
        assert np.all(dt > 0) and np.allclose(dt, dt[0], rtol=1e-3)
        assert c.frames.std() > 5  # real content, not a blank decode
