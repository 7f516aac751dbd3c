"""`bootstap track LOG.mcap --topic T`: same outputs as for a video, plus per-frame log timestamps."""

import json

import numpy as np
import pytest
import torch
from media_files import NS, T0, jpeg, pattern, ros2_rgb_stream, write_mp4, write_ros2

from bootstap.cli import main as cli
from model import TAPNext
from model.checkpoint import export_checkpoint
from model.tracker import Tracker

DT = NS // 10


pytestmark = pytest.mark.usefixtures("one_thread")


def tiny():
    torch.manual_seed(4)
    return TAPNext(image_size=(32, 32), width=32, num_heads=2, lru_width=32, depth=2).eval()


def two_topics(path, n=6):
    jpg = [("compressed", {"format": "jpeg", "data": jpeg(pattern(40, 48, i))}, T0 + i * DT + 1000, T0 + i * DT + 2000)
           for i in range(n)]
    return write_ros2(path, {"/cam/raw": ros2_rgb_stream(n, dt_ns=DT), "/cam/jpeg": jpg})


def test_track_a_topic_writes_tracks_with_log_timestamps(tmp_path, capsys, monkeypatch):
    log = two_topics(tmp_path / "run1.mcap")
    ckpt = export_checkpoint(tiny(), tmp_path / "m.pt")
    monkeypatch.chdir(tmp_path)
    assert cli(["track", str(log), "0,10,10", "2,20,12", "--checkpoint", str(ckpt), "--topic", "/cam/raw"]) == 0
    out = tmp_path / "outputs/track/run1-cam_raw"
    data = np.load(out / "tracks.npz")
    assert data["tracks"].shape == (2, 6, 2) and data["visible"].shape == (2, 6)
    logged = T0 + np.arange(6) * DT + 3_000_000  # ros2_rgb_stream: log time 3 ms after the stamp
    assert np.array_equal(data["log_time_ns"], logged) and np.array_equal(data["stamp_ns"], T0 + np.arange(6) * DT)
    assert data["log_time_ns"].dtype == np.int64 and np.array_equal(data["publish_time_ns"], logged)
    frames = np.stack([pattern(24, 32, i) for i in range(6)])  # what the topic holds, in order
    expect = Tracker(tiny()).track(frames, np.array([[0, 10, 10], [2, 20, 12]], np.float32))
    assert np.allclose(data["tracks"], expect.tracks, atol=1e-4)
    meta = json.loads((out / "tracks.json").read_text())
    assert meta["topic"] == "/cam/raw" and meta["log"] == str(log) and meta["frame_order_clock"] == "stamp"
    assert meta["log_time_ns"] == logged.tolist() and meta["frames"] == 6 and meta["size_hw"] == [24, 32]
    assert (out / "overlay.mp4").stat().st_size > 0 and (out / "contact_sheet.png").stat().st_size > 0
    # a compressed topic: its size comes from the pixels, and is checked before tracking
    assert cli(["track", str(log), "5,40,30", "--checkpoint", str(ckpt), "--topic", "/cam/jpeg", "--out", "j"]) == 0
    assert np.load(tmp_path / "j/tracks.npz")["tracks"].shape == (1, 6, 2)
    capsys.readouterr()
    assert cli(["track", str(log), "0,50,10", "--checkpoint", str(ckpt), "--topic", "/cam/jpeg"]) == 2
    assert "is outside the video (6 frames, 48x40 px)" in capsys.readouterr().err


def test_topic_choice_errors_are_one_line(tmp_path, capsys):
    log = two_topics(tmp_path / "run.mcap", n=3)
    for argv, expect in (([], f"{log} has 2 camera topics: /cam/jpeg, /cam/raw; choose one with --topic"),
                         (["--topic", "/nope"], "--topic /nope is not one of the camera topics (/cam/jpeg, /cam/raw)"),
                         (["--topic", "/cam/*"], "--topic /cam/* matches several camera topics")):
        assert cli(["track", str(log), "0,5,5", *argv]) == 2
        err = capsys.readouterr().err
        assert expect in err and err.count("\n") == 1, err
    clip = write_mp4(tmp_path / "v.mp4", [pattern(24, 32, i) for i in range(3)])
    assert cli(["track", str(clip), "--topic", "/cam/raw"]) == 2
    assert "--topic is for MCAP logs" in capsys.readouterr().err


def test_the_only_camera_topic_needs_no_topic(tmp_path):
    log = write_ros2(tmp_path / "one.mcap", {"/front/image": ros2_rgb_stream(4, dt_ns=DT)})
    ckpt = export_checkpoint(tiny(), tmp_path / "m.pt")
    assert cli(["track", str(log), "--grid", "2", "--checkpoint", str(ckpt), "--out", str(tmp_path / "o")]) == 0
    assert json.loads((tmp_path / "o/tracks.json").read_text())["topic"] == "/front/image"
