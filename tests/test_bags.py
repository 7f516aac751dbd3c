"""ROS 1 `.bag` and ROS 2 bags (sqlite3 and mcap storage), read with rosbags like MCAP logs:
decoded frames and timestamps, topic selection, inspect, ingest, the training source, track --topic,
and damaged bags. Every bag is written here with rosbags' own writers (`bag_files.py`)."""

import itertools
import json
import shutil
import sqlite3

import cv2
import numpy as np
import pytest
import torch
from bag_files import strings, write_bag
from media_files import NS, T0, frame_id_of, h264_packets, jpeg, mono16_raw, pattern, png, raw_fields, write_ros1, write_ros2

from bootstap.cli import main as cli
from bootstap.data.media import av_io
from bootstap.data.core.inputs import Input, classify
from bootstap.data.intake.inspect import main as inspect_main
from bootstap.data.robot.mcap_reader import discover
from bootstap.data.robot.mcap_topic import McapTopic
from bootstap.data.robot.recording import open_recording
from bootstap.data.store.shards import iter_samples
from bootstap.data.sources import build_clip_source
from bootstap.data.core.types import ClipSampling, NoUsableData
from model import TAPNext
from model.checkpoint import export_checkpoint
from model.tracker import Tracker

H, W, N, DT = 24, 32, 8, NS // 10
LAG = {"/cam/rgb": 1000, "/cam/bgr": 2000, "/cam/mono": 3000, "/cam/jpeg": 4000, "/cam/png": 5000}
BAGS = {"ros1": ("run.bag", dict(ros=1)), "sqlite3": ("run", dict(ros=2, storage="sqlite3")),
        "mcap": ("run", dict(ros=2, storage="mcap"))}

pytestmark = pytest.mark.usefixtures("one_thread")


def moving(i: int) -> np.ndarray:
    """Frame i: the media_files pattern (B codes i) shifted right by 2 i px."""
    return np.roll(pattern(H, W, i), 2 * i, axis=1)


def stamp(i: int) -> int:
    return T0 + i * DT


def expected(topic: str, i: int) -> np.ndarray:
    f = moving(i)
    return np.repeat(f[..., :1], 3, axis=2) if topic == "/cam/mono" else f


def camera_table(n: int = N, corrupt: int | None = None) -> dict:
    """rgb8, bgr8, mono8, JPEG and PNG topics of the moving pattern; frame `corrupt` of /cam/jpeg is garbage."""
    fields = {"/cam/rgb": lambda i: ("raw", raw_fields(moving(i), "rgb8")),
              "/cam/bgr": lambda i: ("raw", raw_fields(moving(i)[..., ::-1], "bgr8")),
              "/cam/mono": lambda i: ("raw", raw_fields(moving(i)[..., 0], "mono8")),
              "/cam/jpeg": lambda i: ("compressed", {"format": "rgb8; jpeg compressed bgr8",
                                                     "data": b"\xff\xd8 broken" if i == corrupt else jpeg(moving(i))}),
              "/cam/png": lambda i: ("compressed", {"format": "png", "data": png(moving(i))})}
    return {t: [(*f(i), stamp(i), stamp(i) + LAG[t]) for i in range(n)] for t, f in fields.items()}


def inspect_json(path, capsys) -> dict:
    assert inspect_main([str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def tiny():
    torch.manual_seed(4)
    return TAPNext(image_size=(32, 32), width=32, num_heads=2, lru_width=32, depth=2).eval()


# ------------------------------------------------------------------------------------------ reading
@pytest.mark.parametrize("which", list(BAGS))
def test_frames_and_timestamps_are_what_was_written(tmp_path, which):
    name, kw = BAGS[which]
    bag = write_bag(tmp_path / name, camera_table(), **kw)
    for topic in LAG:
        with McapTopic(bag, topic) as cam:
            video, times = cam.read()
            clock, ts = cam.index.clock, cam.index.timestamps
        want = np.stack([expected(topic, i) for i in range(N)])
        assert video.shape == (N, H, W, 3), topic
        if topic == "/cam/jpeg":  # exactly OpenCV's decode of the bytes written, close to the source
            decoded = [cv2.cvtColor(cv2.imdecode(np.frombuffer(jpeg(moving(i)), np.uint8), 1), cv2.COLOR_BGR2RGB)
                       for i in range(N)]
            assert np.array_equal(video, np.stack(decoded)) and np.abs(video.astype(int) - want).mean() < 4.0
        else:
            assert np.array_equal(video, want), topic
        assert times["stamp_ns"].tolist() == [stamp(i) for i in range(N)]
        assert times["log_time_ns"].tolist() == [stamp(i) + LAG[topic] for i in range(N)]
        assert np.array_equal(times["publish_time_ns"], times["log_time_ns"])  # bags keep one time per message
        assert clock == "stamp" and np.allclose(ts, [stamp(i) / 1e9 for i in range(N)], rtol=0, atol=1e-6)
    with open_recording(bag) as rec:  # names and globs select topics, as for MCAP
        assert sorted(s.topic for s in discover(rec, ["/cam/png", "/cam/*gb"])[0]) == ["/cam/png", "/cam/rgb"]
        assert len(discover(rec, ["/cam/*"])[0]) == 5 and discover(rec, ["/nothing*"])[0] == []
        schema = {s.topic: s.schema for s in discover(rec)[0]}["/cam/rgb"]
    assert schema == ("sensor_msgs/Image" if which == "ros1" else "sensor_msgs/msg/Image")


@pytest.mark.parametrize(("ros", "compression"), [(1, "bz2"), (1, "lz4"), (2, "message"), (2, "file")])
def test_compressed_bags(tmp_path, ros, compression):
    bag = write_bag(tmp_path / ("c.bag" if ros == 1 else "c"), camera_table(4), ros=ros, compression=compression)
    for topic in ("/cam/bgr", "/cam/png"):
        with McapTopic(bag, topic) as cam:
            assert np.array_equal(cam.read()[0], np.stack([moving(i) for i in range(4)]))


def test_h264_video_topic_in_a_ros2_bag(tmp_path):
    src = [moving(i) for i in range(12)]
    rows = [("video", {"format": "h264", "data": p}, stamp(i), stamp(i) + 100) for i, p in enumerate(h264_packets(src, gop=5))]
    bag = write_bag(tmp_path / "vid", {"/cam/h264": rows}, ros=2)
    with McapTopic(bag, None) as cam:  # the only camera topic
        video, times = cam.read()
    assert cam.topic == "/cam/h264" and video.shape == (12, H, W, 3)
    assert np.abs(video.astype(int) - np.stack(src)).mean() < 6.0
    assert [frame_id_of(f[..., 2].mean()) for f in video] == list(range(12))
    assert times["stamp_ns"].tolist() == [stamp(i) for i in range(12)]


def test_inputs_bag_kind_and_bag_folders_are_one_input(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    write_bag(logs / "a.bag", camera_table(2), ros=1)
    write_bag(logs / "b", camera_table(2), ros=2)
    write_bag(logs / "c", camera_table(2), ros=2, storage="mcap")
    write_ros2(logs / "d.mcap", {"/cam/rgb": camera_table(2)["/cam/rgb"]})
    shutil.copy(logs / "b" / "b.db3", logs / "loose.db3")
    got = classify([str(logs)])
    assert sorted(got) == sorted([Input("bag", str(logs / "a.bag")), Input("bag", str(logs / "b")),
                                  Input("bag", str(logs / "c")), Input("mcap", str(logs / "d.mcap")),
                                  Input("bag", str(logs / "loose.db3"))])
    assert classify([str(logs / "b")]) == [Input("bag", str(logs / "b"))]
    assert sorted(classify([f"{logs}/**"])) == sorted(got)  # a recursive glob lists the bag folders' files too
    assert classify([str(logs / "c" / "c.mcap")]) == [Input("mcap", str(logs / "c" / "c.mcap"))]  # a plain .mcap stays mcap
    with McapTopic(logs / "loose.db3", "/cam/png") as cam:  # a bare .db3 reads without its metadata.yaml
        assert np.array_equal(cam.read()[0][1], moving(1))


def test_a_ros2_bag_without_message_definitions_uses_the_builtin_types(tmp_path):
    """rosbag2 before Iron stored no message definitions; the ROS 2 Humble types decode such bags."""
    bag = write_bag(tmp_path / "humble", {"/cam/rgb": camera_table(3)["/cam/rgb"]}, ros=2)
    with sqlite3.connect(bag / "humble.db3") as con:
        con.execute("DELETE FROM message_definitions")
    with McapTopic(bag, "/cam/rgb") as cam:
        assert np.array_equal(cam.read()[0], np.stack([moving(i) for i in range(3)]))


# ------------------------------------------------------------------------------------------ inspect
@pytest.mark.parametrize("which", list(BAGS))
def test_inspect_gives_what_mcap_gives_for_the_same_content(tmp_path, capsys, which):
    name, kw = BAGS[which]
    if which == "ros1":  # the content of media_files.write_ros1, as a bag
        table = lambda: {  # noqa: E731
            "/cam/image_raw": [("raw", raw_fields(pattern(H, W, i)[..., ::-1], "bgr8"), T0 + i * DT, T0 + i * DT + 1000)
                               for i in range(N)],
            "/cam/compressed": [("compressed", {"format": "bgr8; jpeg compressed bgr8", "data": jpeg(pattern(H, W, i))},
                                 T0 + i * DT, T0 + i * DT + 2000) for i in range(N)]}
        ref = write_ros1(tmp_path / "ref.mcap", N)
    else:
        table = lambda: {**camera_table(), "/cam/depth": [("raw", mono16_raw(), T0, T0)]}  # noqa: E731
        ref = write_ros2(tmp_path / "ref.mcap", table())
    bag = write_bag(tmp_path / name, table(), **kw)
    jb, jm = inspect_json(bag, capsys), inspect_json(ref, capsys)
    assert jb["camera_topics"] == jm["camera_topics"] and len(jb["camera_topics"]) == (2 if which == "ros1" else 5)
    assert jb["unusable_topics"] == jm["unusable_topics"]
    assert jb["other_topics"] == jm["other_topics"] == 0 and jb["damage"] is None and jb["read_mode"] == "indexed"
    n_msgs = sum(len(v) for v in table().values())
    assert jb["type"] == "bag" and jb["header"]["format"] == ("ROS 1 bag" if which == "ros1" else "ROS 2 bag")
    assert jb["header"]["storage"] == ("rosbag1" if which == "ros1" else which) and jb["header"]["messages"] == n_msgs
    row = next(r for r in jb["camera_topics"] if r["topic"].endswith(("/compressed", "/jpeg")))
    assert (row["frames"], row["messages"], row["width"], row["height"], row["fps"]) == (N, N, W, H, 10.0)
    assert inspect_main([str(bag)]) == 0
    text_bag = capsys.readouterr().out.splitlines()
    assert inspect_main([str(ref)]) == 0
    text_ref = capsys.readouterr().out.splitlines()
    assert text_bag[1:] == text_ref[1:]  # the same table, the same skipped lines
    kind = "ROS 1 bag (rosbag1" if which == "ros1" else f"ROS 2 bag ({which}"
    assert text_bag[0] == f"{bag}: {kind} storage, {n_msgs} messages), read indexed"


# ------------------------------------------------------------------------------ ingest and training
def _two_bags(tmp_path):
    logs = tmp_path / "logs"
    logs.mkdir()
    a = write_bag(logs / "a.bag", {**camera_table(), "/chatter": strings(N, T0)}, ros=1)
    b = write_bag(logs / "b", {**camera_table(), "/chatter": strings(N, T0)}, ros=2)
    return logs, a, b


def test_ingest_bags_to_shards(tmp_path, capsys):
    from bootstap.data.intake.ingest import main as ingest

    logs, a, b = _two_bags(tmp_path)
    out = tmp_path / "shards"
    assert ingest([str(logs), "--out", str(out), "--clip-len", "4", "--topics", "/cam/rgb", "/cam/j*", "--workers", "1"]) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert sorted(m["inputs"]) == sorted([str(a.resolve()), str(b.resolve())])  # the bag folder is one input
    assert m["total_clips"] == 2 * 2 * (N // 4) and m["skipped"] == []
    for key in m["inputs"]:
        r = m["inputs"][key]
        assert r["kind"] == "bag" and r["status"] == "done" and sorted(r["topics"]) == ["/cam/jpeg", "/cam/rgb"]
        assert r["topics"]["/cam/rgb"]["clips"] == 2 and r["topics"]["/cam/rgb"]["clock"] == "stamp"
    samples = [s for sh in m["shards"] for s in iter_samples(str(out / sh["name"]))]
    metas = [json.loads(s["json"]) for s in samples]
    second = next(k for k, x in enumerate(metas) if x["topic"] == "/cam/rgb" and x["source"] == str(b) and x["start"] > T0 / 1e9)
    frames, _ = av_io.decode_all(samples[second]["mp4"])
    assert frames.shape == (4, H, W, 3) and [frame_id_of(f[..., 2].mean()) for f in frames] == [4, 5, 6, 7]
    assert metas[second]["timestamps"] == pytest.approx([stamp(i) / 1e9 for i in range(4, 8)])


def test_training_source_reads_bags_and_resumes_exactly(tmp_path):
    logs, a, b = _two_bags(tmp_path)
    s = ClipSampling(length=4)
    src = build_clip_source([str(logs)], s, topics=["/cam/rgb", "/cam/p*"], seed=3)
    it = iter(src)
    first = [next(it) for _ in range(5)]
    state = src.state_dict()
    rest = [next(it) for _ in range(7)]  # past the end of epoch 0 (4 streams x 1-2 clips)
    names = {f"{p}:{t}" for p in (a, b) for t in ("/cam/rgb", "/cam/png")}
    for c in first + rest:  # each clip is 4 consecutive frames of one topic of one bag, exactly
        assert c.source in names
        idx = np.round((c.timestamps - T0 / 1e9) / 0.1).astype(int)
        assert np.array_equal(np.diff(idx), [1, 1, 1]) and np.array_equal(c.frames, np.stack([moving(i) for i in idx]))
    assert {c.source for c in first + rest} == names
    again = build_clip_source([str(logs)], s, topics=["/cam/rgb", "/cam/p*"], seed=3)
    again.load_state_dict(state)
    got = list(itertools.islice(iter(again), 7))
    assert [(c.source, c.start) for c in got] == [(c.source, c.start) for c in rest]
    assert all(np.array_equal(x.frames, y.frames) for x, y in zip(got, rest))


def test_train_draws_real_clips_from_a_ros2_bag_folder(tmp_path):
    bag = write_bag(tmp_path / "run", camera_table(), ros=2)
    run = tmp_path / "train"
    assert cli(["train", f"data.real=['{bag}']", "data.topics=[/cam/p*]", "data.clip_len=4",
                "data.syn_clip_len=4", "trainer.steps=2", "optim.warmup_steps=0", "data.batch_size=2", "data.num_queries=8",
                "model.random_init=true", "model.width=32", "model.depth=1", "model.num_heads=2", "model.lru_width=32",
                "model.image_size=[32,32]", "eval=none", "logging.tensorboard=false", f"hydra.run.dir={run}",
                "trainer.checkpoint_every=2"]) == 0
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if "loss" in r][-1] == 2
    assert all("real/loss" in r for r in rows if "loss" in r)  # the real stream was drawn


def test_eval_unlabeled_on_a_bag(tmp_path):
    bag = write_bag(tmp_path / "run.bag", camera_table(), ros=1)
    ckpt = export_checkpoint(tiny(), tmp_path / "m.pt")
    rc = cli(["eval-unlabeled", f"data.real=[{bag}]", "data.topics=[/cam/rgb]", "data.clip_len=4", "data.max_clips=2",
              "eval.num_queries=8", f"model.checkpoint={ckpt}", f"hydra.run.dir={tmp_path / 'ev'}", "device=cpu"])
    assert rc == 0
    m = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert m["num_clips"] == 2 and all(c["source"] == f"{bag}:/cam/rgb" for c in m["per_clip"])


# ------------------------------------------------------------------------------------------ track
@pytest.mark.parametrize("which", ["ros1", "sqlite3"])
def test_track_a_bag_topic(tmp_path, monkeypatch, which):
    name, kw = BAGS[which]
    bag = write_bag(tmp_path / name, camera_table(6), **kw)
    ckpt = export_checkpoint(tiny(), tmp_path / "m.pt")
    monkeypatch.chdir(tmp_path)
    assert cli(["track", str(bag), "0,10,10", "2,20,12", "--checkpoint", str(ckpt), "--topic", "/cam/png"]) == 0
    out = tmp_path / "outputs/track" / f"{bag.stem}-cam_png"
    data = np.load(out / "tracks.npz")
    want = Tracker(tiny()).track(np.stack([moving(i) for i in range(6)]), np.array([[0, 10, 10], [2, 20, 12]], np.float32))
    assert np.allclose(data["tracks"], want.tracks, atol=1e-4)
    assert data["log_time_ns"].tolist() == [stamp(i) + LAG["/cam/png"] for i in range(6)]
    assert data["stamp_ns"].tolist() == [stamp(i) for i in range(6)]
    meta = json.loads((out / "tracks.json").read_text())
    assert meta["log"] == str(bag) and meta["topic"] == "/cam/png" and meta["frame_order_clock"] == "stamp"


# ------------------------------------------------------------------------------------- bad input
def _bad_bags(tmp_path):
    good = write_bag(tmp_path / "good.bag", camera_table(), ros=1)
    zero = tmp_path / "zero.bag"
    zero.write_bytes(b"")
    cut = tmp_path / "cut.bag"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size * 6 // 10])
    cut2 = write_bag(tmp_path / "cut2", camera_table(), ros=2)
    db3 = cut2 / "cut2.db3"
    db3.write_bytes(db3.read_bytes()[:3000])
    chatter = write_bag(tmp_path / "chatter.bag", {"/chatter": strings(N, T0)}, ros=1)
    frame = write_bag(tmp_path / "frame.bag", {"/cam/jpeg": camera_table(corrupt=3)["/cam/jpeg"]}, ros=1)
    return zero, cut, cut2, chatter, frame


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    return err.strip()


def test_damaged_bags_give_one_line_and_training_skips_them(tmp_path, capsys):
    zero, cut, cut2, chatter, frame = _bad_bags(tmp_path)
    for p, why in ((zero, "not a readable ROS 1 bag: File"), (cut, "not a readable ROS 1 bag: "),
                   (cut2, "not a readable ROS 2 bag (sqlite3): ")):
        assert inspect_main([str(p)]) == 2
        assert _one_line(capsys).startswith(f"bootstap inspect: error: {p}: cannot read ({why}")
        assert cli(["track", str(p), "0,5,5"]) == 2
        assert _one_line(capsys).startswith(f"bootstap track: error: {p}: {why}")
    assert inspect_main([str(chatter)]) == 0  # a bag without images: listed, with nothing to use
    out = capsys.readouterr().out
    assert "no usable camera topics" in out and "1 other (non-camera) topics" in out
    assert cli(["track", str(chatter), "0,5,5", "--topic", "/chatter"]) == 2
    assert _one_line(capsys) == f"bootstap track: error: {chatter}: topic /chatter holds std_msgs/String messages, not images (camera topics: none)"
    # a corrupt frame costs that frame (issue 16): held, with a note naming the file, topic and message
    assert cli(["track", str(frame), "0,5,5", "--topic", "/cam/jpeg", "--out", str(tmp_path / "t")]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if "undecodable" in x)
    assert line.startswith(f"bootstap track: {frame}: topic /cam/jpeg: 1 undecodable frame (frame 3: message 3: "), line
    assert json.loads((tmp_path / "t" / "tracks.json").read_text())["held_frames"] == [3]

    s = ClipSampling(length=4, random_start=False)
    src = build_clip_source([str(p) for p in (zero, cut, cut2, chatter, frame)], s)
    it = iter(src)
    clips = [next(it) for _ in range(3)]  # 2 clips per epoch, the one holding message 3 never comes
    assert all(c.source == f"{frame}:/cam/jpeg" and c.start == pytest.approx(stamp(4) / 1e9) for c in clips)
    items = {i["item"]: i["reason"] for i in src.skips.items}
    assert items[str(zero)].startswith("not a readable ROS 1 bag") and items[str(cut2)].startswith("not a readable ROS 2 bag")
    assert items[str(chatter)] == "no camera topic (1 other topic)"
    bad = [k for k in items if k.startswith(f"{frame}:/cam/jpeg@")]
    assert bad and "message 3" in items[bad[0]]
    with pytest.raises(NoUsableData, match="no usable camera stream in .*zero.bag.*chatter.bag"):
        next(iter(build_clip_source([str(zero), str(chatter)], s)))


def test_damage_inside_a_ros1_bag_keeps_what_came_before_it(tmp_path, capsys):
    bag = write_bag(tmp_path / "mid.bag", camera_table(20), ros=1)
    data = bytearray(bag.read_bytes())
    for k in range(len(data) // 3, len(data) // 3 + 2000, 7):  # scribble over records a third of the way in
        data[k] ^= 0xFF
    bag.write_bytes(bytes(data))
    assert inspect_main([str(bag)]) == 0
    out = capsys.readouterr().out
    assert "damaged: stopped at damaged data" in out and "/cam/rgb" in out
    src = build_clip_source([str(bag)], ClipSampling(length=4, random_start=False), topics=["/cam/rgb", "/cam/png"])
    clips = list(itertools.islice(iter(src), 6))  # training goes on with the readable frames, each as written
    for c in clips:
        idx = np.round((c.timestamps - T0 / 1e9) / 0.1).astype(int)
        assert np.array_equal(np.diff(idx), [1, 1, 1]) and np.array_equal(c.frames, np.stack([moving(i) for i in idx]))


def test_ingest_counts_a_corrupt_frame_of_a_bag(tmp_path):
    from bootstap.data.intake.ingest import main as ingest

    frame = write_bag(tmp_path / "frame.bag", {"/cam/jpeg": camera_table(corrupt=3)["/cam/jpeg"]}, ros=1)
    out = tmp_path / "shards"
    assert ingest([str(frame), "--out", str(out), "--clip-len", "4", "--workers", "1"]) == 0
    m = json.loads((out / "manifest.json").read_text())
    topic = m["inputs"][str(frame.resolve())]["topics"]["/cam/jpeg"]
    assert topic["bad_frames"] == [3] and topic["clips"] == 1 and m["total_clips"] == 1
    assert any(i["item"] == f"{frame}:/cam/jpeg" and "dropped (messages 3; message 3: " in i["reason"] for i in m["skipped"])
