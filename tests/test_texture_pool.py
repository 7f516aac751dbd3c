"""`data.synthetic=realtex` textures from any input `bootstap train` reads: the frame pool of an MCAP log is its
camera streams' evenly spaced frames, the same pool an image folder of those frames gives, in bounded memory."""

from __future__ import annotations

import numpy as np
import pytest
from media_files import NS, T0, raw_fields, write_mp4, write_ros2

from bootstap.data.labeled.real_texture_source import RealTextureSource, realtex_config, texture_pool


def coded_frame(topic: int, i: int, h: int = 24, w: int = 32) -> np.ndarray:
    """R = the frame's number, G = its topic, B = a ramp (so crops have texture)."""
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 0], img[..., 1] = i, 100 * topic
    img[..., 2] = np.linspace(0, 255, w, dtype=np.float32)[None, :].round().astype(np.uint8)
    return img


def write_log(path, counts: list[int]):
    topics = {f"/cam{k}/image_raw": [("raw", raw_fields(coded_frame(k, i), "rgb8"), T0 + i * NS // 30,
                                      T0 + i * NS // 30 + 3_000_000) for i in range(n)]
              for k, n in enumerate(counts)}
    return write_ros2(path, topics)


def numbers(frames, index, group):
    return [int(f[0, 0, 0]) for f, g in zip(frames, index) if g == group]


def evenly_spaced(n: int, k: int) -> list[int]:
    """`load_frame_pool`'s rule, written out: k of n frames, 5 % left out at either end."""
    lo, hi = int(0.05 * n), max(int(0.05 * n) + 1, n - int(0.05 * n))
    return sorted({int(round(v)) for v in np.linspace(lo, hi - 1, min(k, hi - lo))})


def test_an_mcap_log_gives_each_topic_its_evenly_spaced_frames(tmp_path):
    log = write_log(tmp_path / "run.mcap", [12, 16])
    frames, index = texture_pool([str(log)], 4, None)
    assert index == [0] * 4 + [1] * 4
    assert numbers(frames, index, 0) == evenly_spaced(12, 4) == [0, 4, 7, 11]
    assert numbers(frames, index, 1) == evenly_spaced(16, 4)
    assert {int(f[0, 0, 1]) for f in frames[4:]} == {100} and frames[0].shape == (24, 32, 3)


def test_the_log_and_an_image_folder_of_its_frames_give_the_same_pool(tmp_path):
    import cv2

    log = write_log(tmp_path / "run.mcap", [14])
    folder = tmp_path / "cam0"
    folder.mkdir()
    for i in range(14):
        cv2.imwrite(str(folder / f"{i:04d}.png"), cv2.cvtColor(coded_frame(0, i), cv2.COLOR_RGB2BGR))
    a, ia = texture_pool([str(log)], 5, None)
    b, ib = texture_pool([str(folder)], 5, None)
    assert ia == ib and len(a) == 5 and all(np.array_equal(x, y) for x, y in zip(a, b))


def test_a_long_stream_is_thinned_to_a_bounded_spread_of_its_frames(tmp_path):
    """200 frames (12 whole clips of 16: frames 0-191), 3 wanted, so at most 12 held at a time: the 3 given are
    spread over the stream as evenly spaced ones would be (10, 96, 181), within one span of the thinning."""
    log = write_log(tmp_path / "long.mcap", [200])
    frames, index = texture_pool([str(log)], 3, None)
    got = numbers(frames, index, 0)
    assert len(got) == 3 and got == sorted(set(got))
    assert got[0] < 30 and abs(got[1] - 96) < 20 and got[2] > 165


def test_videos_and_a_log_together_are_separate_streams(tmp_path):
    rng = np.random.default_rng(0)
    videos = [str(write_mp4(tmp_path / f"{n}.mp4", [(rng.random((72, 96, 3)) * 255).astype(np.uint8)] * 6))
              for n in ("b", "a")]
    log = write_log(tmp_path / "run.mcap", [10])
    frames, index = texture_pool([str(log), *videos], 2, 64)
    assert len(set(index)) == len(videos) + 1 and index == sorted(index)
    assert index.count(index[-1]) == 2 and numbers(frames, index, index[-1]) == evenly_spaced(10, 2)


def test_a_short_stream_still_gives_its_frames(tmp_path):
    log = write_log(tmp_path / "short.mcap", [5])
    frames, index = texture_pool([str(log)], 4, None)
    assert numbers(frames, index, 0) == evenly_spaced(5, 4) == [0, 1, 3, 4]


def test_realtex_clips_are_made_from_a_log(tmp_path):
    log = write_log(tmp_path / "run.mcap", [24, 24])
    src = RealTextureSource([str(log)], realtex_config((16, 16), 4, 4, {"min_texture": 0.0}), frames_per_video=3)
    clip = next(iter(src))
    assert clip.video.shape == (4, 16, 16, 3) and clip.tracks.shape == (4, 4, 2)


def test_the_config_takes_a_log_as_texture_and_names_a_missing_one(tmp_path):
    from bootstap.train.train_config import ConfigError, DataConf, TrainConf, validate

    log = write_log(tmp_path / "run.mcap", [8])

    def conf(textures):
        cfg = TrainConf(data=DataConf(real=[str(log)], synthetic="realtex", texture_videos=textures))
        cfg.model.checkpoint, cfg.optim.warmup_steps = "bundled:ego-small", 0
        return cfg

    validate(conf([str(log)]))
    with pytest.raises(ConfigError, match="data.texture_videos.*nowhere.mcap"):
        validate(conf([str(tmp_path / "nowhere.mcap")]))
