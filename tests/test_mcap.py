"""MCAP camera reading: every schema/encoding, clocks, damaged files, and McapClipSource."""

import itertools
import struct

import numpy as np
import pytest
from mcap.reader import make_reader

from bootstap.data.media.image_decode import DepthImage, UnsupportedImage, decode_compressed, decode_raw
from bootstap.data.robot.mcap_reader import McapFile, build_indexes, choose_clock, discover, read_frames
from bootstap.data.robot.mcap_source import McapClipSource
from bootstap.data.core.types import ClipSampling

from media_files import (NS, T0, frame_id_of, jpeg, pattern, png, raw_fields, ros2_rgb_stream, truncate,
                         write_foxglove_pb, write_json, write_no_summary, write_ros1, write_ros2)

H, W = 24, 32


def read_all(path, topics=None):
    """{topic: [RGB frames in time order]}, [(topic, reason)], {topic: StreamIndex}, damage."""
    with McapFile(path) as mf:
        streams, skipped, built = discover(mf, topics)
        rest = [s.topic for s in streams if s.topic not in built]
        idx = {**built, **build_indexes(mf, rest)}
        out = {}
        for t, ix in idx.items():
            fr = read_frames(mf, ix, ix.order)
            out[t] = [fr[int(o)] for o in ix.order]
        return out, skipped, idx, mf.damage


def err(a, b):
    return float(np.abs(a.astype(np.int32) - b.astype(np.int32)).mean())


def limited_yuv(rgb):
    r, g, b = [rgb[..., k].astype(np.float64) for k in range(3)]
    y = 16 + (65.481 * r + 128.553 * g + 24.966 * b) / 255
    u = 128 + (-37.797 * r - 74.203 * g + 112 * b) / 255
    v = 128 + (112 * r - 93.786 * g - 18.214 * b) / 255
    return y, (u[:, 0::2] + u[:, 1::2]) / 2, (v[:, 0::2] + v[:, 1::2]) / 2


def pack_uyvy(rgb):
    y, u, v = limited_yuv(rgb)
    return np.stack([u, y[:, 0::2], v, y[:, 1::2]], -1).reshape(rgb.shape[0], -1).round().astype(np.uint8)


def pack_yuyv(rgb):
    y, u, v = limited_yuv(rgb)
    return np.stack([y[:, 0::2], u, y[:, 1::2], v], -1).reshape(rgb.shape[0], -1).round().astype(np.uint8)


def mosaic(rgb, pat):
    m = np.zeros(rgb.shape[:2], np.uint8)
    for k, (dy, dx) in enumerate([(0, 0), (0, 1), (1, 0), (1, 1)]):
        m[dy::2, dx::2] = rgb[dy::2, dx::2, "rgb".index(pat[k])]
    return m


def mono16(i):
    return (pattern(H, W, i)[..., 0].astype(np.uint16) * 257 + 3 * i).astype(np.uint16)


def to8(v):
    return ((v.astype(np.uint32) * 255 + 32767) // 65535).astype(np.uint8)


# ---------------------------------------------------------------- pixel decoding

@pytest.mark.parametrize("pat", ["rggb", "bggr", "gbrg", "grbg"])
def test_bayer_patterns_use_the_ros_names(pat):
    rgb = pattern(H, W, 3)
    m = mosaic(rgb, pat)
    good = decode_raw(W, H, f"bayer_{pat}8", W, m.tobytes())
    assert err(good[2:-2, 2:-2], rgb[2:-2, 2:-2]) < 1.0
    other = {"rggb": "bggr", "bggr": "rggb", "gbrg": "grbg", "grbg": "gbrg"}[pat]
    assert err(decode_raw(W, H, f"bayer_{other}8", W, m.tobytes()), rgb) > 20


def test_raw_encodings_decode_exactly():
    rgb = pattern(H, W, 4)
    assert np.array_equal(decode_raw(W, H, "rgb8", W * 3 + 5, raw_fields(rgb, "rgb8", pad=5)["data"]), rgb)
    assert np.array_equal(decode_raw(W, H, "bgr8", W * 3, rgb[..., ::-1].tobytes()), rgb)
    rgba = np.concatenate([rgb, np.full((H, W, 1), 7, np.uint8)], -1)
    assert np.array_equal(decode_raw(W, H, "rgba8", W * 4, rgba.tobytes()), rgb)
    bgra = np.concatenate([rgb[..., ::-1], np.full((H, W, 1), 7, np.uint8)], -1)
    assert np.array_equal(decode_raw(W, H, "bgra8", W * 4, bgra.tobytes()), rgb)
    g = rgb[..., 1]
    out = decode_raw(W, H, "mono8", W, g.tobytes())
    assert out.shape == (H, W, 3) and all(np.array_equal(out[..., k], g) for k in range(3))
    v = mono16(2)
    be = decode_raw(W, H, "mono16", W * 2, v.astype(">u2").tobytes(), is_bigendian=True)
    le = decode_raw(W, H, "mono16", W * 2, v.astype("<u2").tobytes(), is_bigendian=False)
    assert np.array_equal(be[..., 0], to8(v)) and np.array_equal(le, be)
    wrong = decode_raw(W, H, "mono16", W * 2, v.astype(">u2").tobytes(), is_bigendian=False)
    assert not np.array_equal(wrong, be)


def test_yuv422_variants():
    rgb = pattern(H, W, 6)
    for enc, buf in [("uyvy", pack_uyvy(rgb)), ("yuv422", pack_uyvy(rgb)), ("yuyv", pack_yuyv(rgb)),
                     ("yuv422_yuy2", pack_yuyv(rgb))]:
        assert err(decode_raw(W, H, enc, W * 2, buf.tobytes()), rgb) < 3.0, enc
    assert err(decode_raw(W, H, "yuyv", W * 2, pack_uyvy(rgb).tobytes()), rgb) > 30  # swapped layout is wrong


def test_depth_and_unsupported_are_refused():
    with pytest.raises(DepthImage, match="16UC1"):
        decode_raw(W, H, "16UC1", W * 2, bytes(W * H * 2))
    with pytest.raises(DepthImage, match="32FC1"):
        decode_raw(W, H, "32FC1", W * 4, bytes(W * H * 4))
    with pytest.raises(UnsupportedImage, match="64FC3"):
        decode_raw(W, H, "64FC3", W * 24, bytes(W * H * 24))
    with pytest.raises(UnsupportedImage, match="bytes for"):
        decode_raw(W, H, "rgb8", W * 3, bytes(100))
    with pytest.raises(DepthImage, match="compressedDepth"):
        decode_compressed(bytes(12) + png(mono16(0)), "16UC1; compressedDepth png")
    with pytest.raises(UnsupportedImage, match="not a JPEG"):
        decode_compressed(b"hello world!", "jpeg")


# ---------------------------------------------------------------- files, every schema

def test_ros2_every_encoding(tmp_path):
    def msgs(make, kind="raw"):
        return [(kind, make(i), T0 + i * NS // 10, T0 + i * NS // 10 + 1000) for i in range(3)]

    rgba = lambda i: np.concatenate([pattern(H, W, i), np.full((H, W, 1), 9, np.uint8)], -1)  # noqa: E731
    topics = {
        "/cam/rgb_padded": msgs(lambda i: raw_fields(pattern(H, W, i), "rgb8", pad=8)),
        "/cam/bgr": msgs(lambda i: raw_fields(pattern(H, W, i)[..., ::-1], "bgr8")),
        "/cam/rgba": msgs(lambda i: raw_fields(rgba(i), "rgba8")),
        "/cam/bgra": msgs(lambda i: raw_fields(rgba(i)[..., [2, 1, 0, 3]], "bgra8")),
        "/cam/mono8": msgs(lambda i: raw_fields(pattern(H, W, i)[..., 0], "mono8")),
        "/cam/mono16_be": msgs(lambda i: raw_fields(mono16(i), "mono16", bigendian=True)),
        "/cam/bayer": msgs(lambda i: raw_fields(mosaic(pattern(H, W, i), "rggb"), "bayer_rggb8")),
        "/cam/uyvy": msgs(lambda i: raw_fields(pack_uyvy(pattern(H, W, i)).reshape(H, W, 2), "yuv422")),
        "/cam/yuyv": msgs(lambda i: raw_fields(pack_yuyv(pattern(H, W, i)).reshape(H, W, 2), "yuv422_yuy2")),
        "/cam/jpeg": msgs(lambda i: {"format": "rgb8; jpeg compressed bgr8", "data": jpeg(pattern(H, W, i))}, "compressed"),
        "/cam/png": msgs(lambda i: {"format": "png", "data": png(pattern(H, W, i))}, "compressed"),
        "/cam/depth": msgs(lambda i: raw_fields(mono16(i), "16UC1")),
        "/cam/float": msgs(lambda i: raw_fields(np.zeros((H, W * 4), np.uint8), "32FC1")),
        "/cam/depth/image_raw": msgs(lambda i: raw_fields(mono16(i), "mono16")),
        "/cam/image/compressedDepth": msgs(lambda i: {"format": "16UC1; compressedDepth png", "data": bytes(12) + png(mono16(i))},
                                           "compressed"),
    }
    path = write_ros2(tmp_path / "all.mcap", topics)
    frames, skipped, idx, damage = read_all(path)
    assert damage is None
    assert dict(skipped) == {
        "/cam/depth": "depth image (encoding 16UC1)",
        "/cam/float": "depth image (encoding 32FC1)",
        "/cam/depth/image_raw": "depth image (topic/frame name)",
        "/cam/image/compressedDepth": "depth image (format '16UC1; compressedDepth png')",
    }
    assert len(frames) == 11 and all(len(v) == 3 for v in frames.values())
    for i in range(3):
        p = pattern(H, W, i)
        for t in ("/cam/rgb_padded", "/cam/bgr", "/cam/rgba", "/cam/bgra", "/cam/png"):
            assert np.array_equal(frames[t][i], p), t
        assert np.array_equal(frames["/cam/mono8"][i], np.repeat(p[..., :1], 3, -1))
        assert np.array_equal(frames["/cam/mono16_be"][i][..., 2], to8(mono16(i)))
        assert err(frames["/cam/bayer"][i][2:-2, 2:-2], p[2:-2, 2:-2]) < 1.0
        assert err(frames["/cam/uyvy"][i], p) < 3.0 and err(frames["/cam/yuyv"][i], p) < 3.0
        assert err(frames["/cam/jpeg"][i], p) < 3.0
    assert idx["/cam/bgr"].clock == "stamp"
    np.testing.assert_allclose(idx["/cam/bgr"].timestamps - T0 / 1e9, [0, 0.1, 0.2], atol=1e-6)


def test_ros1_files(tmp_path):
    frames, skipped, idx, _ = read_all(write_ros1(tmp_path / "r1.mcap", 4))
    assert sorted(frames) == ["/cam/compressed", "/cam/image_raw"] and skipped == []
    assert idx["/cam/image_raw"].info.schema == "sensor_msgs/Image"
    for i in range(4):
        assert np.array_equal(frames["/cam/image_raw"][i], pattern(H, W, i))  # bgr8 swapped to RGB
        assert err(frames["/cam/compressed"][i], pattern(H, W, i)) < 3.0
    np.testing.assert_allclose(idx["/cam/compressed"].timestamps - T0 / 1e9, [0, 0.1, 0.2, 0.3], atol=1e-6)


def test_foxglove_protobuf_images_and_h264_video(tmp_path):
    src = [pattern(48, 64, i) for i in range(25)]
    frames, skipped, idx, _ = read_all(write_foxglove_pb(tmp_path / "fox.mcap", 5, video_frames=src))
    assert sorted(frames) == ["/fox/jpeg", "/fox/raw", "/fox/video"] and skipped == []
    for i in range(5):
        assert np.array_equal(frames["/fox/raw"][i], pattern(H, W, i))
        assert err(frames["/fox/jpeg"][i], pattern(H, W, i)) < 3.0
    assert len(frames["/fox/video"]) == 25
    assert idx["/fox/video"].keyframe.nonzero()[0].tolist() == [0, 10, 20]
    for i in range(25):
        assert err(frames["/fox/video"][i], src[i]) < 4.0, i
    # a window that starts inside a GOP is decoded from the keyframe before it
    with McapFile(tmp_path / "fox.mcap") as mf:
        ix = build_indexes(mf, ["/fox/video"])["/fox/video"]
        got = read_frames(mf, ix, [13, 14])
    assert sorted(got) == [13, 14] and err(got[13], src[13]) < 4.0


def test_json_channels(tmp_path):
    frames, skipped, idx, _ = read_all(write_json(tmp_path / "j.mcap", 4))
    assert sorted(frames) == ["/json/png", "/json/raw"]
    for i in range(4):
        assert np.array_equal(frames["/json/png"][i], pattern(H, W, i))
        assert np.array_equal(frames["/json/raw"][i], pattern(H, W, i))
    assert idx["/json/png"].clock == "stamp"


# ---------------------------------------------------------------- damaged files

def _footer_summary_start(data: bytes) -> int:
    return struct.unpack_from("<Q", data, len(data) - 8 - 29 + 9)[0]


def test_truncated_and_summaryless_files_yield_everything_before_the_damage(tmp_path):
    n = 40
    good = write_ros2(tmp_path / "good.mcap", {"/cam": ros2_rgb_stream(n)}, chunk_size=8000)
    with open(good, "rb") as f:
        s = make_reader(f).get_summary()
    data = good.read_bytes()
    cut = int(len(data) * 0.6)
    ends = [c.message_end_time for c in s.chunk_indexes if c.chunk_start_offset + c.chunk_length <= cut]
    logs = [m[3] for m in ros2_rgb_stream(n)]
    expected = sum(t <= max(ends) for t in logs)
    assert 0 < expected < n

    frames, _, idx, damage = read_all(truncate(good, tmp_path / "cut.mcap", 0.6))
    assert "EndOfFile" in damage and len(frames["/cam"]) == expected
    assert [frame_id_of(f[0, 0, 2]) for f in frames["/cam"]] == list(range(expected))
    assert all(np.array_equal(frames["/cam"][i], pattern(H, W, i)) for i in range(expected))

    (tmp_path / "nosum.mcap").write_bytes(data[: _footer_summary_start(data)])  # crashed before the summary
    frames, _, _, damage = read_all(tmp_path / "nosum.mcap")
    assert damage is not None and len(frames["/cam"]) == n

    frames, _, _, damage = read_all(write_no_summary(tmp_path / "ns.mcap", 6))  # valid file, no summary
    assert damage is None and [len(frames[t]) for t in ("/json/png", "/json/raw")] == [6, 6]

    truncate(good, tmp_path / "tiny.mcap", 100 / len(data))
    src = McapClipSource([str(tmp_path / "tiny.mcap")], sampling=ClipSampling(length=4))
    with pytest.raises(ValueError, match="tiny.mcap"):
        next(iter(src))


def test_clock_choice():
    log = T0 + np.arange(10) * (NS // 30)
    zeros = np.zeros(10, np.int64)
    assert choose_clock(zeros, log, log)[1] == "log_time"
    old = log - 5 * 365 * 86400 * NS + 123  # replayed bag: stamps years older than log_time
    t, name = choose_clock(old, log, log)
    assert name == "stamp" and np.array_equal(t, old)
    written_at = np.full(10, T0 + 97_000_000 * NS) + np.arange(10) * 1000  # mcap_protobuf's default publish_time
    assert choose_clock(zeros, written_at, log)[1] == "log_time"
    jump = old.copy()
    jump[5:] += 3600 * NS  # a clock that jumps
    assert choose_clock(jump, log + 50_000, log)[1] == "publish_time"


def test_out_of_order_stamps_are_sorted(tmp_path):
    msgs = ros2_rgb_stream(8)
    order = [0, 2, 1, 3, 5, 4, 6, 7]  # logged out of capture order (jitter)
    jittered = [(msgs[order[j]][0], msgs[order[j]][1], msgs[order[j]][2], msgs[j][3]) for j in range(8)]
    frames, _, idx, _ = read_all(write_ros2(tmp_path / "j.mcap", {"/cam": jittered}))
    assert idx["/cam"].clock == "stamp"
    assert [frame_id_of(f[0, 0, 2]) for f in frames["/cam"]] == list(range(8))
    assert np.all(np.diff(idx["/cam"].timestamps) > 0)


# ---------------------------------------------------------------- McapClipSource

def _streams_dir(tmp_path, n_files=2, n=30):
    for k in range(n_files):
        write_ros2(tmp_path / f"f{k}.mcap", {"/cam/a": ros2_rgb_stream(n, t0=T0 + k * NS),
                                            "/cam/b": ros2_rgb_stream(n, encoding="bgr8", t0=T0 + k * NS)})
    return tmp_path


def _epoch0(src):
    it = iter(src)
    out = []
    clip = next(it)
    while src.epoch == 0:
        out.append((clip.source, round(float(clip.start), 4)))
        clip = next(it)
    return out


@pytest.mark.parametrize("n_files", [2, 1])  # 4 streams: split by stream; 2 streams: split by clip
def test_readers_are_disjoint_and_cover_everything(tmp_path, n_files):
    _streams_dir(tmp_path, n_files)
    s = ClipSampling(length=4, random_start=False)
    got = [_epoch0(McapClipSource([str(tmp_path)], sampling=s, rank=r, world_size=2, worker=w, num_workers=2))
           for r in range(2) for w in range(2)]
    flat = [x for g in got for x in g]
    assert len(flat) == len(set(flat)) == n_files * 2 * 7  # 30 frames -> 7 clips of 4 per stream
    assert all(g for g in got)
    single = _epoch0(McapClipSource([str(tmp_path)], sampling=s))
    assert sorted(single) == sorted(flat)


def test_reader_whose_streams_are_all_unusable_falls_back(tmp_path):
    write_ros2(tmp_path / "f0.mcap", {"/cam/a": ros2_rgb_stream(30), "/cam/b": ros2_rgb_stream(30)})
    write_ros2(tmp_path / "f1.mcap", {"/cam/a": ros2_rgb_stream(30), "/cam/b": ros2_rgb_stream(2)})
    s = ClipSampling(length=4, random_start=False)
    got = [_epoch0(McapClipSource([str(tmp_path)], sampling=s, rank=r, world_size=4)) for r in range(4)]
    owners = [{x[0].replace(f"{tmp_path}/", "") for x in g} for g in got]
    assert owners[:3] == [{"f0.mcap:/cam/a"}, {"f0.mcap:/cam/b"}, {"f1.mcap:/cam/a"}]
    assert len(got[3]) == 21 // 4 + (3 < 21 % 4)  # every 4th of the 3 x 7 usable clips, not a crash


def test_clips_resume_and_reshuffle(tmp_path):
    _streams_dir(tmp_path)
    s = ClipSampling(length=5, stride=2, max_side=16)
    src = McapClipSource([str(tmp_path)], sampling=s, seed=7)
    it = iter(src)
    first = [next(it) for _ in range(9)]
    state = src.state_dict()
    expected = [next(it) for _ in range(12)]  # crosses into epoch 1 (4 streams x 3 clips per epoch)
    again = McapClipSource([str(tmp_path)], sampling=s, seed=7)
    again.load_state_dict(state)
    got = list(itertools.islice(iter(again), 12))
    for a, b in zip(expected, got):
        assert a.source == b.source and np.array_equal(a.frames, b.frames) and np.array_equal(a.timestamps, b.timestamps)
    c = first[0]
    assert c.frames.shape == (5, 12, 16, 3)  # 24x32 capped to a longer side of 16
    assert c.source.rsplit(":", 1)[1] in ("/cam/a", "/cam/b") and c.source.split(":")[0].endswith(".mcap")
    np.testing.assert_allclose(np.diff(c.timestamps), 2 / 30, atol=1e-6)
    ep0 = [(x.source, x.start) for x in first + expected[:3]]
    ep1 = [(x.source, x.start) for x in expected[3:]]
    assert ep0 != ep1  # fresh random starts and order each epoch


def test_fps_resampling_padding_topics_and_skips(tmp_path):
    write_ros2(tmp_path / "a.mcap", {"/cam/long": ros2_rgb_stream(20), "/cam/short": ros2_rgb_stream(3),
                                     "/cam/depth": [("raw", raw_fields(mono16(0), "16UC1"), T0, T0)]})
    (tmp_path / "junk.mcap").write_bytes(np.random.default_rng(0).bytes(3000))
    src = McapClipSource([str(tmp_path)], topics=["/cam/l*"], sampling=ClipSampling(length=4, fps=10.0, random_start=False))
    c = next(iter(src))
    assert c.source == f"{tmp_path / 'a.mcap'}:/cam/long"
    assert [frame_id_of(f[0, 0, 2]) for f in c.frames] == [0, 3, 6, 9]
    np.testing.assert_allclose(np.diff(c.timestamps), 0.1, atol=1e-6)
    assert src.skips.counts == {"not an MCAP file (InvalidMagic)": 1}
    assert src.skips.items[0]["item"].endswith("junk.mcap")

    src = McapClipSource([str(tmp_path)], sampling=ClipSampling(length=5, pad_short=True, random_start=False))
    clips = list(itertools.islice(iter(src), 5))
    short = [c for c in clips if c.source.endswith("/cam/short")]
    assert short and short[0].valid.tolist() == [True, True, True, False, False]
    assert src.skips.counts["depth image (encoding 16UC1)"] == 1

    with pytest.raises(ValueError, match="no usable camera stream"):
        next(iter(McapClipSource([str(tmp_path)], topics="/nope", sampling=ClipSampling(length=4))))
    with pytest.raises(ValueError, match="junk.mcap"):
        next(iter(McapClipSource([str(tmp_path / "junk.mcap")])))
