"""Run checkpoints and resuming: the CLI smoke run, exact resume, crash-safe saves, SIGTERM."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch
from train_runs import TINY_OVERRIDES, cli_env, losses, run_cli, wait_for_rows

from bootstap.train.run import checkpointing as ckpt


def test_two_step_cpu_smoke_through_the_cli(tmp_path):
    run = tmp_path / "run"
    res = run_cli(["train", *TINY_OVERRIDES, f"hydra.run.dir={run}"], cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2]
    for key in ("loss", "syn/loss", "real/loss", "lr", "momentum", "keep_rate", "clips_per_s", "data_time"):
        assert key in rows[0], key
    assert ckpt.latest(run / "checkpoints").name == "step-0000002"
    assert (run / "config.yaml").is_file()
    from model.checkpoint import load_checkpoint

    for name in ("teacher.pt", "teacher_ckpt.npz", "teacher_torch.pt"):
        assert load_checkpoint(run / "export" / name).config.width == 32


@pytest.mark.parametrize("prefetch", [0, 2])
def test_stop_and_resume_equals_uninterrupted(tmp_path, prefetch):
    """3 steps + resume == 6 uninterrupted steps (the prefetching thread changes nothing)."""
    common = [*TINY_OVERRIDES, "trainer.steps=6", "trainer.checkpoint_every=100", "data.real_ratio=0.5"]
    full, split = tmp_path / "full", tmp_path / "split"
    assert run_cli(["train", *common, f"hydra.run.dir={full}"], tmp_path).returncode == 0
    common.append(f"data.prefetch={prefetch}")
    first = run_cli(["train", *common, "trainer.stop_after=3", f"hydra.run.dir={split}"], tmp_path)
    assert first.returncode == 0, first.stderr[-3000:]
    assert len(losses(split)) == 3
    second = run_cli(["train", *common, f"hydra.run.dir={split}"], tmp_path)
    assert second.returncode == 0, second.stderr[-3000:]
    assert "resumed from" in second.stdout + second.stderr
    assert losses(split) == losses(full)  # identical floats, not approximately


def test_crash_in_the_middle_of_a_save_keeps_the_previous(tmp_path, monkeypatch):
    root = tmp_path / "checkpoints"
    ckpt.save(root, 1, {"x": torch.ones(3)}, "a: 1\n", {"step": 1})
    real_save = torch.save

    def crashing_save(obj, f, *a, **k):
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", crashing_save)
    with pytest.raises(OSError, match="disk full"):
        ckpt.save(root, 2, {"x": torch.zeros(3)}, "a: 2\n", {"step": 2})
    monkeypatch.setattr(torch, "save", real_save)
    assert ckpt.latest(root).name == "step-0000001"
    assert torch.equal(ckpt.load(ckpt.latest(root))["x"], torch.ones(3))
    half = root / "step-0000003"
    half.mkdir()
    (half / "state.pt").write_bytes(b"junk")  # no marker: never selected
    assert ckpt.latest(root).name == "step-0000001"
    for step in (4, 5, 6):
        ckpt.save(root, step, {"x": torch.full((1,), step)}, "", {}, keep=2)
    assert [s for s, _ in ckpt.complete_checkpoints(root)] == [5, 6]


def test_evaluation_hook_panels_and_best_checkpoint(tmp_path):
    run = tmp_path / "run"
    res = run_cli(["train", *TINY_OVERRIDES, "eval.every=1", "eval.labeled=generator", "eval.num_videos=1",
                    "eval.best_metric=eval/labeled/average_jaccard", "logging.panel_every=2",
                    f"hydra.run.dir={run}"], cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    evals = [r for r in rows if "eval/labeled/average_jaccard" in r]
    assert [r["step"] for r in evals] == [1, 2]
    assert all(0.0 <= r["eval/labeled/average_jaccard"] <= 1.0 for r in evals)
    from model.checkpoint import read_metadata

    best = read_metadata(run / "checkpoints" / "best" / "teacher.pt")
    assert best["eval/labeled/average_jaccard"] == max(r["eval/labeled/average_jaccard"] for r in evals)
    assert (run / "panels" / "step-0000002.png").is_file()


@pytest.mark.slow  # the default suite sends SIGTERM to a whole process group with workers (test_workers)
def test_sigterm_saves_a_checkpoint_and_exits_cleanly(tmp_path):
    import signal

    run = tmp_path / "run"
    env = cli_env()
    proc = subprocess.Popen([sys.executable, "-m", "bootstap.cli", "train", *TINY_OVERRIDES, "trainer.steps=500",
                             "trainer.checkpoint_every=1000", f"hydra.run.dir={run}"], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wait_for_rows(run, 2, timeout=120, poll=0.2)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 0, out[-3000:]
    assert "SIGTERM received" in out
    steps = [json.loads(line)["step"] for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert ckpt.latest(run / "checkpoints").name == f"step-{steps[-1]:07d}"
