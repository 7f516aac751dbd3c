"""Run the damaged-input corpus through every command, in this process (no tests here).

`run_matrix(cases, good, work)` returns {(kind, command): Observed}: what each command did with each
input, read from its own output (exit code, the lines it printed, the ingest manifest, eval-unlabeled's
metrics.json, track's tracks.json, the real clips training drew). `tests/test_corpus.py` compares every
cell with its `Expect`; `scripts/reliability_table.py` writes the same cells into docs/reliability.md.

Batching (one process, well under the suite's 2-minute budget): ingest runs once on every input that it
takes plus the good video; eval-unlabeled once on every input it reads plus the good video (one pass, so
every clip of every input is reached); train (3 steps of 2 real clips) once with the good video beside
every input that must give nothing, and once per input that must still train, beside the good video, so
that its clips are drawn; inspect, eval and track once per input; an input that stops a Hydra command
(the `error` cells) runs alone.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import logging
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any, Iterable

from corpus import CLIP_LEN, GOOD_FRAMES, Case, Expect, clips_avoiding

TRAIN = ["experiment=debug", "eval=none", "trainer.steps=3", f"data.clip_len={CLIP_LEN}", "data.max_side=null",
         "data.real_ratio=1.0", "trainer.threads=1", "trainer.checkpoint_every=100"]  # 3 steps of 2 real clips
EVAL_UNLABELED = [f"data.clip_len={CLIP_LEN}", "data.max_clips=null", "data.max_side=null", "eval.num_queries=8"]


@dataclasses.dataclass
class Observed:
    outcome: str  # ok | partial | skipped | error
    clips: int | None = None
    frames: int | None = None
    lines: list[str] = dataclasses.field(default_factory=list)  # output lines that name the input
    output: str = ""  # everything the command printed (stdout + stderr + log)
    rc: int = 0
    facts: dict[str, Any] = dataclasses.field(default_factory=dict)  # command-specific (good clips, steps, ...)


@contextlib.contextmanager
def captured():
    """stdout, stderr and the root logger into one buffer (Hydra reconfigures logging inside)."""
    buf = io.StringIO()
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    root.handlers = [logging.StreamHandler(buf)]
    root.setLevel(logging.WARNING)
    try:
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
            yield buf
    finally:
        root.handlers, root.level = handlers, level


def call(fn: Callable[[list[str]], int], argv: list[str]) -> tuple[int, str]:
    with captured() as buf:
        try:
            rc = fn(argv)
        except SystemExit as e:  # argparse
            rc = e.code if isinstance(e.code, int) else 1
        except Exception:  # noqa: BLE001 -- a crash is an observation, not a reason to stop the matrix
            import traceback

            traceback.print_exc(file=buf)
            rc = -1
    return int(rc or 0), buf.getvalue()


def naming(text: str, path: Path) -> list[str]:
    return [x for x in text.splitlines() if str(path) in x]


def of_input(source: str, path: Path) -> bool:
    """A clip's `source` ('file', 'file:/topic', 'file:KEY', 'file@t') comes from `path`."""
    p = str(path)
    return source == p or source.startswith((p + ":", p + "@"))


# ----------------------------------------------------------------------------- commands
def inspect_cell(case: Case) -> Observed:
    from bootstap.data.intake.inspect import main

    rc, text = call(main, [str(case.path)])
    obs = Observed("error", rc=rc, output=text, lines=naming(text, case.path))
    if rc != 0:
        return obs
    rc, js = call(main, [str(case.path), "--json"])
    d = json.loads(js)
    if d["type"] == "video":
        obs.frames = d["frames"]
        obs.outcome = "partial" if d.get("damage") else "ok"
        return obs
    rows = {r["topic"]: r for r in d["camera_topics"]}
    unusable = {u["topic"] for u in d["unusable_topics"]}
    row = rows.get(case.topic) if case.topic else next(iter(rows.values()), None)
    obs.frames = row["frames"] if row else 0
    if (case.topic in unusable) or (not rows and unusable):
        obs.outcome = "skipped"
    elif d["damage"] or (row and row["frames"] < row["messages"]):
        obs.outcome = "partial"
    else:
        obs.outcome = "ok"
    return obs


def track_cell(case: Case, work: Path) -> Observed:
    from bootstap.cli.video.track_cmd import main

    out = work / "track" / case.path.name
    rc, text = call(main, [str(case.path), "--grid", "2", "--out", str(out)])
    obs = Observed("error" if rc else "ok", rc=rc, output=text, lines=naming(text, case.path))
    if rc == 0:
        meta = json.loads((out / "tracks.json").read_text())
        obs.frames = meta["frames"]
        said = [x for x in text.splitlines() if not x.startswith("tracked ")]
        obs.outcome = "partial" if any(str(case.path) in x or case.path.name in x for x in said) else "ok"
    return obs


def eval_cell(case: Case, work: Path) -> Observed:
    from bootstap.cli import main

    rc, text = call(main, ["eval", f"data.path={case.path}", f"hydra.run.dir={work / 'eval' / case.path.stem}",
                           "device=cpu", "data.num_points=8"])
    return Observed("error" if rc == 2 else "ok" if rc == 0 else f"rc {rc}", rc=rc, output=text,
                    lines=naming(text, case.path))


def ingest_cells(cases: list[Case], good: Path, work: Path) -> dict[str, Observed]:
    from bootstap.data.intake.ingest import main

    out = work / "ingest"
    rc, text = call(main, [str(good), *[str(c.path) for c in cases], "--out", str(out),
                           "--clip-len", str(CLIP_LEN), "--workers", "1"])
    m = json.loads((out / "manifest.json").read_text()) if (out / "manifest.json").exists() else {"inputs": {}, "skipped": []}
    facts = {"rc": rc, "good_clips": m["inputs"].get(str(good.resolve()), {}).get("clips", 0)}
    res = {}
    for c in cases:
        key = str(c.path.resolve())
        entry = m["inputs"].get(key)
        parts = [s for s in m["skipped"] if of_input(s["item"], c.path) or of_input(s["item"], Path(key))]
        obs = Observed("skipped", clips=0, rc=rc, output=text, lines=naming(text, c.path), facts=dict(facts))
        if entry is not None and entry["status"] == "done":
            obs.clips = entry["clips"]
            obs.outcome = "partial" if parts or entry.get("damage") else "ok"
            topic = entry["topics"].get(c.topic or "video") or next(iter(entry["topics"].values()), {})
            obs.facts["bad_frames"] = tuple(topic.get("bad_frames") or ())
        res[c.kind] = obs
    return res


def eval_unlabeled_cells(cases: list[Case], good: Path, work: Path, tag: str) -> dict[str, Observed]:
    from bootstap.cli import main

    run = work / f"eval_unlabeled_{tag}"
    specs = ",".join(str(p) for p in [good, *[c.path for c in cases]])
    rc, text = call(main, ["eval-unlabeled", f"data.real=[{specs}]", *EVAL_UNLABELED, f"hydra.run.dir={run}"])
    sources = []
    if rc == 0:
        sources = [r["source"] for r in json.loads((run / "metrics.json").read_text())["per_clip"]]
    facts = {"rc": rc, "good_clips": sum(of_input(s, good) for s in sources), "clips": len(sources)}
    res = {}
    for c in cases:
        lines = naming(text, c.path)
        n = sum(of_input(s, c.path) for s in sources)
        outcome = "error" if rc == 2 else f"rc {rc}" if rc else ("partial" if n and lines else "ok" if n else "skipped")
        res[c.kind] = Observed(outcome, clips=n, rc=rc, output=text, lines=lines, facts=dict(facts))
    return res


def train_cells(cases: list[Case], good: Path, work: Path, tag: str) -> dict[str, Observed]:
    """One 2-step training run on the good video beside `cases`; records the real clips it drew."""
    from bootstap.cli import main
    from bootstap.train.feed import batches

    drawn: list[str] = []
    real_next = batches.BatchMaker._next

    def spy(self, which):
        clip = real_next(self, which)
        if which == "real":
            drawn.append(clip.source)
        return clip

    run = work / f"train_{tag}"
    specs = ",".join(str(p) for p in [good, *[c.path for c in cases]])
    batches.BatchMaker._next = spy
    try:
        rc, text = call(main, ["train", *TRAIN, f"data.real=[{specs}]", f"hydra.run.dir={run}"])
    finally:
        batches.BatchMaker._next = real_next
    steps = []
    if (run / "metrics.jsonl").exists():
        steps = [json.loads(x)["step"] for x in (run / "metrics.jsonl").read_text().splitlines() if '"real/loss"' in x]
    facts = {"rc": rc, "steps": steps, "drawn": drawn, "good_clips": sum(of_input(s, good) for s in drawn)}
    res = {}
    for c in cases:
        lines = [x for x in naming(text, c.path) if any(w in x for w in ("skipped ", "damage", "dropped", "truncated"))]
        whole = [x for x in lines if f"skipped {c.path}: " in x or (c.topic and f"skipped {c.path}:{c.topic}: " in x)]
        n = sum(of_input(s, c.path) for s in drawn)
        if rc:
            outcome = "error" if rc == 2 else f"rc {rc}"
        elif whole and not n:
            outcome = "skipped"
        else:
            outcome = "partial" if lines else "ok"
        res[c.kind] = Observed(outcome, clips=n, rc=rc, output=text, lines=naming(text, c.path), facts=dict(facts))
    return res


# ----------------------------------------------------------------------------- the matrix
def run_matrix(cases: list[Case], good: Path, work: Path, commands: Iterable[str] | None = None
               ) -> dict[tuple[str, str], Observed]:
    """Every cell of `cases` for `commands` (None: all of them)."""
    work.mkdir(parents=True, exist_ok=True)
    cells: dict[tuple[str, str], Observed] = {}
    wanted = None if commands is None else set(commands)

    def takes(cmd: str, pred: Callable[[Expect], bool] = lambda e: True) -> list[Case]:
        if wanted is not None and cmd not in wanted:
            return []
        return [c for c in cases if cmd in c.expect and pred(c.expect[cmd])]

    for c in takes("inspect"):
        cells[c.kind, "inspect"] = inspect_cell(c)
    for c in takes("track"):
        cells[c.kind, "track"] = track_cell(c, work)
    for c in takes("eval"):
        cells[c.kind, "eval"] = eval_cell(c, work)
    ingest = takes("ingest")
    if ingest:
        for kind, obs in ingest_cells(ingest, good, work).items():
            cells[kind, "ingest"] = obs
    stops = lambda e: e.outcome == "error"
    for cmd, fn in (("eval-unlabeled", eval_unlabeled_cells), ("train", train_cells)):
        alone = takes(cmd, stops)
        for i, c in enumerate(alone):
            cells[c.kind, cmd] = fn([c], good, work, f"alone{i}")[c.kind]
        if cmd == "train":  # an input that still trains runs beside the good video alone, so that it is drawn
            groups = {"nothing": takes(cmd, lambda e: e.outcome == "skipped"),
                      **{f"trains{i}": [c] for i, c in enumerate(takes(cmd, lambda e: e.outcome in ("ok", "partial")))}}
        else:
            groups = {"all": takes(cmd, lambda e: not stops(e))}
        for tag, group in groups.items():
            for kind, obs in (fn(group, good, work, tag) if group else {}).items():
                cells[kind, cmd] = obs
    return cells


def agrees(cmd: str, want: Expect, got: Observed) -> bool:
    """Whether a cell's observation is its expectation. Training draws its clips at random starts, so the
    damage inside a frame or a sample (`found_late`) shows only when a drawn clip reaches it: there `partial`
    and `ok` agree (the test still asserts that clips of that input were drawn)."""
    if cmd == "train" and want.found_late:
        return got.outcome in ("ok", "partial")
    if got.outcome != want.outcome:
        return False
    return all(getattr(want, k) is None or getattr(want, k) == getattr(got, k) for k in ("clips", "frames"))


TRACEBACK = "Traceback (most recent call last)"
NOT_A_REASON = ("NoneType", "AttributeError", "KeyError", "IndexError", "TypeError")  # an internal error, not a why
SINGLE_INPUT = ("inspect", "track", "eval")  # the whole output is about the one input
_STAMP = re.compile(r"^\[[^\]]*\]\[[^\]]*\]\[[A-Z]+\] - ")  # Hydra's log prefix


def reason_lines(case: Case, cmd: str, output: str) -> list[str]:
    """The lines that give the reason: they name the file (a one-input command may name it on another
    line) and hold every expected word."""
    says = case.expect[cmd].says
    lines = [_STAMP.sub("", x) for x in output.splitlines()]
    if cmd in SINGLE_INPUT and says and str(case.path) in output:
        return [x for x in lines if all(s in x for s in says)]
    return [x for x in lines if str(case.path) in x and all(s in x for s in says) and not x.startswith("tracked ")]


def check_cell(case: Case, cmd: str, got: Observed) -> list[str]:
    """Everything wrong with one cell (empty: it holds), for the test's assertion and the table's ✗ notes."""
    want, facts = case.expect[cmd], got.facts
    problems = []
    if TRACEBACK in got.output:
        problems.append("a traceback: " + got.output[got.output.index(TRACEBACK):].strip().splitlines()[-1])
    if not agrees(cmd, want, got):
        nums = ", ".join(f"{v} {k}" for k, v in (("clips", got.clips), ("frames", got.frames)) if v is not None)
        problems.append(f"expected {want.text()}, got {got.outcome}" + (f" ({nums})" if nums else ""))
    if want.outcome != "ok" and not (want.found_late and got.outcome == "ok"):
        why = reason_lines(case, cmd, got.output)
        if not why:
            problems.append("no line names the file" + (f" with {list(want.says)}" if want.says else ""))
        problems += [f"not a reason: {x}" for x in why if any(w in x for w in NOT_A_REASON)][:1]
    named = [_STAMP.sub("", x) for x in got.lines]
    if len(named) != len(set(named)):
        problems.append(f"said more than once: {min(x for x in set(named) if named.count(x) > 1)}")
    if want.outcome == "error":
        if got.rc != 2:
            problems.append(f"exit code {got.rc}, not 2")
        if cmd in ("train", "eval-unlabeled", "eval"):
            errs = [x for x in got.output.splitlines() if x.startswith(f"bootstap {cmd}: error: ")]
            if len(errs) != 1 or str(case.path) not in errs[0]:
                problems.append(f"the error line does not name the file: {errs}")
    if want.dropped is not None and facts.get("bad_frames") != want.dropped:
        problems.append(f"dropped frames {facts.get('bad_frames')}, expected {want.dropped}")
    if cmd in ("ingest", "eval-unlabeled") and facts.get("rc") == 0 and facts["good_clips"] != clips_avoiding(GOOD_FRAMES):
        problems.append(f"the good video gave {facts['good_clips']} clips, not {clips_avoiding(GOOD_FRAMES)}")
    if cmd == "train" and want.outcome != "error":
        if facts["rc"] != 0 or facts["steps"] != [1, 2, 3]:
            problems.append(f"training took steps {facts['steps']} (exit code {facts['rc']}), not [1, 2, 3]")
        if not facts["good_clips"]:
            problems.append("no clip of the good video was trained on")
        if want.outcome == "skipped" and got.clips:
            problems.append(f"{got.clips} clips of a skipped input were trained on")
        if want.outcome != "skipped" and not got.clips:
            problems.append("no clip of the input was trained on")
    return problems


__all__ = ["EVAL_UNLABELED", "TRAIN", "Observed", "agrees", "check_cell", "reason_lines", "run_matrix"]
