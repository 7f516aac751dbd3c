"""Data on object storage: ingest to, train and resume from, and read videos / MCAP logs over a real S3 API
(moto's threaded server on a free localhost port, reached through s3fs over HTTP), memory:// and file://.
"""

from __future__ import annotations

import http.server
import io
import json
import logging
import os
import threading
from pathlib import Path

import numpy as np
import pytest
from http_ranges import send_ranged
from media_files import NS, pattern, ros2_rgb_stream, write_mp4, write_ros2
from train_runs import TINY_OVERRIDES, free_port, losses, run_cli

from bootstap.data.media import av_io

from bootstap.data.core import remote
from bootstap.data.intake.ingest import main as ingest
from bootstap.data.core.inputs import InputError, classify
from bootstap.data.robot.mcap_source import McapClipSource
from bootstap.data.store.shards import ShardClipSource, iter_samples
from bootstap.data.core.types import ClipSampling
from bootstap.data.media.video import VideoClipSource
from bootstap.data.media.video_streams import read_video

boto3 = pytest.importorskip("boto3")
s3fs = pytest.importorskip("s3fs")
moto_server = pytest.importorskip("moto.server")

SECRET = "dummy-secret-7f3a9c"  # must never appear in a run folder
BUCKET = "bkt"


@pytest.fixture(scope="module")
def s3_server():
    """The endpoint of a moto S3 server holding bucket `bkt`; dummy credentials in the environment."""
    logging.getLogger("werkzeug").setLevel(logging.ERROR)
    port = free_port()
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    endpoint = f"http://127.0.0.1:{port}"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("AWS_ACCESS_KEY_ID", "dummy-key-id")
        mp.setenv("AWS_SECRET_ACCESS_KEY", SECRET)
        mp.setenv("AWS_DEFAULT_REGION", "us-east-1")
        mp.delenv("AWS_ENDPOINT_URL", raising=False)
        mp.delenv(remote.ENV_VAR, raising=False)
        s3fs.S3FileSystem.clear_instance_cache()
        boto3.client("s3", endpoint_url=endpoint).create_bucket(Bucket=BUCKET)
        yield endpoint
    os.environ.pop(remote.ENV_VAR, None)  # set by remote.configure, here and in the ingest runs
    remote.forget()
    s3fs.S3FileSystem.clear_instance_cache()
    server.stop()


@pytest.fixture
def s3(s3_server):
    """The server's endpoint, configured as data.storage.endpoint_url would be (ingest runs reconfigure)."""
    remote.configure(remote.StorageConf(endpoint_url=s3_server))
    return s3_server


@pytest.fixture(scope="module")
def media(tmp_path_factory):
    d = tmp_path_factory.mktemp("media")
    write_mp4(d / "walk.mp4", [pattern(48, 64, i) for i in range(20)], fps=10)
    write_ros2(d / "robot.mcap", {"/cam/a": ros2_rgb_stream(20, dt_ns=NS // 10)})
    return d


def _ingest_args(inputs, out, *extra):
    return [*map(str, inputs), "--out", str(out), "--clip-len", "8", "--clips-per-shard", "1", "--workers", "1", *extra]


@pytest.fixture(scope="module")
def shards_on_s3(s3_server, media, tmp_path_factory):
    """The same inputs ingested to a local folder and to s3://bkt/ingest; returns (local folder, url)."""
    local = tmp_path_factory.mktemp("ingested")
    assert ingest(_ingest_args([media / "walk.mp4", media / "robot.mcap"], local)) == 0
    url = f"s3://{BUCKET}/ingest"
    assert ingest(_ingest_args([media / "walk.mp4", media / "robot.mcap"], url, "--storage-option",
                               f"endpoint_url={s3_server}")) == 0
    return local, url


def _objects(prefix: str) -> list[str]:
    return sorted(remote.glob(f"{prefix}/*"))


def test_ingest_to_s3_equals_local_and_lists_only_complete_shards(s3, media, tmp_path, monkeypatch):
    """Shards and manifest go to the bucket; while an input is being ingested its finished shards are in the
    bucket but not in the manifest; the result is byte-identical to a local ingest; a rerun uploads no shard.
    The endpoint comes from AWS_ENDPOINT_URL here (no --storage-option)."""
    monkeypatch.setenv("AWS_ENDPOINT_URL", s3)
    s3fs.S3FileSystem.clear_instance_cache()
    local = tmp_path / "local"
    assert ingest(_ingest_args([media / "walk.mp4", media / "robot.mcap"], local)) == 0
    url = f"s3://{BUCKET}/atomic"
    uploads, seen = [], []
    real_put = remote.put_file

    def put_and_look(src: str, dst: str) -> None:
        real_put(src, dst)
        uploads.append(dst.rsplit("/", 1)[1])
        if dst.endswith(".tar") and remote.exists(f"{url}/manifest.json"):
            listed = [s["name"] for s in json.loads(remote.read_text(f"{url}/manifest.json"))["shards"]]
            seen.append((dst.rsplit("/", 1)[1], listed))
            assert dst.rsplit("/", 1)[1] not in listed  # written, but the manifest is not rewritten yet
            assert all(remote.exists(f"{url}/{n}") for n in listed)  # every listed shard is complete

    monkeypatch.setattr(remote, "put_file", put_and_look)
    assert ingest(_ingest_args([media / "walk.mp4", media / "robot.mcap"], url)) == 0
    # 2 inputs x 2 clips, one per shard; the manifest after each input and once at the end
    assert sorted(uploads) == sorted([n for n in uploads if n.endswith(".tar")] + ["manifest.json"] * 3)
    assert len([n for n in uploads if n.endswith(".tar")]) == 4
    assert [len(listed) for _, listed in seen] == [2, 2]  # the second input's shards, with the first's listed
    m_local = json.loads((local / "manifest.json").read_text())
    m_s3 = json.loads(remote.read_text(f"{url}/manifest.json"))
    assert m_s3["shards"] == m_local["shards"] and m_s3["total_clips"] == 4
    assert _objects(url) == sorted([f"{url}/manifest.json"] + [f"{url}/{s['name']}" for s in m_s3["shards"]])
    for s in m_s3["shards"]:
        (a,), (b,) = iter_samples(f"{url}/{s['name']}"), iter_samples(str(local / s["name"]))
        assert a["__key__"] == b["__key__"] and a["json"] == b["json"]
        # the same clip (x264 output is not always byte-identical from run to run, so compare the frames)
        fa, fb = av_io.decode_all(a["mp4"])[0].astype(int), av_io.decode_all(b["mp4"])[0].astype(int)
        assert fa.shape == fb.shape and np.abs(fa - fb).mean() < 1.0
    uploads.clear()
    assert ingest(_ingest_args([media / "walk.mp4", media / "robot.mcap"], url)) == 0
    assert uploads == ["manifest.json"]  # rerun: nothing re-ingested


def test_shards_stream_from_s3_like_local_files(shards_on_s3):
    local, url = shards_on_s3
    sampling = ClipSampling(length=4)
    a = ShardClipSource(str(local / "*.tar"), sampling, seed=3)
    b = ShardClipSource(f"{url}/*.tar", sampling, seed=3)
    ita, itb = iter(a), iter(b)
    for _ in range(6):  # past one epoch of 4 clips
        ca, cb = next(ita), next(itb)
        assert np.array_equal(ca.frames, cb.frames) and np.array_equal(ca.timestamps, cb.timestamps)
    sa, sb = a.state_dict(), b.state_dict()
    assert sb.pop("shards") == [f"{url}/{Path(p).name}" for p in sa.pop("shards")]  # the state names the URLs
    assert sb == sa
    # the ingest folder as a spec: its manifest (read from the bucket) lists the shards
    assert [(i.kind, i.path) for i in classify([f"{url}/"])] == [("shards", f"{url}/manifest.json")]
    c = ShardClipSource(f"{url}/", sampling, seed=3)
    clips = [clip for _, clip in zip(range(4), c)]
    version = json.loads(remote.read_text(f"{url}/manifest.json"))["version"]
    assert sorted(c.shards) == b.shards and c.versions == {f"{url}/manifest.json": version}
    assert sorted(x.source.rsplit(":", 1)[0] for x in clips) == b.shards  # one epoch: each shard's one clip
    names = sorted(p.name for p in local.glob("*.tar"))[:2]
    braces = f"{url}/{{{','.join(names)}}}"  # brace patterns expand before the store is asked
    assert [(i.kind, i.path) for i in classify([braces])] == [("shards", f"{url}/{n}") for n in names]
    with pytest.raises(InputError) as e:
        classify(["foo://x/a.tar"], what="data.real")
    assert str(e.value) == "data.real: foo://x/a.tar cannot be read (cannot open this kind of URL (Protocol not known: foo))"


def test_missing_object_among_good_ones_is_skipped_and_counted(s3, shards_on_s3):
    local, url = shards_on_s3
    names = sorted(p.name for p in local.glob("*.tar"))
    copy = f"s3://{BUCKET}/partial"
    for n in names:
        remote.write_atomic(f"{copy}/{n}", (local / n).read_bytes())
    src = ShardClipSource(f"{copy}/*.tar", ClipSampling(length=4), seed=0)
    src._setup()  # the shard list is taken; then one object disappears
    remote.remove(f"{copy}/{names[0]}")
    it = iter(src)
    clips = [next(it) for _ in range(6)]
    assert len(clips) == 6 and all(f"{copy}/{names[0]}" not in c.source for c in clips)
    assert src.skips.total == 1
    assert src.skips.items[0]["item"] == f"{copy}/{names[0]}"
    assert src.skips.items[0]["reason"] == f"unreadable shard after 0 samples (RemoteError: {copy}/{names[0]}: no such object)"


def test_video_and_mcap_read_from_s3_give_the_local_frames(s3, media, capsys):
    for name in ("walk.mp4", "robot.mcap"):
        remote.write_atomic(f"s3://{BUCKET}/media/{name}", (media / name).read_bytes())
    folder = f"s3://{BUCKET}/media/"
    assert [(i.kind, i.path) for i in classify([folder])] == [
        ("mcap", f"s3://{BUCKET}/media/robot.mcap"), ("video", f"s3://{BUCKET}/media/walk.mp4")]  # by name
    frames, times = read_video(f"s3://{BUCKET}/media/walk.mp4")
    lf, lt = read_video(media / "walk.mp4")
    assert frames.shape == (20, 48, 64, 3) and np.array_equal(frames, lf) and np.array_equal(times, lt)
    s = ClipSampling(length=4, random_start=True)
    v_remote, v_local = VideoClipSource(f"s3://{BUCKET}/media/walk.mp4", s, seed=1), VideoClipSource(str(media / "walk.mp4"), s, seed=1)
    m_remote, m_local = McapClipSource(f"s3://{BUCKET}/media/robot.mcap", sampling=s, seed=1), McapClipSource(str(media / "robot.mcap"), sampling=s, seed=1)
    for a, b in ((v_remote, v_local), (m_remote, m_local)):
        ia, ib = iter(a), iter(b)
        for _ in range(5):  # random starts: the decoder seeks inside the object
            ca, cb = next(ia), next(ib)
            assert np.array_equal(ca.frames, cb.frames) and np.array_equal(ca.timestamps, cb.timestamps)
        assert a.skips.total == 0
    from bootstap.data.intake.inspect import main as inspect

    for name in ("walk.mp4", "robot.mcap"):  # `bootstap inspect URL` describes the object as it does the file
        outs = []
        for path in (f"s3://{BUCKET}/media/{name}", str(media / name)):
            assert inspect([path, "--json"]) == 0
            outs.append(capsys.readouterr().out.replace(path, "PATH"))
        assert outs[0] == outs[1] and "PATH" in outs[0]
    assert inspect([f"s3://{BUCKET}/media/none.mp4"]) == 2
    assert capsys.readouterr().err.strip() == f"bootstap inspect: error: s3://{BUCKET}/media/none.mp4: no such file"


def test_memory_and_file_urls(media, tmp_path):
    out = "memory://bootstap-test/shards"
    assert ingest(_ingest_args([media / "walk.mp4"], out)) == 0
    m = json.loads(remote.read_text(f"{out}/manifest.json"))
    assert m["total_clips"] == 2 and len(m["shards"]) == 2
    listed = remote.glob(f"{out}/*.tar")
    assert listed == [f"memory:///bootstap-test/shards/{s['name']}" for s in m["shards"]]
    assert [s["__key__"] for s in iter_samples(listed[0])] == ["video_000000"]
    clip = next(iter(ShardClipSource(f"{out}/*.tar", ClipSampling(length=8, random_start=False))))
    frames, _ = read_video(media / "walk.mp4")
    idx = np.rint(clip.timestamps * 10).astype(int)  # 10 fps source
    assert clip.frames.shape == (8, 48, 64, 3) and list(np.diff(idx)) == [1] * 7
    assert np.abs(clip.frames.astype(int) - frames[idx].astype(int)).mean() < 3  # H.264 round trip
    remote.write_atomic("memory://bootstap-test/logs/run.bag", b"\0" * 64)
    with pytest.raises(InputError) as e:
        classify(["memory://bootstap-test/logs/"], what="data.real")
    assert str(e.value) == ("data.real: memory://bootstap-test/logs/ is or holds a ROS bag; bags are read from local "
                            "files only (copy it, or `bootstap ingest` it to shards)")
    url = f"file://{media / 'walk.mp4'}"
    assert classify([url])[0].kind == "video"
    assert np.array_equal(read_video(url)[0], frames)
    fout = f"file://{tmp_path / 'fout'}"
    assert ingest(_ingest_args([media / "walk.mp4"], fout)) == 0
    assert json.loads((tmp_path / "fout" / "manifest.json").read_text())["shards"] == m["shards"]
    assert not list((tmp_path / "fout").glob("*.tmp"))


def test_missing_and_forbidden_objects_give_one_line(s3, shards_on_s3, tmp_path):
    with pytest.raises(InputError) as e:
        classify([f"s3://{BUCKET}/nope.tar"], what="data.real")
    assert str(e.value) == f"data.real: s3://{BUCKET}/nope.tar does not exist"
    client = boto3.client("s3", endpoint_url=s3)
    client.create_bucket(Bucket="locked")
    client.put_object(Bucket="locked", Key="a.tar", Body=b"\0" * 1024)
    client.put_bucket_policy(Bucket="locked", Policy=json.dumps({"Version": "2012-10-17", "Statement": [
        {"Effect": "Deny", "Principal": "*", "Action": "s3:*", "Resource": ["arn:aws:s3:::locked", "arn:aws:s3:::locked/*"]}]}))
    common = [*TINY_OVERRIDES, f"data.storage.endpoint_url={s3}"]
    why = "cannot be read (access denied (check the credentials in the environment and the bucket's policy))"
    with pytest.raises(InputError, match=r"^data.real: s3://locked/a.tar cannot be read \(access denied"):
        classify(["s3://locked/a.tar"], what="data.real")
    for spec in ("s3://locked/a.tar",):  # through the CLI: one line, no traceback, no run folder
        run = tmp_path / spec.replace("/", "_")
        res = run_cli(["train", *common, f"data.real=[{spec}]", f"hydra.run.dir={run}"], tmp_path)
        assert res.returncode == 2, res.stderr[-2000:]
        assert res.stderr.strip().splitlines()[-1] == f"bootstap train: error: data.real: {spec} {why}"
        assert "Traceback" not in res.stderr and not run.exists()
    res = run_cli(["train", *common, "+data.storage.options.aws_secret_access_key=abc", f"hydra.run.dir={tmp_path / 'r'}"], tmp_path)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert res.stderr.strip().splitlines()[-1].startswith(
        "bootstap train: error: data.storage.options.aws_secret_access_key: credentials are not taken from the config")
    assert ingest(["x.mp4", "--out", str(tmp_path / "o"), "--storage-option", "secret=abc"]) == 2


def test_train_two_steps_from_s3_and_resume_equals_uninterrupted(s3, shards_on_s3, tmp_path):
    _, url = shards_on_s3
    common = [*TINY_OVERRIDES, "trainer.steps=4", "trainer.checkpoint_every=100", f"data.real=[{url}/]",
              f"data.storage.endpoint_url={s3}"]
    full, split = tmp_path / "full", tmp_path / "split"
    first = run_cli(["train", *common, "trainer.stop_after=2", f"hydra.run.dir={split}"], tmp_path)
    assert first.returncode == 0, first.stderr[-3000:]
    assert len(losses(split)) == 2
    second = run_cli(["train", *common, f"hydra.run.dir={split}"], tmp_path)
    assert second.returncode == 0, second.stderr[-3000:]
    assert "resumed from" in second.stdout + second.stderr
    assert run_cli(["train", *common, f"hydra.run.dir={full}"], tmp_path).returncode == 0
    assert losses(split) == losses(full) and len(losses(full)) == 4  # identical floats
    from bootstap.train.run import checkpointing as ckpt

    real = ckpt.load(ckpt.latest(split / "checkpoints"))["data"][0]["real"]  # the resumed run's data state
    assert sorted(real["shards"]) == sorted(remote.glob(f"{url}/*.tar")) and list(real["versions"]) == [f"{url}/manifest.json"]
    config = (split / "config.yaml").read_text()
    assert f"endpoint_url: {s3}" in config and f"{url}/" in config  # the folder: read through its manifest
    for p in split.rglob("*"):  # the secret is in the environment only, never in the run folder
        assert not p.is_file() or SECRET.encode() not in p.read_bytes(), p


def test_objects_are_streamed_by_range_requests(s3, monkeypatch):
    """The first sample of a shard comes after a few blocks, not the whole object; the rest in block steps."""
    from bootstap.data.store.shards import ShardWriter

    rng = np.random.default_rng(0)
    url = f"s3://{BUCKET}/stream"
    w = ShardWriter(url, "big", max_samples=100)
    payloads = [rng.bytes(10_000) for _ in range(20)]
    for i, p in enumerate(payloads):
        w.add(f"s{i:03d}", {"bin": p})
    assert w.finish() == [{"name": "big-000000.tar", "clips": 20}]
    size = remote.stat(f"{url}/big-000000.tar")[0]
    assert size == 20 * (512 + 10_240) + 1024 + 9216  # tar headers + members padded to 512 + end blocks + record padding
    monkeypatch.setattr(remote, "BLOCK_SIZE", 16_384)
    opened = []
    real_open = remote.open_read
    monkeypatch.setattr(remote, "open_read", lambda p: opened.append(real_open(p)) or opened[-1])
    it = iter_samples(f"{url}/big-000000.tar")
    first = next(it)
    assert first == {"__key__": "s000", "bin": payloads[0]}
    cache = opened[0].cache
    assert cache.total_requested_bytes <= 2 * 16_384 < size  # read as a stream, not downloaded first
    rest = list(it)
    assert [s["bin"] for s in rest] == payloads[1:]
    assert cache.miss_count == -(-size // 16_384)  # each block fetched once, by one range request


def test_ingest_from_s3_in_worker_processes(s3, media, tmp_path):
    """Remote inputs, two spawned worker processes (they get the storage options from the environment),
    remote output; a rerun is a no-op by size and modification time of the objects."""
    for name in ("walk.mp4", "robot.mcap"):
        remote.write_atomic(f"s3://{BUCKET}/in/{name}", (media / name).read_bytes())
    out = f"s3://{BUCKET}/from-s3"
    args = [f"s3://{BUCKET}/in/", "--out", out, "--clip-len", "8", "--workers", "2", "--storage-option", f"endpoint_url={s3}"]
    assert ingest(args) == 0
    m = json.loads(remote.read_text(f"{out}/manifest.json"))
    assert sorted(m["inputs"]) == [f"s3://{BUCKET}/in/robot.mcap", f"s3://{BUCKET}/in/walk.mp4"]
    assert m["total_clips"] == 4 and not m["skipped"]
    assert all(r["size"] == (media / Path(k).name).stat().st_size and r["mtime_ns"] > 0 for k, r in m["inputs"].items())
    text = remote.read_text(f"{out}/manifest.json")
    assert ingest(args) == 0 and remote.read_text(f"{out}/manifest.json") == text


def test_ingest_cleans_hidden_temp_files_of_a_killed_write(media, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / ".walk-0000.tar.abc123.tmp").write_bytes(b"half a shard")  # what a killed AtomicFile leaves
    assert ingest(_ingest_args([media / "walk.mp4"], out)) == 0
    assert not list(out.glob("*.tmp")) and len(list(out.glob("*.tar"))) == 2


def test_https_style_urls_read_by_range_requests(media):
    """An http:// URL (a tiny server with Range support on localhost) reads like the local file."""

    ranges = []

    class Ranged(http.server.SimpleHTTPRequestHandler):
        def __init__(self, *a, **k):
            super().__init__(*a, directory=str(media), **k)

        def log_message(self, *a):
            pass

        def send_head(self):
            path = Path(self.translate_path(self.path))
            if not path.is_file():
                self.send_error(404)
                return None
            data = path.read_bytes()
            body, span = send_ranged(self, data)
            if span is not None:
                ranges.append(span)
            return io.BytesIO(body)

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Ranged)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        url = f"http://127.0.0.1:{server.server_address[1]}"
        assert [(i.kind, i.path) for i in classify([f"{url}/walk.mp4", f"{url}/robot.mcap"])] == [
            ("video", f"{url}/walk.mp4"), ("mcap", f"{url}/robot.mcap")]
        frames, times = read_video(f"{url}/walk.mp4")
        lf, lt = read_video(media / "walk.mp4")
        assert np.array_equal(frames, lf) and np.array_equal(times, lt)
        assert ranges  # read by range requests, not one plain GET
        clip = next(iter(McapClipSource(f"{url}/robot.mcap", sampling=ClipSampling(length=4, random_start=False))))
        ref = next(iter(McapClipSource(str(media / "robot.mcap"), sampling=ClipSampling(length=4, random_start=False))))
        assert np.array_equal(clip.frames, ref.frames)
        with pytest.raises(InputError) as e:
            classify([f"{url}/none.mp4"], what="data.real")
        assert str(e.value) == f"data.real: {url}/none.mp4 does not exist"
    finally:
        server.shutdown()
