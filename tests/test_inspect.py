"""`bootstap inspect`: MCAP topics table/JSON, video stream info, clear failures with exit code 2."""

import json

import numpy as np
import pytest

from bootstap.cli import main as cli_main
from bootstap.data.intake.inspect import main

from media_files import NS, T0, mono16_raw, pattern, ros2_rgb_stream, truncate, write_foxglove_pb, write_mp4, write_ros2


def test_mcap_json_and_table(tmp_path, capsys):
    p = write_ros2(tmp_path / "r.mcap", {"/cam/a": ros2_rgb_stream(31, dt_ns=NS // 15),
                                         "/cam/depth": [("raw", mono16_raw(), T0, T0)]})
    assert main([str(p), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["type"] == "mcap" and d["header"]["profile"] == "ros2" and d["damage"] is None
    (t,) = d["camera_topics"]
    assert (t["topic"], t["schema"], t["message_encoding"], t["encoding"], t["messages"], t["width"], t["height"]) == \
        ("/cam/a", "sensor_msgs/msg/Image", "cdr", "rgb8", 31, 32, 24)
    assert t["fps"] == pytest.approx(15.0) and t["duration_s"] == pytest.approx(2.0, abs=1e-5) and t["clock"] == "stamp"
    assert d["unusable_topics"] == [{"topic": "/cam/depth", "reason": "depth image (encoding 16UC1)"}]

    assert cli_main(["inspect", str(p)]) == 0
    out = capsys.readouterr().out.splitlines()
    row = next(line for line in out if line.startswith("/cam/a"))
    assert row.split()[:6] == ["/cam/a", "sensor_msgs/msg/Image", "cdr", "rgb8", "31", "32x24"]
    assert "skipped /cam/depth: depth image (encoding 16UC1)" in out


def test_mcap_video_size_and_truncated(tmp_path, capsys):
    p = write_foxglove_pb(tmp_path / "f.mcap", 3, video_frames=[pattern(48, 64, i) for i in range(12)])
    assert main([str(p), "--json"]) == 0
    d = {t["topic"]: t for t in json.loads(capsys.readouterr().out)["camera_topics"]}
    assert (d["/fox/video"]["width"], d["/fox/video"]["height"], d["/fox/video"]["messages"]) == (64, 48, 12)
    assert (d["/fox/jpeg"]["width"], d["/fox/jpeg"]["height"]) == (32, 24)
    cut = truncate(write_ros2(tmp_path / "g.mcap", {"/cam": ros2_rgb_stream(40)}, chunk_size=8000), tmp_path / "cut.mcap", 0.5)
    assert main([str(cut)]) == 0
    text = capsys.readouterr().out
    assert "read scan" in text and "damaged: stopped at damaged data" in text


def test_video(tmp_path, capsys):
    p = write_mp4(tmp_path / "v.mp4", [pattern(48, 64, i) for i in range(15)], fps=10)
    assert main([str(p), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert (d["codec"], d["width"], d["height"], d["fps"], d["frames"]) == ("h264", 64, 48, 10.0, 15)
    assert d["duration_s"] == pytest.approx(1.5)
    assert main([str(p)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith(f"{p}: video (mov,mp4")
    assert lines[1].split()[:5] == ["codec", "width", "height", "fps", "frames"]
    assert lines[2].split()[:5] == ["h264", "64", "48", "10.000", "15"]


@pytest.mark.parametrize("name", ["missing.mcap", "junk.mcap", "junk.mp4"])
def test_bad_files_exit_2_with_one_line(tmp_path, capsys, name):
    p = tmp_path / name
    if name.startswith("junk"):
        p.write_bytes(np.random.default_rng(0).bytes(2000))
    assert main([str(p)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"bootstap inspect: error: {p}: ")
    assert ("no such file" in err[0]) if name.startswith("missing") else ("cannot read" in err[0])
