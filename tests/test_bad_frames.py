"""One bad frame costs that frame: the clips around it are still ingested, and the loss is reported."""

import json

import numpy as np

from bootstap.data.intake.ingest import main as ingest
from media_files import NS, T0, jpeg, pattern, write_ros2


def compressed_stream(n, bad=(), h=24, w=32):
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        data = rng.bytes(300) if i in bad else jpeg(pattern(h, w, i))
        t = T0 + i * NS // 10
        out.append(("compressed", {"format": "jpeg", "data": data}, t, t + 1000))
    return out


def _starts(out):
    import tarfile

    starts = []
    for shard in sorted(out.glob("*.tar")):
        with tarfile.open(shard) as tf:
            starts += [json.loads(tf.extractfile(m).read())["timestamps"][0] for m in tf if m.name.endswith(".json")]
    return sorted(round((t - T0 / 1e9) * 10) for t in starts)  # frame index (10 fps from T0)


def test_a_corrupt_jpeg_costs_only_its_frame(tmp_path, capsys):
    log = write_ros2(tmp_path / "log.mcap", {"/cam/a": compressed_stream(24, bad={12})})
    out = tmp_path / "shards"
    assert ingest([str(log), "--out", str(out), "--clip-len", "8", "--workers", "1"]) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["total_clips"] == 2  # (was 0: one batch of 24 frames)
    assert _starts(out) == [0, 13]  # clips from the runs of good frames, 0-11 and 13-23
    topic = m["inputs"][str(log.resolve())]["topics"]["/cam/a"]
    assert topic["bad_frames"] == [12] and topic["clips"] == 2
    reasons = [s["reason"] for s in m["skipped"]]
    assert any(r.startswith("1 undecodable frame(s) dropped (messages 12; message 12: ") for r in reasons)
    assert "undecodable frame(s) dropped (messages 12; " in capsys.readouterr().out  # said, not only in the manifest


def test_clips_are_cut_from_the_runs_of_good_frames(tmp_path):
    """A bad first frame of 19 costs one frame, not a clip: 1-6, 7-12, 13-18 (the fixed grid 0-5, 6-11, 12-17
    would lose the first clip and keep 2)."""
    log = write_ros2(tmp_path / "log.mcap", {"/cam/a": compressed_stream(19, bad={0})})
    out = tmp_path / "shards"
    assert ingest([str(log), "--out", str(out), "--clip-len", "6", "--workers", "1"]) == 0
    assert json.loads((out / "manifest.json").read_text())["total_clips"] == 3
    assert _starts(out) == [1, 7, 13]


def test_a_corrupt_first_frame_does_not_refuse_the_topic(tmp_path):
    log = write_ros2(tmp_path / "log.mcap", {"/cam/a": compressed_stream(24, bad={0})})
    out = tmp_path / "shards"
    ingest([str(log), "--out", str(out), "--clip-len", "8", "--workers", "1"])
    m = json.loads((out / "manifest.json").read_text())
    assert m["total_clips"] == 2, m["skipped"]
