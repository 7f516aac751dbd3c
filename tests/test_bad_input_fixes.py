"""Issue 16: a bad input costs exactly its bad part, says so in one line, and everything good around it flows.

The damaged mp4s are made here: an H.264 mp4 written with PyAV (moov first, so a cut file still has its
index), then 2000 bytes overwritten in the middle of its mdat, or the file cut at 40 % / 90 %. Which
frames are good is computed independently of the code under test: decode the intact file, decode the
damaged one (skipping packets that raise) and keep the frames that are bit-identical to the intact ones.
"""

from __future__ import annotations

import itertools
import json
import struct
import zlib
from pathlib import Path

import av
import numpy as np
import pytest

from bootstap.data.intake.ingest import main as ingest
from bootstap.data.core.sampling import select_indices
from bootstap.data.core.types import ClipSampling
from bootstap.data.media.video import VideoClipSource
from bootstap.data.media.video_scan import run_starts, scan

N, GOP, H, W = 64, 8, 48, 64


def index_image(i: int) -> np.ndarray:
    """8 vertical bars = the 8 bits of i, with seeded noise so that packets are large enough to damage."""
    img = np.zeros((H, W, 3), np.int32)
    for b in range(8):
        if (i >> b) & 1:
            img[:, b * 8:(b + 1) * 8] = 200
    img += np.random.default_rng(i).integers(0, 40, img.shape)
    return img.clip(0, 255).astype(np.uint8)


def write_mp4(path: Path, n: int = N) -> Path:
    with av.open(str(path), "w", options={"movflags": "faststart"}) as c:
        s = c.add_stream("libx264", rate=10)
        s.width, s.height, s.pix_fmt = W, H, "yuv420p"
        s.options = {"crf": "18", "preset": "ultrafast", "bf": "0", "g": str(GOP)}
        for i in range(n):
            for p in s.encode(av.VideoFrame.from_ndarray(index_image(i), format="rgb24")):
                c.mux(p)
        for p in s.encode(None):
            c.mux(p)
    return path


def overwrite_mdat(src: Path, dst: Path, at: float = 0.5, size: int = 2000, seed: int = 1) -> Path:
    d = bytearray(src.read_bytes())
    m = d.find(b"mdat")
    pos = int(m + (len(d) - m) * at)
    d[pos:pos + size] = np.random.default_rng(seed).integers(0, 256, size, dtype=np.uint8).tobytes()
    dst.write_bytes(bytes(d))
    return dst


def cut(src: Path, dst: Path, fraction: float) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[:int(len(data) * fraction)])
    return dst


def decode_by_pts(path: Path) -> dict[int, np.ndarray]:
    """The reference decode: every frame that comes out, by pts, packets that raise are passed over."""
    out = {}
    with av.open(str(path)) as c:
        for pkt in c.demux(c.streams.video[0]):
            try:
                out.update((f.pts, f.to_ndarray(format="rgb24")) for f in pkt.decode())
            except av.error.FFmpegError:
                pass
    return out


def truth(intact: Path, damaged: Path) -> np.ndarray:
    """bool [N]: frame i of the damaged file is bit-identical to frame i of the intact one."""
    ref = sorted(decode_by_pts(intact).items())
    got = decode_by_pts(damaged)
    return np.array([p in got and np.array_equal(got[p], img) for p, img in ref])


def runs_clip_count(good: np.ndarray, length: int) -> int:
    """Clips of ``length`` that fit, back to back, in each run of good consecutive frames."""
    return sum(len(list(g)) // length for k, g in itertools.groupby(good) if k)


@pytest.fixture(scope="module")
def mp4s(tmp_path_factory):
    d = tmp_path_factory.mktemp("mp4")
    intact = write_mp4(d / "intact.mp4")
    return {"intact": intact, "middle": overwrite_mdat(intact, d / "middle.mp4"),
            "cut40": cut(intact, d / "cut40.mp4", 0.4), "cut90": cut(intact, d / "cut90.mp4", 0.9)}


# ------------------------------------------------------------------------------------- 1. mp4 damage
@pytest.mark.parametrize("name", ["middle", "cut40", "cut90"])
def test_scan_keeps_exactly_the_frames_that_survived(mp4s, name):
    good = truth(mp4s["intact"], mp4s[name])
    sc = scan(mp4s[name])
    assert 0 < sc.decoded < N and sc.claimed == N
    assert sc.decoded == good.sum()
    np.testing.assert_array_equal(np.flatnonzero(sc.good), np.flatnonzero(good))
    note = sc.note()
    if name == "middle":  # frames after the damage decode again from the next keyframe
        assert good[-GOP:].all() and not sc.truncated
        bad = np.flatnonzero(~good)
        assert f"{len(bad)} of {N} frames undecodable, dropped (frames {bad[0]}-{bad[-1]};" in note, note
    else:
        assert sc.truncated and f"truncated: the container claims {N} frames, {good.sum()} decode" in note, note


def test_scan_of_an_intact_file_has_nothing_to_say(mp4s):
    sc = scan(mp4s["intact"])
    assert sc.decoded == N and sc.note() is None and not sc.truncated


def test_run_starts_cut_only_good_runs():
    good = np.ones(30, bool)
    good[[5, 17]] = False
    ts = np.arange(30) / 10
    assert run_starts(ts, good, ClipSampling(length=4)) == [0, 6, 10, 18, 22, 26]
    assert run_starts(ts, good, ClipSampling(length=4, stride=2)) == [6, 18]  # 6..12, 18..24 (0..6 holds 5)
    short = np.array([False, True, True, True, True])  # 4 good frames, no full 8-frame clip
    assert run_starts(ts[:5], short, ClipSampling(length=8)) == []
    assert run_starts(ts[:5], short, ClipSampling(length=8, pad_short=True)) == [1]  # padded, as clip_starts does


def test_ingest_cuts_clips_around_the_damage_and_reports_it(mp4s, tmp_path, capsys):
    good = truth(mp4s["intact"], mp4s["middle"])
    out = tmp_path / "shards"
    assert ingest([str(mp4s["middle"]), "--out", str(out), "--clip-len", "12", "--workers", "1"]) == 0
    m = json.loads((out / "manifest.json").read_text())
    rec = m["inputs"][str(mp4s["middle"].resolve())]
    assert rec["status"] == "done"  # was: skipped as a whole at the first decode error
    assert m["total_clips"] == runs_clip_count(good, 12) == 4
    bad = np.flatnonzero(~good).tolist()
    assert rec["topics"]["video"]["dropped_frames"] == bad and m["dropped_frames"] == len(bad)
    text = capsys.readouterr().out
    assert f"{len(bad)} frames dropped" in text and f"frames {bad[0]}-{bad[-1]}" in text, text


def test_ingest_mentions_a_truncated_video(mp4s, tmp_path, capsys):
    good = truth(mp4s["intact"], mp4s["cut40"])
    out = tmp_path / "shards"
    assert ingest([str(mp4s["cut40"]), "--out", str(out), "--clip-len", "8", "--workers", "1"]) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["total_clips"] == good.sum() // 8
    assert f"claims {N} frames, {good.sum()} decode" in capsys.readouterr().out


def clip_indices(clip) -> list[int]:
    return [round(t * 10) for t in clip.timestamps]


def test_video_source_keeps_the_good_clips_of_a_damaged_stream(mp4s, caplog):
    good = truth(mp4s["intact"], mp4s["middle"])
    ref = sorted(decode_by_pts(mp4s["intact"]).items())
    src = VideoClipSource([mp4s["middle"]], ClipSampling(length=12, random_start=False), seed=0)
    it = iter(src)
    clips = [next(it) for _ in range(8)]  # two epochs and more: the stream is never dropped
    for c in clips:
        idx = clip_indices(c)
        assert good[idx].all()
        for k, i in enumerate(idx):  # the frames are the recorded ones (index_image's bars survive coding)
            assert np.abs(c.frames[k].astype(int) - ref[i][1].astype(int)).mean() < 3
    assert src.epoch >= 1 and str(mp4s["middle"]) not in src._bad
    starts = [clip_indices(c)[0] for c in clips]
    first = [s for s in range(0, N - 11, 12) if good[s:s + 12].all()]  # epoch 0: the plan made before the damage was known
    assert sorted(starts[:len(first)]) == first == [0, 12, 48]
    later = starts[len(first):len(first) + 4]  # epoch 1: clips from the good runs
    assert sorted(later) == run_starts(np.arange(N) / 10, good, ClipSampling(length=12)) == [0, 12, 40, 52]
    (entry,) = src.skips.items  # said once, with the count and where
    bad = np.flatnonzero(~good)
    assert entry["item"] == str(mp4s["middle"])
    assert f"{len(bad)} of {N} frames undecodable, dropped (frames {bad[0]}-{bad[-1]}" in entry["reason"]
    # resume: the same next clips after a restore, damage and all
    state = src.state_dict()
    a = [clip_indices(next(it)) for _ in range(5)]
    src2 = VideoClipSource([mp4s["middle"]], ClipSampling(length=12, random_start=False), seed=0)
    src2.load_state_dict(state)
    it2 = iter(src2)
    assert [clip_indices(next(it2)) for _ in range(5)] == a


def test_video_source_on_a_truncated_file_says_so_and_trains_on_what_is_there(mp4s):
    good = truth(mp4s["intact"], mp4s["cut90"])
    src = VideoClipSource([mp4s["cut90"]], ClipSampling(length=8, random_start=True), seed=0)
    it = iter(src)
    for _ in range(10):
        assert good[clip_indices(next(it))].all()
    (entry,) = src.skips.items
    assert f"claims {N} frames, {good.sum()} decode" in entry["reason"]


# ------------------------------------------------------------------------------ 2. huge image headers
def png_claiming(w: int, h: int) -> bytes:
    """A PNG whose IHDR claims w x h pixels, with a few bytes of image data (CRCs right)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b""))


def jpeg_claiming(w: int, h: int) -> bytes:
    """A real small JPEG whose SOF0 header is patched to claim w x h pixels."""
    from media_files import jpeg, pattern

    d = bytearray(jpeg(pattern(16, 16)))
    sof = d.find(b"\xff\xc0")
    d[sof + 5:sof + 9] = struct.pack(">HH", h, w)
    return bytes(d)


@pytest.mark.parametrize("make", [png_claiming, jpeg_claiming])
def test_a_huge_header_is_refused_before_decoding(make, monkeypatch):
    from bootstap.data.media import image_decode

    monkeypatch.setattr(image_decode.cv2, "imdecode", lambda *a: pytest.fail("decoded a 60000x60000 image"))
    with pytest.raises(image_decode.ImageTooLarge, match="header claims 60000x60000 px, over the cap"):
        image_decode.decode_compressed(make(60000, 60000))
    with pytest.raises(image_decode.ImageTooLarge, match="20000x20000"):  # under OpenCV's own cap: a 1.2 GB allocation
        image_decode.decode_compressed(make(20000, 20000))


def write_frames(folder: Path, n: int, huge: set[int]) -> Path:
    from media_files import png, pattern

    folder.mkdir()
    for i in range(n):
        (folder / f"frame_{i}.png").write_bytes(png_claiming(60000, 60000) if i in huge else png(pattern(24, 32, i)))
    return folder


def test_frame_folder_with_a_huge_image_costs_that_frame(tmp_path):
    folder = write_frames(tmp_path / "cam", 12, huge={5})
    src = VideoClipSource([folder], ClipSampling(length=3, random_start=False), image_fps=10)
    it = iter(src)
    first = sorted(clip_indices(next(it))[0] for _ in range(3))  # epoch 0: 0, 3, 6, 9 planned; 3-5 holds frame 5
    assert first == [0, 6, 9]
    assert sorted(clip_indices(next(it))[0] for _ in range(3)) == [0, 6, 9]  # epoch 1: the good runs
    (entry,) = src.skips.items
    assert entry["item"] == str(folder) and "1 of 12 frames undecodable, dropped (frames 5;" in entry["reason"]
    assert "frame_5.png" in entry["reason"] and "60000x60000" in entry["reason"]


def test_ingest_takes_an_image_folder_and_drops_its_bad_frame(tmp_path, capsys):
    folder = write_frames(tmp_path / "cam", 12, huge={5})
    out = tmp_path / "shards"
    assert ingest([str(folder), "--out", str(out), "--clip-len", "3", "--workers", "1"]) == 0
    m = json.loads((out / "manifest.json").read_text())
    rec = m["inputs"][str(folder.resolve())]
    assert rec["kind"] == "frames" and rec["status"] == "done" and rec["clips"] == m["total_clips"] == 3  # 0-2, 6-8, 9-11
    assert rec["topics"]["video"]["dropped_frames"] == [5] and m["dropped_frames"] == 1
    assert "(0 skipped" not in capsys.readouterr().out


def log_with_a_huge_frame(path, topic, n, at, fmt):
    """An MCAP log of `n` CompressedImage frames (`fmt`: png | jpeg) whose frame `at` claims 60000x60000 px;
    (log, messages)."""
    from media_files import NS, T0, jpeg, pattern, png, write_ros2

    encode = png if fmt == "png" else jpeg
    msgs = []
    for i in range(n):
        data = png_claiming(60000, 60000) if i == at else encode(pattern(24, 32, i))
        t = T0 + i * NS // 10
        msgs.append(("compressed", {"format": fmt, "data": data}, t, t + 1000))
    return write_ros2(path, {topic: msgs}), msgs


def test_mcap_png_with_a_huge_header_is_dropped_with_its_message_named(tmp_path, capsys):
    log, _ = log_with_a_huge_frame(tmp_path / "log.mcap", "/cam/png", 16, 9, "png")
    out = tmp_path / "shards"
    assert ingest([str(log), "--out", str(out), "--clip-len", "4", "--workers", "1"]) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["total_clips"] == 3 and m["dropped_frames"] == 1  # 0-3, 4-7, 10-13: the runs around message 9
    text = capsys.readouterr().out
    assert "1 frames dropped" in text
    assert f"{log}:/cam/png" in text and "message 9" in text and "60000x60000" in text, text


# ---------------------------------------------------------------------------------- 3, 4. inspect
def test_inspect_counts_the_frames_that_decode(mp4s, capsys):
    from bootstap.data.intake.inspect import main as inspect

    good = int(truth(mp4s["intact"], mp4s["cut40"]).sum())
    assert inspect([str(mp4s["cut40"]), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert (d["frames"], d["claimed_frames"], d["decoded"]) == (good, N, True)  # was 64: the header's claim
    assert inspect([str(mp4s["cut40"])]) == 0
    text = capsys.readouterr().out
    assert f"{good} (claims {N})" in text and f"damaged: truncated: the container claims {N} frames, {good} decode" in text
    assert "frames: counted by decoding every one" in text
    assert inspect([str(mp4s["intact"]), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert (d["frames"], d["claimed_frames"], d["decode_note"]) == (N, N, None)


def test_inspect_says_when_it_did_not_decode(mp4s, capsys, monkeypatch):
    from bootstap.data.media import video_scan
    from bootstap.data.intake.inspect import main as inspect

    monkeypatch.setattr(video_scan.decode_summary, "__defaults__", (1000,))  # a 1000-byte limit
    assert inspect([str(mp4s["cut40"])]) == 0
    text = capsys.readouterr().out
    assert "frames as the container claims: not decoded" in text and "64" in text


def write_fox_video(path: Path, packets: list[bytes]) -> Path:
    from foxglove_schemas_protobuf.CompressedVideo_pb2 import CompressedVideo
    from mcap_protobuf.writer import Writer
    from media_files import NS, T0

    with open(path, "wb") as f:
        wr = Writer(f)
        for i, data in enumerate(packets):
            t = T0 + i * NS // 10
            v = CompressedVideo(frame_id="cam", format="h264", data=data)
            v.timestamp.FromNanoseconds(t)
            wr.write_message("/fox/video", v, log_time=t, publish_time=t)
        wr.finish()
    return path


def test_inspect_marks_a_video_topic_without_keyframe_unusable(tmp_path, capsys):
    from bootstap.data.intake.inspect import main as inspect
    from media_files import h264_packets, pattern

    packets = h264_packets([pattern(48, 64, i) for i in range(12)], gop=100)  # one IDR, at message 0
    log = write_fox_video(tmp_path / "p.mcap", packets[1:])  # starts on P-frames, never gets a keyframe
    assert inspect([str(log), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["camera_topics"] == []  # was listed as usable, with 0 frames
    (u,) = d["unusable_topics"]
    assert u["topic"] == "/fox/video" and u["reason"].startswith("unusable: no frame decodes (no keyframe in its 11 messages")
    assert inspect([str(log)]) == 0
    text = capsys.readouterr().out
    assert "no usable camera topics" in text and "skipped /fox/video: unusable: no frame decodes" in text
    ok = write_fox_video(tmp_path / "ok.mcap", packets)
    assert inspect([str(ok), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert [t["topic"] for t in d["camera_topics"]] == ["/fox/video"] and d["camera_topics"][0]["frames"] == 12


# ----------------------------------------------------------------------------------- 6. track, train
@pytest.fixture(scope="module")
def tiny_ckpt(tmp_path_factory):
    import torch

    from model import TAPNext
    from model.checkpoint import export_checkpoint

    torch.manual_seed(0)
    model = TAPNext(image_size=(32, 32), width=32, num_heads=2, lru_width=32, depth=1)
    return export_checkpoint(model, tmp_path_factory.mktemp("ckpt") / "tiny.pt")


def audio_only_mp4(path: Path) -> Path:
    with av.open(str(path), "w") as c:
        s = c.add_stream("aac", rate=16000)
        for i in range(4):
            fr = av.AudioFrame.from_ndarray(np.zeros((1, 1024), np.float32), format="fltp", layout="mono")
            fr.sample_rate, fr.pts = 16000, i * 1024
            for p in s.encode(fr):
                c.mux(p)
        for p in s.encode(None):
            c.mux(p)
    return path


def test_track_errors_name_the_file(tmp_path, tiny_ckpt, capsys):
    from bootstap.cli import main as cli

    (tmp_path / "zero.mp4").write_bytes(b"")
    (tmp_path / "junk.mp4").write_bytes(b"not a video " * 50)
    (tmp_path / "folder").mkdir()
    cases = {audio_only_mp4(tmp_path / "audio.mp4"): "no video stream (streams: audio)",
             tmp_path / "zero.mp4": "empty file (0 bytes)",
             tmp_path / "junk.mp4": "not a decodable video",
             tmp_path / "folder": "is a folder, not a video file, MCAP log or ROS bag"}
    for path, why in cases.items():
        assert cli(["track", str(path), "--checkpoint", str(tiny_ckpt), "--out", str(tmp_path / "o")]) == 2
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert line.startswith(f"bootstap track: error: {path}: {why}"), line


@pytest.mark.parametrize("name", ["cut40", "middle"])
def test_track_a_damaged_video_holds_its_bad_frames(mp4s, name, tmp_path, tiny_ckpt, capsys):
    """Frame t of the file stays frame t: an undecodable frame shows the last good one and its points are not
    visible; frames after the last good one are not made up; the note names the file and the counts."""
    from bootstap.cli import main as cli

    good = truth(mp4s["intact"], mp4s[name])
    n = int(np.flatnonzero(good)[-1]) + 1
    held = np.flatnonzero(~good[:n])
    assert cli(["track", str(mp4s[name]), "0,10,10", "--checkpoint", str(tiny_ckpt), "--out", str(tmp_path)]) == 0
    (note,) = [x for x in capsys.readouterr().out.splitlines() if x.startswith(f"bootstap track: {mp4s[name]}: ")]
    if len(held):
        assert f"{len(held)} undecodable frame" in note and "marked not visible" in note, note
    if n < N:
        assert f"the file ends after frame {n - 1}, {N - n} frames short of the {N} the container claims" in note
    assert len(held) or n < N  # each damage kind shows up in one of the two
    meta = json.loads((tmp_path / "tracks.json").read_text())
    assert meta["frames"] == n and meta["held_frames"] == held.tolist()  # (was: an FFmpeg error, and no tracks)
    npz = np.load(tmp_path / "tracks.npz")
    assert npz["held"].tolist() == (~good[:n]).tolist() and not npz["visible"][:, held].any()


def test_an_empty_folder_among_the_inputs_is_a_warning_once(tmp_path, caplog):
    from bootstap.data.core.inputs import InputError
    from bootstap.data.sources import build_clip_source, forget_warnings

    video = write_mp4(tmp_path / "v.mp4", 16)
    (tmp_path / "empty").mkdir()
    caplog.set_level("WARNING")
    for _ in range(2):  # built twice (e.g. training and held-out): said once
        src = build_clip_source([str(video), str(tmp_path / "empty")], ClipSampling(length=8), seed=0)
        assert next(iter(src)).frames.shape == (8, H, W, 3)
    lines = [r.getMessage() for r in caplog.records if "empty" in r.getMessage()]
    said = (f"skipped {tmp_path / 'empty'}: is a folder with no video, image, tar, MCAP or bag file in it (data.real); "
            "reading the other inputs")
    assert lines == [said]
    forget_warnings()  # a new run (cli.app.run_app) says it again
    build_clip_source([str(video), str(tmp_path / "empty")], ClipSampling(length=8), seed=0)
    assert [r.getMessage() for r in caplog.records if "empty" in r.getMessage()] == [said, said]
    with pytest.raises(InputError, match="is a folder with no video"):  # nothing else: still an error
        build_clip_source([str(tmp_path / "empty")], ClipSampling(length=8))
    with pytest.raises(InputError, match="does not exist"):  # a typo is never only a warning
        build_clip_source([str(video), str(tmp_path / "typo")], ClipSampling(length=8))


def test_eval_unlabeled_reports_the_dropped_frames(mp4s, tmp_path, tiny_ckpt, capsys):
    from bootstap.cli import main as cli

    good = truth(mp4s["intact"], mp4s["middle"])
    bad = np.flatnonzero(~good)
    run = tmp_path / "run"
    assert cli(["eval-unlabeled", f"data.real=[{mp4s['middle']}]", "data.clip_len=12", "data.max_clips=null",
                "eval.num_queries=8", f"model.checkpoint={tiny_ckpt}", f"hydra.run.dir={run}", "device=cpu"]) == 0
    m = json.loads((run / "metrics.json").read_text())
    # one pass over the plan made before the damage was known: clips 0, 12 and 48; 24 and 36 hold bad frames
    assert m["num_clips"] == sum(good[s:s + 12].all() for s in range(0, N - 11, 12)) == 3
    (entry,) = m["skipped"]
    assert f"{len(bad)} of {N} frames undecodable, dropped (frames {bad[0]}-{bad[-1]}" in entry["reason"]
    assert f"skipped {mp4s['middle']}: damaged: {len(bad)} of {N} frames" in capsys.readouterr().out


# ------------------------------------------------------------------------- sweep: one line, exit 2
def test_argparse_commands_explain_bad_input_in_one_line(tmp_path, capsys):
    from bootstap.cli import main as cli

    (tmp_path / "zero.mp4").write_bytes(b"")
    (tmp_path / "afile").write_text("x")
    video = write_mp4(tmp_path / "v.mp4", 16)
    import tarfile

    with tarfile.open(tmp_path / "s.tar", "w") as tf:
        tf.add(video, arcname="clip_000000.mp4")
    cases = [
        (["inspect", str(tmp_path)], f"bootstap inspect: error: {tmp_path}: is a folder (inspect takes one file)"),
        (["inspect", str(tmp_path / "zero.mp4")], f"bootstap inspect: error: {tmp_path / 'zero.mp4'}: empty file (0 bytes)"),
        (["inspect", str(tmp_path / "s.tar")], f"bootstap inspect: error: {tmp_path / 's.tar'}: a tar shard (inspect reads "
                                               "MCAP logs, bags and videos; the shard's clips are listed in its ingest manifest)"),
        (["track", str(video), "--out", str(tmp_path / "afile")], f"bootstap track: error: --out {tmp_path / 'afile'} is a file, not a folder"),
        (["track", str(video), "--max-frames", "0"], "bootstap track: error: --max-frames must be >= 1, got 0"),
        (["track", str(video), "--grid", "0"], "bootstap track: error: --grid must be >= 1, got 0"),
        (["ingest", str(video), "--out", str(tmp_path / "afile")],
         f"bootstap ingest: error: --out {tmp_path / 'afile'}: cannot create the folder (File exists)"),
        (["ingest", str(video), "--out", str(tmp_path / "o"), "--clips-per-shard", "0"],
         "bootstap ingest: error: --clips-per-shard must be >= 1, got 0"),
    ]
    for argv, line in cases:
        assert cli(argv) == 2, argv
        assert capsys.readouterr().err.strip().splitlines() == [line]


def test_ingest_names_an_empty_file(tmp_path, capsys):
    (tmp_path / "zero.mp4").write_bytes(b"")
    assert ingest([str(tmp_path / "zero.mp4"), "--out", str(tmp_path / "o"), "--workers", "1"]) == 1
    assert f"skipped {tmp_path / 'zero.mp4'}: empty file (0 bytes)" in capsys.readouterr().out


def test_a_video_topic_without_keyframe_says_so_everywhere(tmp_path, capsys):
    """Not 'too short ... lower data.clip_len': the topic has 11 messages and no frame decodes."""
    from bootstap.cli import main as cli
    from bootstap.data.sources import build_clip_source
    from bootstap.data.core.types import NoUsableData
    from media_files import h264_packets, pattern

    log = write_fox_video(tmp_path / "p.mcap", h264_packets([pattern(48, 64, i) for i in range(12)], gop=100)[1:])
    why = "no frame decodes (no keyframe in its 11 messages"
    with pytest.raises(NoUsableData, match=why.replace("(", r"\(")):
        next(iter(build_clip_source([str(log)], ClipSampling(length=4))))
    assert cli(["track", str(log), "--out", str(tmp_path / "t")]) == 2
    assert f"bootstap track: error: {log}: topic /fox/video has no readable frames ({why}" in capsys.readouterr().err
    assert ingest([str(log), "--out", str(tmp_path / "o"), "--clip-len", "4", "--workers", "1"]) == 0
    assert f"skipped {log}:/fox/video: {why}" in capsys.readouterr().out


def test_readers_sharing_a_damaged_stream_keep_one_plan(mp4s):
    """Two readers split one stream's clips; each finds only the damage in its own clips, so neither may
    re-plan from what it found: together they read each good clip of an epoch exactly once."""
    good = truth(mp4s["intact"], mp4s["middle"])
    expect = [s for s in range(0, N - 11, 12) if good[s:s + 12].all()]
    srcs = [VideoClipSource([mp4s["middle"]], ClipSampling(length=12, random_start=False), seed=0, rank=r, world_size=2)
            for r in range(2)]
    epochs: dict[int, list[int]] = {}
    for src in srcs:
        it = iter(src)
        while True:
            clip = next(it)  # src.epoch is now the epoch whose plan gave the clip
            if src.epoch == 3:
                break
            epochs.setdefault(src.epoch, []).append(clip_indices(clip)[0])
    for e in (0, 1, 2):
        assert sorted(epochs[e]) == expect, (e, epochs)


def test_inspect_limit_is_the_one_in_video_scan():
    from bootstap.data.intake.inspect import INSPECT_DECODE_MB
    from bootstap.data.media.video_scan import INSPECT_DECODE_BYTES

    assert INSPECT_DECODE_BYTES == INSPECT_DECODE_MB << 20


def test_a_bad_first_image_does_not_refuse_the_folder(tmp_path):
    folder = write_frames(tmp_path / "cam", 9, huge={0})
    src = VideoClipSource([folder], ClipSampling(length=4, random_start=False), image_fps=10)
    it = iter(src)  # (was: the whole folder refused at its probe)
    starts = [clip_indices(next(it))[0] for _ in range(3)]
    assert starts[0] == 4 and sorted(starts[1:]) == [1, 5]  # epoch 0: 0-3 fails, 4-7; epoch 1: the good run 1-8
    bad = write_frames(tmp_path / "bad", 9, huge=set(range(9)))
    with pytest.raises(ValueError, match="none of the first 8 images decodes .unreadable image frame_0.png: png header claims"):
        next(iter(VideoClipSource([bad], ClipSampling(length=4))))


def test_ingest_says_a_truncated_mcap_is_damaged(tmp_path, capsys):
    """The manifest recorded the damage while the summary said '(0 skipped)'; then it counted the log as
    skipped although its clips were used (issue 24): it is 'read up to the damage', and the manifest says so."""
    from media_files import ros2_rgb_stream, truncate, write_ros2

    cut_log = truncate(write_ros2(tmp_path / "g.mcap", {"/cam": ros2_rgb_stream(40)}, chunk_size=8000),
                       tmp_path / "cut.mcap", 0.5)
    assert ingest([str(cut_log), "--out", str(tmp_path / "o"), "--clip-len", "4", "--workers", "1"]) == 0
    m = json.loads((tmp_path / "o" / "manifest.json").read_text())
    frames = m["inputs"][str(cut_log.resolve())]["topics"]["/cam"]["frames"]
    assert 0 < frames < 40 and m["total_clips"] == frames // 4
    text = capsys.readouterr().out
    assert "(0 skipped, 0 frames dropped, 1 read up to the damage)" in text
    assert f"read up to the damage {cut_log}: damaged recording (stopped at damaged data" in text
    assert f"frames before it: /cam {frames}" in text and f"skipped {cut_log}" not in text
    assert m["skipped"] == [] and [s["item"] for s in m["salvaged"]] == [str(cut_log)]


@pytest.mark.parametrize("sampling", [ClipSampling(length=4), ClipSampling(length=3, stride=2),
                                      ClipSampling(length=5, fps=4.0)], ids=["plain", "stride", "fps"])
def test_the_online_cutter_of_ingest_cuts_what_run_starts_plans(sampling):
    """ingest cuts clips while it decodes (RunCutter); the video source plans them from a scan (run_starts)."""
    from bootstap.data.media.video_scan import RunCutter

    rng = np.random.default_rng(0)
    for trial in range(40):
        n = int(rng.integers(5, 60))
        good = rng.random(n) > 0.15
        ts = np.cumsum(rng.uniform(0.08, 0.12, n))  # ~10 fps, uneven
        got = []
        cutter = RunCutter(ts, sampling, lambda sel, frames: got.append((sel.start, sorted(frames))))
        for j in np.flatnonzero(good):
            cutter.feed(int(j), np.zeros((2, 2, 3), np.uint8) + j)
        assert [s for s, _ in got] == run_starts(ts, good, sampling), trial
        for s, have in got:  # every frame a clip needs was handed over, and only good ones
            need = select_indices(ts, sampling, start_index=s).indices
            assert set(need.tolist()) <= set(have) and good[have].all()


def test_a_corrupt_video_packet_in_an_mcap_costs_its_gop_tail(tmp_path, capsys):
    """One damaged CompressedVideo packet: FFmpeg flags that frame only; the frames after it in its GOP
    come out unflagged but wrong. They are dropped up to the next keyframe, and counted."""
    from bootstap.data.robot.mcap_reader import McapFile, build_indexes, read_frames
    from media_files import h264_packets

    packets = h264_packets([index_image(i) for i in range(30)], gop=10)
    damaged = list(packets)
    b = bytearray(damaged[13])
    b[len(b) // 3:] = np.random.default_rng(0).bytes(len(b) - len(b) // 3)
    damaged[13] = bytes(b)
    got = {}
    for name, pk in (("ok", packets), ("bad", damaged)):
        log = write_fox_video(tmp_path / f"{name}.mcap", pk)
        with McapFile(log) as mf:
            idx = build_indexes(mf, ["/fox/video"])["/fox/video"]
            errors = {}
            got[name] = read_frames(mf, idx, range(30), on_error=lambda o, e: errors.setdefault(o, str(e)))
    same = {o for o in got["bad"] if np.array_equal(got["bad"][o], got["ok"][o])}
    assert set(got["bad"]) == same  # everything kept is what was recorded (was: frames 13-19 differed)
    assert sorted(errors) == sorted(set(range(30)) - same) == list(range(13, 20))  # the rest of the GOP of frame 13
    out = tmp_path / "shards"
    assert ingest([str(log), "--out", str(out), "--clip-len", "5", "--workers", "1"]) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["dropped_frames"] == 7 and m["total_clips"] == 4  # 0-4, 5-9, 20-24, 25-29 (10-14 and 15-19 hold bad frames)
    assert "7 frames dropped" in capsys.readouterr().out


def test_track_an_mcap_topic_holds_its_bad_frame(tmp_path, tiny_ckpt, capsys):
    from bootstap.cli import main as cli

    log, msgs = log_with_a_huge_frame(tmp_path / "log.mcap", "/cam", 12, 7, "jpeg")
    assert cli(["track", str(log), "0,10,10", "--checkpoint", str(tiny_ckpt), "--out", str(tmp_path / "t")]) == 0
    out = capsys.readouterr().out
    assert (f"bootstap track: {log}: topic /cam: 1 undecodable frame (frame 7: message 7: png header claims "
            "60000x60000") in out
    meta = json.loads((tmp_path / "t" / "tracks.json").read_text())
    assert meta["frames"] == 12 and meta["held_frames"] == [7]  # (was: no tracks at all, then 7 frames)
    npz = np.load(tmp_path / "t" / "tracks.npz")
    assert not npz["visible"][:, 7].any() and npz["log_time_ns"].tolist() == [m[3] for m in msgs]
