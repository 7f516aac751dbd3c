"""Elastic restarts and preemption of a 2-rank gloo run under torchrun (issue 24 §3).

* A rank SIGKILLed mid-run (`BOOTSTAP_KILL_AT=logged:3` with `BOOTSTAP_KILL_RANK=1`: rank 1 dies right
  after logging step 3, in the first attempt only) under `--max-restarts=1`: the agent restarts the
  group, both ranks resume from the checkpoint of step 2, and the run ends exactly as an uninterrupted
  one (losses, every deterministic metrics column, the export tensors), with `data.num_workers` 0 and 2.
* SIGTERM to every process at once, as SLURM does on preemption (the torchrun agent, both ranks and their
  DataLoader workers): every rank saves the same step, one complete checkpoint, and the next start resumes
  from it and ends as an uninterrupted run.
* USR2 with a handler already installed for it (submitit's requeue): the step is saved first, then that
  handler runs.

Every torchrun of 2 ranks takes 15-60 s here, so these are `slow`; the fault hook and the USR2 hand-over have
fast tests.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from train_runs import REPO, TINY_OVERRIDES, cli_env, rows, wait_for_rows

from bootstap.train.run import checkpointing as ckpt
from model.checkpoint import EXPORT_FILES, EXPORT_MARKER, load_checkpoint

STEPS, EVERY = 6, 2
COMMON = [*TINY_OVERRIDES, f"trainer.steps={STEPS}", f"trainer.checkpoint_every={EVERY}", "data.batch_size=4",
          "data.real_ratio=0.5", "logging.log_every=1"]
WALL = ("step_time", "data_time", "clips_per_s", "time")  # wall-clock columns: the rest must be identical
KILL = {"BOOTSTAP_KILL_AT": "logged:3", "BOOTSTAP_KILL_RANK": "1"}


def torchrun_cmd(args: list[str]) -> list[str]:
    """Two gloo ranks; `--standalone` binds its rendezvous to a free port, so runs can overlap."""
    return [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2", "--max-restarts=1", "--standalone",
            "-m", "bootstap.cli", "train", *args]


def elastic(args: list[str], cwd: Path, timeout: float = 600, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run(torchrun_cmd(args), cwd=cwd, env=cli_env(LOGLEVEL="INFO", **env), capture_output=True,
                          text=True, timeout=timeout)


def deterministic_rows(run: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in WALL} for r in rows(run)]


def assert_same_export(run: Path, reference: Path) -> None:
    marker = (run / "export" / EXPORT_MARKER).read_text()
    assert f'"steps": {STEPS}' in marker
    for name in EXPORT_FILES:
        got = load_checkpoint(run / "export" / name).state_dict()
        ref = load_checkpoint(reference / "export" / name).state_dict()
        assert got.keys() == ref.keys() and all(torch.equal(got[k], ref[k]) for k in ref), name


_REFERENCES: dict[int, Path] = {}


def reference(tmp_path_factory, num_workers: int) -> Path:
    """The uninterrupted 2-rank run of COMMON with `num_workers` (made once per module)."""
    if num_workers not in _REFERENCES:
        run = tmp_path_factory.mktemp(f"uninterrupted-{num_workers}") / "run"
        res = elastic([*COMMON, f"data.num_workers={num_workers}", f"hydra.run.dir={run}"], run.parent)
        assert res.returncode == 0, res.stderr[-4000:]
        assert [r["step"] for r in rows(run)] == list(range(1, STEPS + 1))
        _REFERENCES[num_workers] = run
    return _REFERENCES[num_workers]


def test_kill_point_fires_only_on_the_named_rank_and_first_attempt(tmp_path):
    """`BOOTSTAP_KILL_RANK` picks the rank by `RANK`; a group the elastic agent restarted never fires."""
    code = "from bootstap.runtime.faults import kill_point\nkill_point('logged', 3); print('alive', flush=True)\n"

    def run(**env):
        return subprocess.run([sys.executable, "-c", code], cwd=REPO, env=cli_env(**KILL, **env), capture_output=True,
                              text=True, timeout=60)

    assert run(RANK="0").stdout == "alive\n"
    killed = run(RANK="1", TORCHELASTIC_RESTART_COUNT="0")
    assert killed.returncode == -signal.SIGKILL and "killing process" in killed.stderr and "(rank 1)" in killed.stderr
    assert run(RANK="1", TORCHELASTIC_RESTART_COUNT="1").stdout == "alive\n"


@pytest.mark.slow
@pytest.mark.parametrize("num_workers", [0, 2])
def test_a_rank_killed_mid_run_is_restarted_and_ends_as_uninterrupted(tmp_path, tmp_path_factory, num_workers):
    ref = reference(tmp_path_factory, num_workers)
    run = tmp_path / "run"
    res = elastic([*COMMON, f"data.num_workers={num_workers}", f"hydra.run.dir={run}"], tmp_path, **KILL)
    out = res.stdout + res.stderr
    assert res.returncode == 0, out[-6000:]
    assert out.count("BOOTSTAP_KILL_AT=logged:3: killing process") == 1 and "(rank 1)" in out
    assert "attempts left; will restart worker group" in out, out[-4000:]  # the agent's line (LOGLEVEL=INFO)
    assert out.count(f"resumed from {run / 'checkpoints' / 'step-0000002'} (step 2)") == 2, out[-4000:]  # both ranks
    assert "metrics.jsonl: dropped 1 row(s) logged after step 2" in out  # step 3, logged before the kill, is redone
    assert deterministic_rows(run) == deterministic_rows(ref)
    assert [r["step"] for r in rows(run)] == list(range(1, STEPS + 1))
    assert_same_export(run, ref)
    assert [s for s, _ in ckpt.complete_checkpoints(run / "checkpoints")] == [4, 6]  # keep_last 2


def descendants(pid: int) -> list[int]:
    """Every process below `pid` (the ranks run in sessions of their own, so killpg does not reach them)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                ppid = int(Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry))
    out, todo = [], list(children.get(pid, []))
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(children.get(p, []))
    return out


@pytest.mark.slow
def test_sigterm_to_every_process_saves_one_checkpoint_and_the_next_start_resumes(tmp_path, tmp_path_factory):
    """Preemption: SIGTERM reaches the agent, both ranks and their workers at once. Every rank stops after the
    same step and saves it (one checkpoint, the only one: checkpoint_every is past the end); each rank exits 0
    without a traceback; a new torchrun on the same run folder resumes there and ends as uninterrupted."""
    steps = 60  # long enough that the signal lands mid-run
    common = [*TINY_OVERRIDES, f"trainer.steps={steps}", "trainer.checkpoint_every=1000", "data.batch_size=4",
              "data.real_ratio=0.5", "logging.log_every=1", "data.num_workers=2"]
    run, logs = tmp_path / "run", tmp_path / "logs"
    cmd = torchrun_cmd([*common, f"hydra.run.dir={run}"])
    cmd[4:4] = [f"--log-dir={logs}", "--redirects=3"]  # each rank's output in a file of its own
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=cli_env(LOGLEVEL="INFO"), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    started = wait_for_rows(run, 3, timeout=600)
    tree = descendants(proc.pid)
    if not started:
        for pid in (proc.pid, *tree):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        pytest.fail("the run logged no 3 steps in 600 s: not signalled")
    os.killpg(proc.pid, signal.SIGTERM)  # the agent (and anything left in its group)
    for pid in tree:  # both ranks and their DataLoader workers, as slurmstepd signals every task
        try:
            os.kill(pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
    agent_out, _ = proc.communicate(timeout=300)
    rank_out = {r: "".join(f.read_text() for f in sorted(logs.rglob(f"attempt_0/{r}/std*.log"))) for r in (0, 1)}
    saved = [int(line.split("saved step ")[1].split(",")[0]) for r in (0, 1) for line in rank_out[r].splitlines()
             if "received: saved step" in line]
    assert len(saved) == 2 and saved[0] == saved[1], (saved, rank_out[0][-3000:], agent_out[-3000:])
    assert "SIGTERM received: saved step" in rank_out[0] + rank_out[1]
    step = saved[0]
    assert 3 <= step < steps, step
    for r in (0, 1):
        assert "Traceback" not in rank_out[r], rank_out[r][-4000:]
    assert "will restart worker group" not in agent_out  # a preempted group is not restarted
    assert [s for s, _ in ckpt.complete_checkpoints(run / "checkpoints")] == [step]
    assert not list((run / "checkpoints").glob(".tmp-*")) and not (run / "export").exists()
    state = ckpt.load(ckpt.latest(run / "checkpoints"))
    assert state["counters"]["step"] == step and len(state["data"]) == 2  # loadable, one data state per rank
    assert [r["step"] for r in rows(run)] == list(range(1, step + 1))
    assert proc.returncode == 1 and "got signal: 15" in agent_out  # torchrun's own exit on a signal (README)

    res = elastic([*common, f"hydra.run.dir={run}"], tmp_path)
    assert res.returncode == 0, res.stderr[-4000:]
    assert f"resumed from {run / 'checkpoints' / f'step-{step:07d}'} (step {step})" in res.stdout + res.stderr
    ref = tmp_path_factory.mktemp("sigterm-reference") / "run"
    res = elastic([*common, f"hydra.run.dir={ref}"], ref.parent)
    assert res.returncode == 0, res.stderr[-4000:]
    assert deterministic_rows(run) == deterministic_rows(ref)
    for name in EXPORT_FILES:
        got, want = (load_checkpoint(r / "export" / name).state_dict() for r in (run, ref))
        assert got.keys() == want.keys() and all(torch.equal(got[k], want[k]) for k in want), name


REQUEUE = """
import signal, sys
from pathlib import Path

run = Path(sys.argv[1])


def requeue(signum, frame):  # stands in for submitit's USR2 handler: requeue the job, then exit
    from bootstap.train.run import checkpointing as ckpt

    latest = ckpt.latest(run / "checkpoints")
    print("requeue after", latest.name if latest else None, flush=True)
    sys.exit(17)


signal.signal(signal.SIGUSR2, requeue)
from bootstap.cli import main

sys.exit(main(["train", *sys.argv[2:]]))
"""


def test_stop_takes_usr2_over_only_from_an_installed_handler_and_hands_it_back():
    """In-process: USR2 sets the stop flag instead of running the displaced handler; `after_save` runs it;
    `close` restores every handler. Without a Python handler for USR2 the trainer leaves USR2 alone."""
    from bootstap.train.run.loop import _Stop

    calls = []
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2)}
    try:
        signal.signal(signal.SIGUSR2, lambda signum, frame: calls.append(signum))
        handler = signal.getsignal(signal.SIGUSR2)
        stop = _Stop()
        os.kill(os.getpid(), signal.SIGUSR2)
        assert stop.requested == "SIGUSR2" and calls == []  # saved first: nothing handed over yet
        stop.after_save()
        assert calls == [signal.SIGUSR2]
        stop.close()
        assert signal.getsignal(signal.SIGUSR2) is handler
        assert signal.getsignal(signal.SIGTERM) == before[signal.SIGTERM]

        signal.signal(signal.SIGUSR2, signal.SIG_DFL)
        stop = _Stop()
        assert signal.getsignal(signal.SIGUSR2) == signal.SIG_DFL  # no handler to hand over to: not taken
        os.kill(os.getpid(), signal.SIGUSR1)
        assert stop.requested == "SIGUSR1"
        stop.after_save()  # only USR2 is handed over
        stop.close()
    finally:
        for sig, h in before.items():
            signal.signal(sig, h)


@pytest.mark.slow
def test_usr2_under_a_requeue_handler_saves_first_then_hands_over(tmp_path):
    """The Hydra submitit launcher's USR2 (signal_delay_s before the time limit) requeues and exits at once:
    the trainer saves the step in progress first, then calls the handler it displaced."""
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-c", REQUEUE, str(run), *TINY_OVERRIDES, "trainer.steps=500",
                             "trainer.checkpoint_every=1000", "logging.log_every=1", f"hydra.run.dir={run}"],
                            cwd=tmp_path, env=cli_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    wait_for_rows(run, 2, timeout=300)
    proc.send_signal(signal.SIGUSR2)
    out, _ = proc.communicate(timeout=300)
    assert proc.returncode == 17, out[-3000:]
    step = rows(run)[-1]["step"]
    assert f"SIGUSR2 received: saved step {step}, exiting" in out, out[-3000:]
    assert f"requeue after step-{step:07d}" in out, out[-3000:]  # the handler ran after the save
    assert "Traceback" not in out and step < 500
    assert [s for s, _ in ckpt.complete_checkpoints(run / "checkpoints")] == [step]
