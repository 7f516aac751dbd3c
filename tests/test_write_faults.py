"""Faults of the surroundings while writing (issue 24 §4): a checkpoint folder being pruned never looks
complete without its state, and a write that fails (a file-size limit) is one line, exit 2, with the
previous checkpoint intact and no temp file left."""

from __future__ import annotations

import resource
import shutil
import signal

import torch
from train_runs import TINY_OVERRIDES, rows, run_cli

from bootstap.train.run import checkpointing as ckpt


def test_a_pruned_folder_loses_its_marker_before_its_state(tmp_path, monkeypatch):
    """prune removes a checkpoint folder; killed part-way, the folder must not still look complete (a marker
    but no state.pt: 1 of 30 SIGKILL trials did that). The folder is renamed out of the step-* names first."""
    root = tmp_path / "checkpoints"
    for step in (2, 4, 6):
        ckpt.save(root, step, {"x": torch.zeros(1)}, "", {}, keep=10)
    real_rmtree = shutil.rmtree

    def killed_half_way(path, *a, **k):  # deletes state.pt, then the process "dies"
        (path / "state.pt").unlink()
        raise KeyboardInterrupt("killed")

    monkeypatch.setattr(shutil, "rmtree", killed_half_way)
    try:
        ckpt.prune(root, keep=2)
    except KeyboardInterrupt:
        pass
    monkeypatch.setattr(shutil, "rmtree", real_rmtree)
    for _, path in ckpt.complete_checkpoints(root):
        assert (path / "state.pt").is_file(), f"{path.name} has its marker but no state.pt"
    assert [s for s, _ in ckpt.complete_checkpoints(root)] == [4, 6]
    ckpt.clean(root)  # the next start removes what is left of it
    assert sorted(p.name for p in root.iterdir()) == ["step-0000004", "step-0000006"]


def _limit_file_size(limit: int):
    def apply():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # the write fails with EFBIG instead of killing
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


def test_a_checkpoint_write_that_fails_is_one_line_and_keeps_the_previous_one(tmp_path):
    run = tmp_path / "run"
    first = run_cli(["train", *TINY_OVERRIDES, "trainer.steps=2", "trainer.checkpoint_every=1",
                     f"hydra.run.dir={run}"], cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    state = (run / "checkpoints" / "step-0000002" / "state.pt").stat().st_size
    import subprocess
    import sys

    from train_runs import cli_env

    res = subprocess.run([sys.executable, "-m", "bootstap.cli", "train", *TINY_OVERRIDES, "trainer.steps=4",
                          "trainer.checkpoint_every=1", f"hydra.run.dir={run}"], cwd=tmp_path, env=cli_env(),
                         capture_output=True, text=True, timeout=300, preexec_fn=_limit_file_size(state // 2))
    assert res.returncode == 2, res.stderr[-3000:]
    errors = [line for line in res.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1 and "Traceback" not in res.stderr, res.stderr[-3000:]
    assert "state.pt" in errors[0] and "File too large" in errors[0], errors[0]
    steps = [s for s, _ in ckpt.complete_checkpoints(run / "checkpoints")]
    assert steps and steps[-1] == 2  # the previous checkpoint is the newest complete one, and it loads
    ckpt.load(run / "checkpoints" / "step-0000002")
    assert not [p for p in run.rglob("*") if p.name.startswith((".tmp-", ".trash-")) or p.name.endswith(".tmp")]
    assert [r["step"] for r in rows(run) if "loss" in r][-1] >= 2


def _loop_folder(tmp_path):
    from media_files import write_mp4
    import numpy as np

    d = tmp_path / "videos"
    d.mkdir()
    rng = np.random.default_rng(0)
    base = (rng.random((48, 64, 3)) * 255).astype(np.uint8)
    write_mp4(d / "good.mp4", [np.roll(base, i, axis=1) for i in range(12)], fps=10)
    (d / "a.mp4").symlink_to(d / "b.mp4")
    (d / "b.mp4").symlink_to(d / "a.mp4")
    return d


def test_a_symlink_loop_is_one_line_and_the_good_inputs_beside_it_are_read(tmp_path):
    from bootstap.data.core.inputs import InputError, classify_lenient, classify_one

    d = _loop_folder(tmp_path)
    found, skipped = classify_lenient([str(d)])
    assert [p.path for p in found] == [str(d / "good.mp4")]
    assert sorted((e.spec, e.reason) for e in skipped) == [(str(d / "a.mp4"), "is a symbolic-link loop"),
                                                           (str(d / "b.mp4"), "is a symbolic-link loop")]
    try:
        classify_one(str(d / "a.mp4"))
    except InputError as e:
        assert str(e).endswith("a.mp4 is a symbolic-link loop")
    else:
        raise AssertionError("a looping link given by name must be refused")


def test_ingest_and_train_read_past_a_symlink_loop(tmp_path):
    import json

    d = _loop_folder(tmp_path)
    out = tmp_path / "shards"
    res = run_cli(["ingest", str(d), "--out", str(out), "--clip-len", "4", "--workers", "1"], cwd=tmp_path)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr[-2000:]
    said = [line for line in res.stderr.splitlines() if "symbolic-link loop" in line]
    assert len(said) == 2 and any("a.mp4" in line for line in said), res.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert [k.rsplit("/", 1)[-1] for k in manifest["inputs"]] == ["good.mp4"] and manifest["total_clips"] > 0
    run = tmp_path / "run"
    res = run_cli(["train", *TINY_OVERRIDES, f"data.real=[{d}]", f"hydra.run.dir={run}"], cwd=tmp_path)
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr[-2000:]
    assert "a.mp4: is a symbolic-link loop" in res.stdout + res.stderr
    assert [r["step"] for r in rows(run) if "loss" in r] == [1, 2]


def test_an_atomic_file_whose_close_fails_again_leaves_no_temp_file(tmp_path):
    """A write that fails leaves bytes in the buffer; abort's close flushes them into the same failing file
    system and raises again. The temporary file must still go, and the error stay one `WriteFailed`."""
    import pytest

    from model.files import AtomicFile, WriteFailed

    f = AtomicFile(tmp_path / "x.bin")

    class FailingFile:  # buffered bytes that cannot be flushed: every write and close fails like a full disk
        closed = False

        def write(self, data):
            raise OSError(28, "No space left on device")

        def close(self):
            self.closed = True
            raise OSError(28, "No space left on device")

    real = f.file
    f.file = FailingFile()
    with pytest.raises(WriteFailed, match="x.bin.*No space left on device"):
        f.write(b"abc")
    real.close()
    assert list(tmp_path.iterdir()) == []


_EXPORT_UNDER_A_LIMIT = """
import resource, signal, sys
from model import TAPNext
from model.checkpoint import export_all
from model.files import WriteFailed
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
limit = int(sys.argv[2])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
model = TAPNext(image_size=(32, 32), width=32, num_heads=2, lru_width=32, depth=1)
try:
    export_all(model, sys.argv[1], {"step": 2})
except WriteFailed as e:
    print(e)
    sys.exit(2)
"""


def test_an_export_write_that_fails_names_the_file_and_never_looks_complete(tmp_path):
    """An export that fails part-way (a file-size limit below the largest export file) is one WriteFailed line
    naming the file; the folder has no COMPLETE marker (the previous one is removed first), so nothing loads a
    half-written export as a finished one, and no temporary file is left."""
    import subprocess
    import sys

    from train_runs import cli_env

    from model import TAPNext
    from model.checkpoint import EXPORT_MARKER, export_all

    out = tmp_path / "export"
    export_all(TAPNext(image_size=(32, 32), width=32, num_heads=2, lru_width=32, depth=1), out, {"step": 1})
    sizes = sorted(p.stat().st_size for p in out.iterdir() if p.name != EXPORT_MARKER)
    limit = sizes[-1] // 2  # the largest file cannot be written, smaller ones can
    res = subprocess.run([sys.executable, "-c", _EXPORT_UNDER_A_LIMIT, str(out), str(limit)], env=cli_env(),
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr[-2000:]
    lines = res.stdout.strip().splitlines()
    assert len(lines) == 1 and "File too large" in lines[0] and str(out) in lines[0], res.stdout
    assert not (out / EXPORT_MARKER).exists()
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []
