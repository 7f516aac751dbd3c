"""`bootstap ingest`: MCAP + video -> shards + manifest; idempotent reruns; crash leftovers."""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from bootstap.data.media import av_io
from bootstap.data.intake.ingest import main
from bootstap.data.intake.ingest_input import shard_prefix
from bootstap.data.store.shards import ShardClipSource, iter_samples
from bootstap.data.core.types import ClipSampling

from media_files import NS, T0, frame_id_of, mono16_raw, pattern, ros2_rgb_stream, write_mp4, write_ros2

VIDEOS = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "videos"


@pytest.fixture
def inputs(tmp_path):
    d = tmp_path / "in"
    (d / "sub").mkdir(parents=True)
    write_ros2(d / "robot.mcap", {"/cam/a": ros2_rgb_stream(20, dt_ns=NS // 10),
                                  "/cam/depth": [("raw", mono16_raw(), T0, T0)]})
    write_mp4(d / "sub" / "walk.mp4", [pattern(48, 64, i) for i in range(20)], fps=10)
    rng = np.random.default_rng(1)
    (d / "broken.mcap").write_bytes(rng.bytes(4000))
    (d / "sub" / "broken.mp4").write_bytes(rng.bytes(4000))
    (d / "notes.txt").write_text("not a video")  # not picked up from a folder
    return d


def run(d, out, *extra):
    return main([str(d), "--out", str(out), "--clip-len", "8", "--clips-per-shard", "2", *extra])


def test_ingest_manifest_shards_and_rerun(inputs, tmp_path, capsys):
    out = tmp_path / "out"
    assert run(inputs, out, "--workers", "2") == 0
    m = json.loads((out / "manifest.json").read_text())
    mcap, mp4 = str(inputs / "robot.mcap"), str(inputs / "sub" / "walk.mp4")
    assert m["total_clips"] == 4  # 20 frames -> 2 clips of 8, for each input
    assert m["total_duration_s"] == pytest.approx(4 * 8 / 10)
    assert [s["clips"] for s in m["shards"]] == [2, 2]
    assert {s["input"] for s in m["shards"]} == {mcap, mp4}
    assert m["inputs"][mcap]["topics"]["/cam/a"] == {"schema": "sensor_msgs/msg/Image", "encoding": "rgb8", "frames": 20,
                                                    "clips": 2, "duration_s": 1.6, "clock": "stamp", "bad_frames": []}
    assert m["inputs"][mp4]["topics"]["video"]["clips"] == 2
    skipped = {s["item"].replace(f"{inputs}/", ""): s["reason"] for s in m["skipped"]}
    assert skipped["broken.mcap"] == "not an MCAP file (InvalidMagic)"
    assert skipped["sub/broken.mp4"].startswith("not a decodable video")
    assert skipped["robot.mcap:/cam/depth"] == "depth image (encoding 16UC1)"
    assert len(m["skipped"]) == 3

    samples = {s["input"]: list(iter_samples(str(out / s["name"]))) for s in m["shards"]}
    meta = json.loads(samples[mcap][1]["json"])
    assert (meta["source"], meta["topic"], meta["fps"], meta["width"], meta["height"], meta["frames"]) == \
        (mcap, "/cam/a", 10.0, 32, 24, 8)
    assert meta["start"] == pytest.approx(T0 / 1e9 + 0.8)
    frames, _ = av_io.decode_all(samples[mcap][1]["mp4"])
    assert frames.shape == (8, 24, 32, 3)
    assert [frame_id_of(f[..., 2].mean()) for f in frames] == list(range(8, 16))
    vmeta = json.loads(samples[mp4][0]["json"])
    assert (vmeta["width"], vmeta["height"], vmeta["frames"], vmeta["topic"]) == (64, 48, 8, None)

    clips = [next(iter(ShardClipSource(str(out / "*.tar"), sampling=ClipSampling(length=8)))) for _ in range(1)]
    assert clips[0].frames.shape[0] == 8

    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    text = (out / "manifest.json").read_text()
    assert run(inputs, out, "--workers", "2") == 0  # rerun: nothing to do
    assert (out / "manifest.json").read_text() == text
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir() if p.name != "manifest.json"} == \
        {k: v for k, v in before.items() if k != "manifest.json"}

    assert run(inputs, out, "--clip-len", "9") == 2  # other settings refuse to mix into the same folder
    err = capsys.readouterr().err
    assert "(--clip-len 8 there, 9 now)" in err and "max_side" not in err and "--fps" not in err, err


def test_crash_leftovers_never_become_shards(inputs, tmp_path):
    out = tmp_path / "out"
    assert run(inputs / "robot.mcap", out) == 0
    new = write_mp4(inputs / "late.mp4", [pattern(48, 64, i) for i in range(17)], fps=10)
    pre = shard_prefix(str(new))
    (out / f"{pre}-000000.tar").write_bytes(b"partial garbage from a crashed run")  # not in the manifest
    (out / f"{pre}-000001.tar.tmp").write_bytes(b"half a shard")
    (out / "manifest.json.tmp").write_text("{")
    assert main([str(inputs / "robot.mcap"), str(new), "--out", str(out), "--clip-len", "8", "--clips-per-shard", "2"]) == 0
    names = sorted(p.name for p in out.iterdir())
    assert not [n for n in names if n.endswith(".tmp")]
    m = json.loads((out / "manifest.json").read_text())
    assert sorted(s["name"] for s in m["shards"]) == sorted(n for n in names if n.endswith(".tar"))
    late = [s for s in m["shards"] if s["input"] == str(new)]
    assert late == [{"name": f"{pre}-000000.tar", "clips": 2, "input": str(new), "added": 2}]  # 17 frames -> 2 clips of 8; manifest v2
    assert [s["__key__"] for s in iter_samples(str(out / late[0]["name"]))] == ["video_000000", "video_000001"]


def test_fps_resampling_and_explicit_unsupported_file(inputs, tmp_path):
    out = tmp_path / "out5"
    assert main([str(inputs / "robot.mcap"), str(inputs / "notes.txt"), "--out", str(out), "--clip-len", "4",
                 "--fps", "5", "--topics", "/cam/*", "--workers", "1"]) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["total_clips"] == 2  # 1.9 s of 10 fps frames; a 4-frame clip at 5 fps spans 0.6 s, one per 0.8 s
    assert {Path(s["item"]).name: s["reason"] for s in m["skipped"]}["notes.txt"].startswith("not a decodable video")
    sample = next(iter_samples(str(out / m["shards"][0]["name"])))
    meta = json.loads(sample["json"])
    assert meta["fps"] == 5.0 and np.allclose(np.diff(meta["timestamps"]), 0.2)
    frames, _ = av_io.decode_all(sample["mp4"])
    assert [frame_id_of(f[..., 2].mean()) for f in frames] == [0, 2, 4, 6]


@pytest.mark.skipif(not (VIDEOS / "cat.mp4").exists(), reason=f"real footage not present at {VIDEOS}")
def test_real_footage(tmp_path):
    out = tmp_path / "real"
    assert main([str(VIDEOS / "cat.mp4"), "--out", str(out), "--clip-len", "16", "--max-side", "128"]) == 0
    m = json.loads((out / "manifest.json").read_text())
    info = av_io.probe(str(VIDEOS / "cat.mp4"))
    assert m["total_clips"] == info["frames"] // 16
    meta = json.loads(next(iter_samples(str(out / m["shards"][0]["name"])))["json"])
    long_side = max(info["width"], info["height"])
    assert max(meta["width"], meta["height"]) == 128 and long_side > 128
    assert os.path.getsize(out / m["shards"][0]["name"]) > 0
