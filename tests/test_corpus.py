"""Issue 16: every damaged input through every command that takes it (tests/corpus.py).

A bad input costs exactly its bad part, says so in one line naming the file (and the topic or the
clip), and the good video beside it still flows: its clips are in the ingest manifest and in
eval-unlabeled's metrics, and training takes its steps on it. Each cell is one test id
(``kind-command``); the matrix runs once per session, in this process (tests/corpus_cells.py; its train
column, 14 training runs, with ``-m slow``),
and the same cells are the table of docs/reliability.md (scripts/reliability_table.py).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from corpus import COMMANDS, make_corpus
from corpus_cells import TRACEBACK, check_cell, reason_lines, run_matrix

REPO = Path(__file__).resolve().parents[1]


def _ids() -> list[tuple[str, str]]:
    import tempfile

    with tempfile.TemporaryDirectory() as d:  # the case list does not depend on where it is written
        return [(c.kind, cmd) for c in make_corpus(d) for cmd in COMMANDS if cmd in c.expect]


CELLS = _ids()


def _run(tmp_path_factory, name: str, commands):
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        root = tmp_path_factory.mktemp(name)
        cases = {c.kind: c for c in make_corpus(root / "in")}
        return cases, run_matrix(list(cases.values()), root / "in" / "good.mp4", root / "work", commands)
    finally:
        torch.set_num_threads(before)


@pytest.fixture(scope="session")
def matrix(tmp_path_factory):
    return _run(tmp_path_factory, "corpus", [c for c in COMMANDS if c != "train"])


@pytest.fixture(scope="session")
def train_matrix(tmp_path_factory):
    return _run(tmp_path_factory, "corpus_train", ["train"])


FAST_CELLS = [(k, c) for k, c in CELLS if c != "train"]
TRAIN_CELLS = [(k, c) for k, c in CELLS if c == "train"]


@pytest.mark.parametrize("kind, cmd", FAST_CELLS, ids=[f"{k}-{c}" for k, c in FAST_CELLS])
def test_cell(matrix, kind, cmd):
    cases, cells = matrix
    problems = check_cell(cases[kind], cmd, cells[kind, cmd])
    assert not problems, "; ".join(problems) + f" | lines naming it: {cells[kind, cmd].lines[:3]}"


@pytest.mark.slow  # 14 training runs, 25-55 s; training past bad inputs is also in test_short_inputs, test_write_faults,
# test_stalls and test_workers by default
@pytest.mark.parametrize("kind, cmd", TRAIN_CELLS, ids=[f"{k}-{c}" for k, c in TRAIN_CELLS])
def test_train_cell(train_matrix, kind, cmd):
    cases, cells = train_matrix
    problems = check_cell(cases[kind], cmd, cells[kind, cmd])
    assert not problems, "; ".join(problems) + f" | lines naming it: {cells[kind, cmd].lines[:3]}"


def test_every_kind_of_the_issue_is_in_the_corpus(tmp_path):
    kinds = {c.kind for c in make_corpus(tmp_path)}
    for group in ("mp4", "mcap", "tar"):
        for k in ("zero-byte", "truncated early", "truncated late", "random bytes", "wrong extension", "text as media"):
            assert any(x.startswith(f"{group}: {k}") for x in kinds), (group, k)
    for k in ("mcap: no camera topic", "mcap: corrupt JPEG, first frame", "mcap: corrupt JPEG, one in the middle",
              "mcap: corrupt JPEGs, several", "mcap: unknown image encoding", "mcap: data length not width x height",
              "mcap: huge declared dimensions", "mcap: no index or summary", "mcap: H.264 starting on a P-frame",
              "mp4: too short a recording", "frames: a corrupt image", "frames: an empty folder", "frames: a symlink loop",
              "tar: a corrupt member", "tar: a bad JSON sidecar", "tapvid: NaN points", "tapvid: pixel coordinates",
              "tapvid: missing keys"):
        assert any(x.startswith(k) for x in kinds), k
    sizes = [p.stat().st_size for p in tmp_path.rglob("*") if p.is_file() and not p.is_symlink()]
    assert max(sizes) < 300_000  # a few KB to a few hundred KB each


def test_the_committed_table_is_the_corpus():
    """docs/reliability.md shows the cells this test asserts (the table's ✗ notes aside)."""
    sys.path.insert(0, str(REPO / "scripts"))
    try:
        import reliability_table
    finally:
        sys.path.pop(0)
    committed, _ = reliability_table.split_kept((REPO / "docs" / "reliability.md").read_text())  # the soak run aside
    assert reliability_table.strip_observations(committed) == reliability_table.render(reliability_table.expected_cases())


PROCESS_CELLS = [(k, c) for k, c in CELLS if c != "train"]  # train runs as a subprocess in test_short_inputs.py


@pytest.mark.slow
@pytest.mark.parametrize("kind, cmd", PROCESS_CELLS, ids=[f"{k}-{c}" for k, c in PROCESS_CELLS])
def test_cell_as_a_subprocess(tmp_path, kind, cmd):
    """The same cell through `python -m bootstap.cli` in its own process: exit code and the error line."""
    case = {c.kind: c for c in make_corpus(tmp_path / "in")}[kind]
    want = case.expect[cmd]
    good = tmp_path / "in" / "good.mp4"
    args = {"inspect": ["inspect", str(case.path)],
            "track": ["track", str(case.path), "--grid", "2", "--out", str(tmp_path / "track")],
            "eval": ["eval", f"data.path={case.path}", f"hydra.run.dir={tmp_path / 'run'}", "data.num_points=8"],
            "ingest": ["ingest", str(good), str(case.path), "--out", str(tmp_path / "shards"), "--clip-len", "6",
                       "--workers", "1"],
            "eval-unlabeled": ["eval-unlabeled", f"data.real=[{good},{case.path}]", "data.clip_len=6",
                               "data.max_clips=null", "data.max_side=null", "eval.num_queries=8",
                               f"hydra.run.dir={tmp_path / 'run'}"]}[cmd]
    env = {"PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    res = subprocess.run([sys.executable, "-m", "bootstap.cli", *args], check=False, capture_output=True, text=True, timeout=300,
                         cwd=tmp_path, env={**os.environ, **env})
    assert TRACEBACK not in res.stderr
    assert (res.returncode == 2) == (want.outcome == "error"), res.stderr[-2000:]
    if want.outcome != "ok":
        assert reason_lines(case, cmd, res.stdout + res.stderr), res.stdout[-1000:] + res.stderr[-1000:]


def test_check_cell_reports_what_is_wrong(tmp_path):
    """The cell check fails on the ways a command can go wrong, with a message saying which."""
    from corpus_cells import Observed

    cases = {c.kind: c for c in make_corpus(tmp_path)}
    case = cases["mcap: corrupt JPEG, one in the middle"]
    path = str(case.path)
    good_line = f"  skipped {path}:/cam/a: 1 undecodable frame(s) dropped (messages 9)"
    facts = {"rc": 0, "good_clips": 2, "bad_frames": (9,)}
    ok = Observed("partial", clips=2, lines=[good_line], output=good_line, facts=facts)
    assert check_cell(case, "ingest", ok) == []
    wrong = [
        (Observed("partial", clips=3, lines=[good_line], output=good_line, facts=facts),
         "expected partial (2 clips), got partial (3 clips)"),
        (Observed("partial", clips=2, output="  skipped somewhere else", facts=facts),
         "no line names the file with ['1 undecodable frame']"),
        (Observed("partial", clips=2, lines=[good_line, good_line], output=good_line, facts=facts),
         "said more than once: " + good_line),
        (Observed("partial", clips=2, lines=[good_line], output=good_line, facts={**facts, "bad_frames": (8, 9)}),
         "dropped frames (8, 9), expected (9,)"),
        (Observed("partial", clips=2, lines=[good_line], output=good_line, facts={**facts, "good_clips": 1}),
         "the good video gave 1 clips, not 2"),
        (Observed("partial", clips=2, lines=[good_line], facts=facts,
                  output=good_line + "\nTraceback (most recent call last):\n  File x\nValueError: boom"),
         "a traceback: ValueError: boom"),
    ]
    for got, says in wrong:
        assert says in check_cell(case, "ingest", got), (says, check_cell(case, "ingest", got))
    stop = cases["tapvid: NaN points"]
    line = f"bootstap eval: error: {stop.path}: video vid_bad: visible points are NaN"
    assert check_cell(stop, "eval", Observed("error", rc=2, output=line, lines=[line], facts={"rc": 2})) == []
    assert "exit code 1, not 2" in check_cell(stop, "eval", Observed("error", rc=1, output=line, lines=[line]))
    two = f"{line}\nbootstap eval: error: {line}"
    assert any("the error line does not name the file" in x for x in
               check_cell(stop, "eval", Observed("error", rc=2, output=two, lines=[line])))
    empty = cases["frames: an empty folder"]  # among other inputs: skipped with one line, training goes on
    said = f"skipped {empty.path}: is a folder with no video, image, tar, MCAP or bag file in it (data.real)"
    took = {"rc": 0, "steps": [1, 2, 3], "good_clips": 6}
    assert check_cell(empty, "train", Observed("skipped", clips=0, output=said, lines=[said], facts=took)) == []
    assert "2 clips of a skipped input were trained on" in check_cell(
        empty, "train", Observed("skipped", clips=2, output=said, lines=[said], facts=took))
    trains = cases["mcap: no index or summary"]
    drew_nothing = Observed("ok", clips=0, facts={"rc": 0, "steps": [1, 2, 3], "good_clips": 6})
    assert check_cell(trains, "train", drew_nothing) == ["no clip of the input was trained on"]
    short = Observed("ok", clips=2, facts={"rc": 0, "steps": [1, 2], "good_clips": 0})
    assert check_cell(trains, "train", short) == ["training took steps [1, 2] (exit code 0), not [1, 2, 3]",
                                                   "no clip of the good video was trained on"]
