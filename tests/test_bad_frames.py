"""One bad frame costs that frame: the clips around it are still ingested, and the loss is reported."""

import json

import numpy as np

from bootstap.data.ingest import main as ingest
from media_files import NS, T0, jpeg, pattern, write_ros2


def compressed_stream(n, bad=(), h=24, w=32):
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        data = rng.bytes(300) if i in bad else jpeg(pattern(h, w, i))
        t = T0 + i * NS // 10
        out.append(("compressed", {"format": "jpeg", "data": data}, t, t + 1000))
    return out


def test_a_corrupt_jpeg_costs_only_the_clip_that_holds_it(tmp_path, capsys):
    log = write_ros2(tmp_path / "log.mcap", {"/cam/a": compressed_stream(24, bad={12})})
    out = tmp_path / "shards"
    assert ingest([str(log), "--out", str(out), "--clip-len", "8", "--workers", "1"]) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["total_clips"] == 2  # frames 0-7 and 16-23; 8-15 holds the bad frame (was 0: one batch of 24 frames)
    topic = m["inputs"][str(log.resolve())]["topics"]["/cam/a"]
    assert topic["bad_frames"] == [12] and topic["clips"] == 2
    reasons = [s["reason"] for s in m["skipped"]]
    assert any(r.startswith("1 undecodable frame(s) (first: message 12") for r in reasons)
    assert any(r.startswith("1 undecodable frame(s) dropped (messages 12)") for r in reasons)
    assert "undecodable frame(s) dropped (messages 12)" in capsys.readouterr().out  # said, not only in the manifest


def test_a_corrupt_first_frame_does_not_refuse_the_topic(tmp_path):
    log = write_ros2(tmp_path / "log.mcap", {"/cam/a": compressed_stream(24, bad={0})})
    out = tmp_path / "shards"
    ingest([str(log), "--out", str(out), "--clip-len", "8", "--workers", "1"])
    m = json.loads((out / "manifest.json").read_text())
    assert m["total_clips"] == 2, m["skipped"]
