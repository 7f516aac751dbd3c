"""Several ranks: DDP over gloo keeps teachers identical, FSDP resumes exactly, ranks read disjoint data."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from train_runs import TINY_OVERRIDES, cli_env, free_port, losses, torchrun

from bootstap.train.run import checkpointing as ckpt


def test_two_process_gloo_keeps_teachers_identical(tmp_path):
    run = tmp_path / "ddp"
    env = cli_env()
    res = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", f"--master_port={free_port()}",
                          "-m", "bootstap.cli", "train", *TINY_OVERRIDES, "trainer.steps=3", "data.batch_size=4",
                          f"hydra.run.dir={run}"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-4000:]
    meta = json.loads((ckpt.latest(run / "checkpoints") / "meta.json").read_text())
    assert meta["world_size"] == 2 and len(set(meta["teacher_digests"])) == 1


def test_ranks_read_disjoint_real_clips_through_the_batch_maker(tmp_path):
    """Both ranks get the same data seed; the source splits by reader index (fewer files than readers)."""
    from augment import AugmentConfig
    from bootstap.evaluation.viz import write_video
    from bootstap.train.feed.batches import BatchMaker
    from bootstap.train.train_config import DataConf

    frames = np.random.default_rng(0).integers(0, 255, (60, 32, 32, 3), dtype=np.uint8)
    write_video(tmp_path / "a.mp4", frames, fps=10)
    d = DataConf(real=[str(tmp_path / "a.mp4")], clip_len=4, num_queries=4, max_side=None)
    seen = []
    for rank in (0, 1):
        maker = BatchMaker(d, AugmentConfig(jpeg_p=0.0), (32, 32), n_real=1, n_syn=0, seed=d.seed, rank=rank, world=2)
        it = iter(maker.real)
        seen.append({(c.source, round(float(c.timestamps[0]), 3)) for c in (next(it) for _ in range(6))})
    assert seen[0] and seen[1] and not seen[0] & seen[1]


@pytest.mark.slow  # three 2-rank runs, ~50 s: the default suite keeps the gloo DDP run
def test_fsdp_two_ranks_resume_equals_uninterrupted_and_exports(tmp_path):
    from model.checkpoint import load_checkpoint

    common = [*TINY_OVERRIDES, "trainer.steps=4", "data.batch_size=4", "dist.fsdp=true",
              "trainer.checkpoint_every=100"]
    full, split = tmp_path / "full", tmp_path / "split"
    res = torchrun([*common, f"hydra.run.dir={full}"], tmp_path, free_port())
    assert res.returncode == 0, res.stderr[-4000:]
    assert torchrun([*common, "trainer.stop_after=2", f"hydra.run.dir={split}"], tmp_path, free_port()).returncode == 0
    res = torchrun([*common, f"hydra.run.dir={split}"], tmp_path, free_port())
    assert res.returncode == 0, res.stderr[-4000:]
    assert losses(split) == losses(full) and len(losses(full)) == 4
    assert load_checkpoint(full / "export" / "teacher.pt").config.width == 32


@pytest.mark.slow  # ~45 s; tests/test_elastic.py's 2-rank, 2-worker restart (slow too) checks the same identity
def test_two_ranks_with_two_workers_each_resume_equals_uninterrupted(tmp_path):
    """DDP over gloo, every rank a loader of 2 worker processes (data.num_workers=2): 2 + 2 steps == 4."""
    common = [*TINY_OVERRIDES, "trainer.steps=4", "data.batch_size=4", "data.real_ratio=0.5", "data.num_workers=2",
              "trainer.checkpoint_every=100"]
    full, split = tmp_path / "full", tmp_path / "split"
    res = torchrun([*common, f"hydra.run.dir={full}"], tmp_path, free_port())
    assert res.returncode == 0, res.stderr[-4000:]
    res = torchrun([*common, "trainer.stop_after=2", f"hydra.run.dir={split}"], tmp_path, free_port())
    assert res.returncode == 0, res.stderr[-4000:]
    res = torchrun([*common, f"hydra.run.dir={split}"], tmp_path, free_port())
    assert res.returncode == 0, res.stderr[-4000:]
    assert losses(split) == losses(full) and len(losses(full)) == 4
    data = [ckpt.load(ckpt.latest(run / "checkpoints"))["data"] for run in (full, split)]
    assert data[0] == data[1] and [d["num_workers"] for d in data[0]] == [2, 2]  # per rank, equal at the end
