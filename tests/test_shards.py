"""Tar shards: brace patterns, reader split, shuffle/epochs, exact resume, damaged shards, writer."""

import itertools
import json
import tarfile

import cv2
import numpy as np
import pytest

from bootstap.data.media.av_io import encode_mp4
from bootstap.data.core.inputs import expand_braces
from bootstap.data.store.shards import ShardClipSource, ShardWriter, iter_samples
from bootstap.data.core.types import ClipSampling

from media_files import frame_id_of, pattern

T = 6  # frames per stored clip


def make_shards(root, n_shards, per_shard, prefix="data"):
    """Shards whose sample k (global) holds frames with codes k..k+T-1 and start time 10*k."""
    names = []
    k = 0
    for s in range(n_shards):
        w = ShardWriter(root, f"{prefix}{s}", per_shard)
        for _ in range(per_shard):
            frames = np.stack([pattern(24, 32, (k + i) % 25) for i in range(T)])
            meta = {"start": 10.0 * k, "timestamps": [10.0 * k + i / 10 for i in range(T)], "id": k}
            w.add(f"clip{k:04d}", {"mp4": encode_mp4(frames, 10.0), "json": json.dumps(meta).encode()})
            k += 1
        names += [sh["name"] for sh in w.finish()]
    return [str(root / n) for n in names]


def epoch0(src):
    it = iter(src)
    out, clip = [], next(it)
    while src.epoch == 0:
        out.append(clip.source)
        clip = next(it)
    return out


def test_brace_patterns():
    assert expand_braces("d-{000..003}.tar") == ["d-000.tar", "d-001.tar", "d-002.tar", "d-003.tar"]
    assert expand_braces("{a,b}-{8..10}") == ["a-8", "a-9", "a-10", "b-8", "b-9", "b-10"]
    assert expand_braces("plain.tar") == ["plain.tar"]


def test_writer_is_atomic_and_samples_round_trip(tmp_path):
    w = ShardWriter(tmp_path, "x", 2)
    w.add("a", {"mp4": b"1", "json": b"{}"})
    names = [p.name for p in tmp_path.iterdir()]  # not visible as a shard yet, only as a temporary
    assert len(names) == 1 and names[0].startswith(".x-000000.tar.") and names[0].endswith(".tmp")
    w.add("b", {"mp4": b"22", "json": b"{}"})
    w.add("c", {"mp4": b"333"})
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names[1] == "x-000000.tar" and names[0].startswith(".x-000001.tar.") and names[0].endswith(".tmp")
    assert w.finish() == [{"name": "x-000000.tar", "clips": 2}, {"name": "x-000001.tar", "clips": 1}]
    got = [s for p in sorted(tmp_path.glob("*.tar")) for s in iter_samples(str(p))]
    assert [(s["__key__"], s["mp4"]) for s in got] == [("a", b"1"), ("b", b"22"), ("c", b"333")]


@pytest.mark.parametrize("n_shards,per_shard", [(5, 3), (2, 5)])  # split by shard / by sample index
def test_two_ranks_two_workers_disjoint_and_complete(tmp_path, n_shards, per_shard):
    make_shards(tmp_path, n_shards, per_shard)
    pat = str(tmp_path / ("data{0..%d}-000000.tar" % (n_shards - 1)))
    s = ClipSampling(length=T)
    got = [epoch0(ShardClipSource(pat, sampling=s, rank=r, world_size=2, worker=w, num_workers=2, shuffle_buffer=3))
           for r in range(2) for w in range(2)]
    flat = [x for g in got for x in g]
    assert len(flat) == len(set(flat)) == n_shards * per_shard
    assert all(g for g in got)
    assert {x.rsplit(":", 1)[1] for x in flat} == {f"clip{k:04d}" for k in range(n_shards * per_shard)}


def test_clip_content_epochs_and_exact_resume(tmp_path):
    make_shards(tmp_path, 3, 5)
    s = ClipSampling(length=4, max_side=16, random_start=True)
    src = ShardClipSource(str(tmp_path / "*.tar"), sampling=s, seed=5, shuffle_buffer=4)
    it = iter(src)
    first = [next(it) for _ in range(7)]
    c = first[0]
    meta_id = int(c.source.rsplit("clip", 1)[1])
    assert c.frames.shape == (4, 12, 16, 3)
    off = int(round((c.start - 10.0 * meta_id) * 10))  # random start within the 6 stored frames
    assert 0 <= off <= T - 4
    np.testing.assert_allclose(c.timestamps, 10.0 * meta_id + (off + np.arange(4)) / 10)
    full = np.stack([pattern(24, 32, (meta_id + off + i) % 25) for i in range(4)])
    small = np.stack([cv2.resize(f, (16, 12), interpolation=cv2.INTER_AREA) for f in full])
    assert np.abs(c.frames.astype(int) - small).mean() < 4.0

    state = src.state_dict()
    expected = [next(it) for _ in range(12)]  # crosses into epoch 1
    assert src.epoch == 1
    again = ShardClipSource(str(tmp_path / "*.tar"), sampling=s, seed=5, shuffle_buffer=4)
    again.load_state_dict(state)
    got = list(itertools.islice(iter(again), 12))
    for a, b in zip(expected, got):
        assert a.source == b.source and np.array_equal(a.frames, b.frames) and np.array_equal(a.timestamps, b.timestamps)
    ep0 = [x.source for x in first + expected[:8]]
    ep1 = [x.source for x in expected[8:]]
    assert sorted(ep0) == [f"{tmp_path}/data{k // 5}-000000.tar:clip{k:04d}" for k in range(15)]  # each once
    assert ep0[:4] != ep1  # reshuffled


def test_damaged_and_missing_shards(tmp_path):
    good = make_shards(tmp_path, 1, 4, prefix="good")[0]
    data = open(good, "rb").read()
    with tarfile.open(good) as tf:
        members = tf.getmembers()
    third = next(m for m in members if m.name.startswith("clip0002"))
    (tmp_path / "cut.tar").write_bytes(data[: third.offset + 100])  # inside clip0002's first header
    (tmp_path / "junk.tar").write_bytes(np.random.default_rng(0).bytes(5000))
    src = ShardClipSource([str(tmp_path / "cut.tar"), str(tmp_path / "junk.tar"), str(tmp_path / "nope.tar")],
                          sampling=ClipSampling(length=T))
    got = epoch0(src)
    assert sorted(g.rsplit(":", 1)[1] for g in got) == ["clip0000", "clip0001"]
    assert src.skips.total == 3
    reasons = {i["item"].rsplit("/", 1)[1]: i["reason"] for i in src.skips.items}
    assert reasons["nope.tar"] == "does not exist"
    assert reasons["cut.tar"].startswith("unreadable shard after 2 samples")
    assert reasons["junk.tar"].startswith("unreadable shard after 0 samples")
    c = ShardClipSource(str(tmp_path / "cut.tar"), sampling=ClipSampling(length=T))
    first = next(iter(c))
    assert [frame_id_of(f[..., 2].mean()) for f in first.frames] == [int(first.source[-4:]) + i for i in range(T)]

    with pytest.raises(ValueError, match="junk.tar"):
        next(iter(ShardClipSource(str(tmp_path / "junk.tar"))))
    with pytest.raises(ValueError, match="no tar shard in .*matches no file"):
        next(iter(ShardClipSource(str(tmp_path / "none-{0..3}.tar"))))
    with pytest.raises(ValueError, match="no usable clip"):  # every clip shorter than asked: fail, don't spin
        next(iter(ShardClipSource(str(tmp_path / "good0-000000.tar"), sampling=ClipSampling(length=50))))


def _child_reads(pattern_, q):
    clip = next(iter(ShardClipSource(pattern_, sampling=ClipSampling(length=T))))
    q.put(clip.frames.shape)


def test_decoding_in_a_forked_worker_does_not_hang(tmp_path):
    """DataLoader workers are forked; FFmpeg 8's swscale thread pool deadlocked a forked child
    whose parent had converted frames before (fixed by single-threaded conversion in av_io)."""
    import multiprocessing as mp

    make_shards(tmp_path, 1, 2)
    pat = str(tmp_path / "*.tar")
    next(iter(ShardClipSource(pat, sampling=ClipSampling(length=T))))  # the parent decodes first
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_child_reads, args=(pat, q))
    p.start()
    p.join(timeout=30)
    if p.is_alive():
        p.kill()
        pytest.fail("decoding in a forked child hung")
    assert p.exitcode == 0 and q.get(timeout=5) == (T, 24, 32, 3)


def _identity(x):
    return x


def test_dataloader_workers_take_their_own_slot(tmp_path):
    torch_data = pytest.importorskip("torch.utils.data")

    class Wrap(torch_data.IterableDataset):
        def __init__(self, src):
            self.src = src

        def __iter__(self):
            return iter(self.src)

    make_shards(tmp_path, 5, 3)
    src = ShardClipSource(str(tmp_path / "*.tar"), sampling=ClipSampling(length=T))
    loader = torch_data.DataLoader(Wrap(src), batch_size=None, num_workers=2, collate_fn=_identity)
    clips = list(itertools.islice(iter(loader), 12))  # workers alternate: 6 from each; worker 1 owns 6 samples
    names = [c.source.rsplit(":", 1)[1] for c in clips]
    assert len(set(names)) == 12
