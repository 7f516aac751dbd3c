"""A hard kill (SIGKILL) at the worst moments, then a restart: the run ends as if never interrupted.

A real `bootstap train` subprocess kills itself at a named point (`BOOTSTAP_KILL_AT`, see
`bootstap.runtime.faults`) and is started again on the same `hydra.run.dir`. Afterwards the
losses equal an uninterrupted run's, `metrics.jsonl` has one row per step, no temp / trash
file is left, at most `keep_last` checkpoints remain and the export is complete (marker).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest
import torch
from train_runs import REPO, TINY_OVERRIDES, cli_env, losses, rows, run_cli

from bootstap.train.run import checkpointing as ckpt
from model.checkpoint import EXPORT_FILES, EXPORT_MARKER, load_checkpoint

STEPS, EVERY, KEEP = 6, 2, 2
COMMON = [*TINY_OVERRIDES, f"trainer.steps={STEPS}", f"trainer.checkpoint_every={EVERY}",
          f"trainer.keep_last={KEEP}", "logging.log_every=1"]


def _train(run, **env):
    return run_cli(["train", *COMMON, f"hydra.run.dir={run}"], cwd=run.parent, **env)


def _leftovers(run):
    return sorted(str(p.relative_to(run)) for p in run.rglob("*")
                  if p.name.endswith(".tmp") or p.name.startswith((".tmp-", ".trash-")))


def _steps(run):
    return [s for s, _ in ckpt.complete_checkpoints(run / "checkpoints")]


def _tmp_dirs(run, marked):
    return [p for p in (run / "checkpoints").glob(".tmp-step-*") if (p / ckpt.MARKER).is_file() == marked]


# point -> what the killed process must have left (proof that it died where the name says)
POINTS = {
    "logged:3": lambda run: [r["step"] for r in rows(run)] == [1, 2, 3] and _steps(run) == [2],
    "ckpt_before_marker:4": lambda run: len(_tmp_dirs(run, marked=False)) == 1 and _steps(run) == [2],
    "ckpt_before_rename:4": lambda run: len(_tmp_dirs(run, marked=True)) == 1 and _steps(run) == [2],
    "ckpt_before_prune:6": lambda run: _steps(run) == [2, 4, 6],
    **{f"export:{name}": (lambda name: lambda run: any((run / "export").glob(f".{name}.*.tmp"))
                          and not (run / "export" / EXPORT_MARKER).exists())(name) for name in EXPORT_FILES},
}
DEFAULT = ("ckpt_before_prune:6",)  # of the three traces of issue 18 (with logged:3, export:teacher_ckpt.npz), the
# one in the default suite; every point runs with -m slow


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    run = tmp_path_factory.mktemp("uninterrupted") / "run"
    res = _train(run)
    assert res.returncode == 0, res.stderr[-3000:]
    return run


def assert_as_if_uninterrupted(run, reference):
    train_rows = [r for r in rows(run) if "loss" in r]
    assert [r["step"] for r in train_rows] == list(range(1, STEPS + 1))  # one row per step
    assert losses(run) == losses(reference)  # identical floats
    assert _leftovers(run) == []
    assert _steps(run) == [STEPS - EVERY, STEPS]  # keep_last
    marker = json.loads((run / "export" / EXPORT_MARKER).read_text())
    assert marker["meta"]["steps"] == STEPS and set(marker["bytes"]) >= set(EXPORT_FILES)
    for name in EXPORT_FILES:
        got, ref = load_checkpoint(run / "export" / name).state_dict(), load_checkpoint(reference / "export" / name).state_dict()
        assert all(torch.equal(got[k], ref[k]) for k in ref), name


@pytest.mark.parametrize("point", [p if p in DEFAULT else pytest.param(p, marks=pytest.mark.slow) for p in POINTS])
def test_kill_at_a_point_then_restart_equals_uninterrupted(tmp_path, reference, point):
    run = tmp_path / "run"
    killed = _train(run, BOOTSTAP_KILL_AT=point)
    assert killed.returncode == -signal.SIGKILL, killed.stderr[-3000:]
    assert POINTS[point](run), (point, _leftovers(run), _steps(run))
    res = _train(run)
    assert res.returncode == 0, res.stderr[-3000:]
    assert_as_if_uninterrupted(run, reference)


@pytest.mark.slow
def test_killed_at_every_point_in_turn_then_restarted(tmp_path, reference):
    """One run directory, killed at each point in order; each restart clears the previous kill's traces."""
    run = tmp_path / "run"
    for point, left in POINTS.items():
        killed = _train(run, BOOTSTAP_KILL_AT=point)
        assert killed.returncode == -signal.SIGKILL, (point, killed.stderr[-3000:])
        assert left(run), (point, _leftovers(run), _steps(run))
        assert len(_leftovers(run)) <= 1, (point, _leftovers(run))  # this kill's trace only
    res = _train(run)
    assert res.returncode == 0, res.stderr[-3000:]
    assert_as_if_uninterrupted(run, reference)


def test_kill_point_fires_only_where_named(tmp_path):
    code = ("from bootstap.runtime.faults import kill_point\n"
            "kill_point('logged', 2); kill_point('export', 'a.pt'); print('alive', flush=True)\n"
            "kill_point('export', 'b.pt'); print('not reached')\n")
    res = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=cli_env(BOOTSTAP_KILL_AT="export:b.pt"),
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == -signal.SIGKILL and res.stdout == "alive\n"


def test_start_removes_leftovers_and_prunes(tmp_path):
    from bootstap.train.run.loop import clean_run_dir

    run = tmp_path / "run"
    root = run / "checkpoints"
    for step in (2, 4, 6):
        ckpt.save(root, step, {"x": torch.zeros(1)}, "", {}, keep=10)
    junk = [root / ".tmp-step-0000008-123", root / ".trash-step-0000004-123"]
    for d in junk:
        d.mkdir()
        (d / "state.pt").write_bytes(b"partial")
    files = [run / "export" / ".teacher.pt.abc123.tmp", root / "best" / ".teacher.pt.x.tmp",
             run / ".metrics.jsonl.y.tmp"]
    for f in files:
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_bytes(b"partial")
    (run / "export" / "teacher.pt").write_bytes(b"kept")
    clean_run_dir(run, keep=2)
    assert _leftovers(run) == [] and _steps(run) == [4, 6]
    assert (run / "export" / "teacher.pt").read_bytes() == b"kept"


def test_resumed_logger_drops_rows_and_events_after_the_checkpoint(tmp_path):
    from bootstap.runtime.metric_log import MetricLogger

    def log(logger, steps):
        for s in steps:
            logger.log(s, {"loss": float(s)}, 0.1, 0.0, 1)
        logger.close()

    log(MetricLogger(tmp_path, 6, tensorboard=True), range(1, 6))  # killed after step 5 ...
    with open(tmp_path / "metrics.jsonl", "a") as f:
        f.write('{"step": 6, "lo')  # ... in the middle of a row
    log(MetricLogger(tmp_path, 6, tensorboard=True, resume_step=3), range(4, 7))  # resumed from step 3
    assert [(r["step"], r["loss"]) for r in rows(tmp_path)] == [(s, float(s)) for s in range(1, 7)]
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(tmp_path / "tensorboard"))
    acc.Reload()
    assert [e.step for e in acc.Scalars("loss")] == list(range(1, 7))
