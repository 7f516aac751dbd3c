"""Batches made in DataLoader worker processes (`data.num_workers`): the (rank, worker) split of every
source inside real workers, exact resume (loader level and through the CLI), skipped items relayed
from a worker, worker errors raised unchanged, and the num_workers check on resume."""

from __future__ import annotations

import collections
import json

import pytest
import torch
from media_files import NS, T0, pattern, ros2_rgb_stream, write_mp4, write_ros2
from torch.utils.data import IterableDataset, get_worker_info
from torchdata.stateful_dataloader import StatefulDataLoader
from train_runs import TINY_OVERRIDES, losses, rows, run_cli

from augment import AugmentConfig
from bootstap.data.core.types import ClipSampling, NoUsableData
from bootstap.train.run import checkpointing as ckpt
from bootstap.train.feed.batches import Feed
from bootstap.train.feed.loader import MakerSpec, WorkerFeed
from bootstap.train.train_config import DataConf


class _Epoch0(IterableDataset):
    """(worker id, clip id) of the first epoch of a source built in the main process (default slot)."""

    def __init__(self, source, ident):
        self.source, self.ident = source, ident

    def __iter__(self):
        it = iter(self.source)
        clip = next(it)
        while self.source.epoch == 0:
            yield get_worker_info().id, self.ident(clip)
            clip = next(it)


def _in_two_workers(make_source, ident):
    """Clip ids per reader (rank, worker) of one epoch: 2 ranks, each a loader of 2 forked workers."""
    per_reader = collections.defaultdict(list)
    for rank in range(2):
        source = make_source(rank)
        assert source.reader.count == 2  # resolved here, in the main process: each worker must resolve its own
        loader = StatefulDataLoader(_Epoch0(source, ident), batch_size=None, num_workers=2, collate_fn=lambda x: x,
                                    multiprocessing_context="fork")
        for worker, clip_id in loader:
            per_reader[rank, worker].append(clip_id)
    return per_reader


def _videos(root, n_files, frames=12):
    for k in range(n_files):
        write_mp4(root / f"v{k}.mp4", [pattern(24, 32, (7 * k + i) % 25) for i in range(frames)])
    return root


def _clip_id(clip):
    return clip.source, round(float(clip.start), 4)


@pytest.mark.parametrize("kind,n_units", [("video", 5), ("video", 2), ("shards", 5), ("mcap", 2), ("mcap", 1)])
def test_two_ranks_two_workers_read_every_clip_once(tmp_path, kind, n_units):
    """Inside real DataLoader workers the sources split by reader = rank * 2 + worker (partition.py), even
    when the slot was resolved before the copy: one epoch over 4 readers gives every clip of a single
    reader's epoch exactly once."""
    s = ClipSampling(length=4, random_start=False)
    if kind == "video":
        from bootstap.data.media.video import VideoClipSource

        _videos(tmp_path, n_units)
        make = lambda rank, world=2: VideoClipSource([str(tmp_path)], sampling=s, rank=rank, world_size=world)
    elif kind == "shards":
        from test_shards import make_shards

        from bootstap.data.store.shards import ShardClipSource

        make_shards(tmp_path, n_units, 2)
        make = lambda rank, world=2: ShardClipSource(str(tmp_path / "*.tar"), sampling=s, rank=rank,
                                                     world_size=world, shuffle_buffer=2)
    else:
        from bootstap.data.robot.mcap_source import McapClipSource

        for k in range(n_units):  # two camera topics per file: 2 or 4 streams
            write_ros2(tmp_path / f"f{k}.mcap", {"/cam/a": ros2_rgb_stream(12, t0=T0 + k * NS),
                                                "/cam/b": ros2_rgb_stream(12, t0=T0 + k * NS)})
        make = lambda rank, world=2: McapClipSource([str(tmp_path)], sampling=s, rank=rank, world_size=world)
    per_reader = _in_two_workers(make, _clip_id)
    assert sorted(per_reader) == [(r, w) for r in range(2) for w in range(2)]  # every reader got clips
    flat = [c for ids in per_reader.values() for c in ids]
    src = make(0, 1)  # one reader alone: the whole epoch
    it = iter(src)
    whole, clip = [], next(it)
    while src.epoch == 0:
        whole.append(_clip_id(clip))
        clip = next(it)
    assert len(flat) == len(set(flat)) == len(whole)
    assert sorted(flat) == sorted(whole)


def test_synthetic_streams_differ_per_rank_and_worker():
    """The generators index their clips by reader too: 4 readers, 3 clips each, 12 distinct seeds."""
    from bootstap.data.labeled.synthetic import SyntheticRealSource, target_domain_config

    cfg = target_domain_config(height=16, width=16, length=2)

    class _Seeds(IterableDataset):
        def __init__(self, source):
            self.source = source

        def __iter__(self):
            it = iter(self.source)
            for _ in range(3):
                yield get_worker_info().id, next(it).source

    seen = []
    for rank in range(2):
        source = SyntheticRealSource(cfg, seed=3, rank=rank, world_size=2)
        assert source.global_index(1) == rank + 2  # resolved in the main process: reader `rank` of 2
        loader = StatefulDataLoader(_Seeds(source),
                                    batch_size=None, num_workers=2, collate_fn=lambda x: x, multiprocessing_context="fork")
        seen += [name for _, name in loader]
    assert sorted(seen) == sorted(f"synthetic-real:3:{g}" for g in range(12))


def _spec(tmp_path, n_real=1, n_syn=1, rank=0, world=1, **data):
    d = DataConf(real=[str(tmp_path)], clip_len=4, num_queries=4, max_side=None, **data)
    return MakerSpec(d, AugmentConfig(), (32, 32), n_real, n_syn, seed=0, rank=rank, world=world)


def _tensors(micro):
    b = micro[0]
    return [b.real.teacher_video, b.real.student_video, b.real.matrices, b.syn.video, b.syn.tracks_yx]


@pytest.mark.parametrize("num_workers,stop", [(1, 3), (2, 3), (2, 1)])  # (2, 1): worker 1 has handed out nothing
def test_worker_feed_resume_equals_uninterrupted(tmp_path, num_workers, stop):
    """Stopped after `stop` steps with the workers 2 steps ahead, then resumed twice: steps equal the
    uninterrupted run's (real clips, their augmented views, synthetic clips)."""
    _videos(tmp_path, 3)
    spec = _spec(tmp_path)
    full = WorkerFeed(spec, accum=1, num_workers=num_workers, prefetch=2)
    want = [_tensors(full.next(s)[0]) for s in range(6)]
    full.close()
    feed = WorkerFeed(spec, accum=1, num_workers=num_workers, prefetch=2)
    got = []
    for begin, end in ((0, stop), (stop, stop + 1), (stop + 1, 6)):
        if begin:
            state = json.loads(json.dumps(feed.state_dict()))  # what a checkpoint keeps is plain data
            feed.close()
            feed = WorkerFeed(spec, accum=1, num_workers=num_workers, prefetch=2)
            feed.load_state_dict(state)
        got += [_tensors(feed.next(s)[0]) for s in range(begin, end)]
    feed.close()
    for a, b in zip(want, got):
        assert all(torch.equal(x, y) for x, y in zip(a, b))
    assert not torch.equal(want[0][0], want[1][0])  # the steps differ from each other


def test_worker_feed_two_ranks_two_workers_one_epoch(tmp_path):
    """Through the batch maker: 4 videos over 2 ranks x 2 workers, one video per reader; one epoch
    (3 clips per video) gives each video exactly 3 times, each read by one (rank, worker) only."""
    _videos(tmp_path, 4)
    readers = collections.defaultdict(collections.Counter)
    for rank in range(2):
        feed = WorkerFeed(_spec(tmp_path, n_syn=0, rank=rank, world=2), accum=1, num_workers=2)
        for step in range(6):
            feed.next(step)
            readers[rank, step % 2].update(c.split("@")[0] for c in feed.last_clips)
        feed.close()
    files = [f for counts in readers.values() for f in counts]
    assert len(readers) == 4 and sorted(files) == sorted(str(tmp_path / f"v{k}.mp4") for k in range(4))
    assert all(list(counts.values()) == [3] for counts in readers.values())


def test_bad_item_in_one_worker_is_skipped_and_the_other_keeps_flowing(tmp_path):
    _videos(tmp_path, 4)
    (tmp_path / "v1.mp4").write_bytes(b"not a video at all")  # sorted 2nd: worker 1's (by-unit split)
    feed = WorkerFeed(_spec(tmp_path, n_syn=0), accum=1, num_workers=2)
    clips, skipped = [], []
    for step in range(8):
        _, n = feed.next(step)
        clips.append(feed.last_clips[0].split("@")[0])
        skipped.append(n)
    feed.close()
    assert [e["item"] for e in feed.skips.items] == [str(tmp_path / "v1.mp4")]
    assert feed.skips.items[0]["reason"]  # the reason travelled with the batch
    assert skipped[-1] == 1 and feed.state_dict()["skipped"] == [0, 1]
    assert set(clips[0::2]) == {str(tmp_path / "v0.mp4"), str(tmp_path / "v2.mp4")}  # worker 0
    assert set(clips[1::2]) == {str(tmp_path / "v3.mp4")}  # worker 1 goes on with its good file


def test_an_error_in_a_worker_is_raised_unchanged(tmp_path):
    (tmp_path / "junk.mp4").write_bytes(b"junk")
    feed = WorkerFeed(_spec(tmp_path, n_syn=0), accum=1, num_workers=2)
    with pytest.raises(NoUsableData, match="no usable video file") as e:
        feed.next(0)
    assert len(str(e.value).splitlines()) == 1
    feed.close()


def test_a_data_state_resumes_only_with_its_num_workers(tmp_path):
    _videos(tmp_path, 2)
    spec = _spec(tmp_path)
    feed = WorkerFeed(spec, accum=1, num_workers=2)
    feed.next(0)
    state = feed.state_dict()
    feed.close()
    inline = Feed(spec.build(), accum=1)
    with pytest.raises(ckpt.ResumeError, match=r"data.num_workers=0, but .* data.num_workers=2"):
        inline.load_state_dict(state)
    with pytest.raises(ckpt.ResumeError, match=r"data.num_workers=1, but .* data.num_workers=0"):
        WorkerFeed(spec, accum=1, num_workers=1).load_state_dict(inline.state_dict())


@pytest.mark.parametrize("num_workers", [1, pytest.param(2, marks=pytest.mark.slow)])  # 2: ~30 s more
def test_cli_stop_and_resume_equals_uninterrupted_with_workers(tmp_path, num_workers):
    """3 steps + resume == 6 uninterrupted steps: the losses, and the whole data state at the end."""
    common = [*TINY_OVERRIDES, "trainer.steps=6", "trainer.checkpoint_every=100", "data.real_ratio=0.5",
              f"data.num_workers={num_workers}", "data.prefetch=2"]
    full, split = tmp_path / "full", tmp_path / "split"
    res = run_cli(["train", *common, f"hydra.run.dir={full}"], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert run_cli(["train", *common, "trainer.stop_after=3", f"hydra.run.dir={split}"], tmp_path).returncode == 0
    assert len(losses(split)) == 3
    res = run_cli(["train", *common, f"hydra.run.dir={split}"], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "resumed from" in res.stdout + res.stderr
    assert losses(split) == losses(full) and len(losses(full)) == 6
    data = [ckpt.load(ckpt.latest(run / "checkpoints"))["data"] for run in (full, split)]
    assert data[0] == data[1] and data[0][0]["num_workers"] == num_workers
    if num_workers == 2:  # and another worker count refuses to resume it, in one line
        res = run_cli(["train", *common[:-2], "trainer.steps=8", f"hydra.run.dir={split}"], tmp_path)
        assert res.returncode == 2
        assert res.stderr.strip().splitlines()[-1].startswith("bootstap train: error: data.num_workers=0, but")


def test_sigterm_to_the_whole_process_group_saves_and_exits_cleanly(tmp_path):
    """Preemption signals every process of the job: the workers ignore it, the trainer saves and exits 0."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from train_runs import cli_env

    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "bootstap.cli", "train", *TINY_OVERRIDES, "trainer.steps=500",
                             "trainer.checkpoint_every=1000", "data.num_workers=2", f"hydra.run.dir={run}"],
                            cwd=tmp_path, env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    metrics = run / "metrics.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and not (metrics.is_file() and metrics.read_text().count("\n") >= 2):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out[-3000:]
    assert "SIGTERM received" in out and "exited unexpectedly" not in out
    steps = [json.loads(line)["step"] for line in metrics.read_text().splitlines()]
    assert ckpt.latest(run / "checkpoints").name == f"step-{steps[-1]:07d}"


def test_threads_leave_a_core_per_worker():
    from bootstap.runtime.threads import choose

    assert choose(0, 0, cores=8, load=0.0, env={}, workers=3).torch_threads == 5
    assert choose(0, 2, cores=8, load=0.0, env={}, workers=3).torch_threads == 5  # the workers replace the thread
    assert choose(0, 2, cores=8, load=0.0, env={}).torch_threads == 7
    assert choose(0, 0, cores=2, load=0.0, env={}, workers=4).torch_threads == 1


def test_cli_a_bad_file_in_one_worker_reaches_the_training_log(tmp_path):
    (tmp_path / "videos").mkdir()
    _videos(tmp_path / "videos", 3)
    (tmp_path / "videos" / "v0b.mp4").write_bytes(b"junk")  # sorted 2nd of 4: worker 1's
    run = tmp_path / "run"
    res = run_cli(["train", *TINY_OVERRIDES, "trainer.steps=3", "data.num_workers=2",
                   f"data.real=[{tmp_path / 'videos'}]", f"hydra.run.dir={run}"], tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    log_text = res.stdout + res.stderr
    assert f"video: skipped {tmp_path / 'videos' / 'v0b.mp4'}: unreadable" in log_text
    assert log_text.count("skipped") == 1  # logged once, by the worker
    assert [r["data_skipped"] for r in rows(run)] == [0.0, 1.0, 1.0]  # worker 0 made step 1, worker 1 step 2


def test_workers_start_after_opencv_ran_threads_in_the_trainer(tmp_path):
    """A forked worker inherits OpenCV's thread pool without its threads; changing the count there hung
    for ever. The trainer sets OpenCV to one thread before forking (run in a subprocess: a hang fails)."""
    import subprocess
    import sys

    from train_runs import cli_env

    script = """
import cv2, numpy as np
from augment import AugmentConfig
from bootstap.train.feed.loader import MakerSpec, WorkerFeed
from bootstap.train.train_config import DataConf
cv2.setNumThreads(2)
cv2.resize(np.zeros((600, 800, 3), np.uint8), (300, 400))  # OpenCV's pool now has its threads
d = DataConf(real=[], clip_len=4, num_queries=8)
for n in (1, 2):
    feed = WorkerFeed(MakerSpec(d, AugmentConfig(), (32, 32), 1, 1, seed=0), accum=1, num_workers=n)
    for step in range(3):
        feed.next(step)
    feed.close()
print("ok", cv2.getNumThreads())
"""
    res = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=cli_env(), capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0 and res.stdout.split() == ["ok", "1"], res.stderr[-2000:]


def test_videos_cross_the_worker_boundary_as_uint8_and_scale_like_the_training_process(tmp_path):
    """Workers send uint8 videos (a quarter of float32's bytes); `Batch.to` scales them on the device, and the
    result equals what the training process makes itself with the same reader slot and streams (1 worker)."""
    from model.frames import to_model_range

    _videos(tmp_path, 2)
    spec = _spec(tmp_path)
    feed, inline = WorkerFeed(spec, accum=1, num_workers=1), Feed(spec.build(worker=0), accum=1)
    try:
        for step in range(2):
            (sent,), _ = feed.next(step)
            (made,), _ = inline.next(step)
            assert sent.real.teacher_video.dtype == sent.real.student_video.dtype == sent.syn.video.dtype == torch.uint8
            assert made.syn.video.dtype == torch.float32
            moved = sent.to(torch.device("cpu"))
            assert torch.equal(moved.syn.video, to_model_range(sent.syn.video.numpy()))
            for a, b in zip(_tensors([moved]), _tensors([made.to(torch.device("cpu"))])):
                assert a.dtype == b.dtype and torch.equal(a, b)
    finally:
        feed.close()
