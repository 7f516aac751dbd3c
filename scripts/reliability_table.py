#!/usr/bin/env python
"""docs/reliability.md: every damaged input of tests/corpus.py x every command that takes it -> outcome.

The table is the corpus's `Expect` data, the same cells tests/test_corpus.py asserts. The script writes
the corpus to a temporary folder, runs every cell in this process (tests/corpus_cells.py) and marks the
cells where the code disagrees with `✗ now: ...`, so the file says what the checkout does today.

  python scripts/reliability_table.py            # rewrite docs/reliability.md
  python scripts/reliability_table.py --check    # exit 1 when the committed file is not what a run gives

The script owns the file down to the line `KEEP_BELOW`; the hand-written sections after that line (the soak
run of `bench/soak.py`) are kept as they are when it rewrites the table, and `--check` compares only its part.
"""

from __future__ import annotations

import argparse
import difflib
import re
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "reliability.md"
for p in (REPO, REPO / "tests"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))

from corpus import CLIP_LEN, COMMANDS, GOOD_FRAMES, Case, H, N, W, make_corpus

KEEP_BELOW = "<!-- scripts/reliability_table.py writes the file above this line and keeps what follows -->"
_NOW = re.compile(r" ✗ now: [^|]*?(?= \|)")  # a note runs to the cell's end

HEAD = f"""# Reliability: damaged inputs, command by command

The rule (issue 16): a bad input costs exactly its bad part, says so in one line naming the file (and the
topic or clip), and everything good around it still flows. Each row is one kind of damaged input from
`tests/corpus.py` (written by the tests, a few KB each: {W}x{H} frames, {N}-frame recordings, clips of
{CLIP_LEN} frames); each column a command that takes it. `ingest`, `train` and `eval-unlabeled` run with a
good {GOOD_FRAMES}-frame video beside the input, whose clips must come through in full.

| outcome | meaning |
|---|---|
| ok | read whole; nothing to report |
| partial | the good part is used (the numbers: clips it gives, frames read); the lost part is reported in one line naming the file |
| skipped | the input gives nothing, one line names it and says why; the command goes on with the good input |
| error | the command stops with one line `bootstap <cmd>: ...` naming the file, exit code 2 (`eval`: at the first bad video, so that no score is wrong) |

`train` runs 3 steps of 2 real clips drawn at random starts; an input that still trains runs alone beside the
good video and the test asserts that clips of both were trained on. Damage inside a frame or a shard sample
can only show when a drawn clip reaches it ("when a drawn clip reaches the damage": `ok` agrees there);
damage seen when the input is opened (a cut file, leading P-frames) must be said at once.
`track` keeps frame t of the input as frame t: an undecodable frame shows the last good frame before it
(`held_frames` in tracks.json, `held` in tracks.npz) and its points are marked not visible; frames after a
file's last good one are not made up, and frames before a video topic's first keyframe are not tracked.
A camera topic whose frame size changes mid-log (a camera reconfigured) is cut at the change, not resized
(`bootstap/data/robot/frame_sizes.py`): each part of one size is a segment of its own, no clip spans a
change, and `inspect`, `ingest` and `train` say the change once per topic with its frame index and time;
`track` tracks the frames before the first change and says so.
`-`: the command does not take that input. A cell marked `✗ now: ...` is what this checkout did instead
when the table was generated (`tests/test_corpus.py` fails there). Regenerate with
`python scripts/reliability_table.py`; `--check` compares a fresh run with this file.

"""


def expected_cases() -> list[Case]:
    with tempfile.TemporaryDirectory() as d:
        return make_corpus(d)


def render(cases: list[Case], observed: dict | None = None) -> str:
    """The table of the cases' expected cells; with `observed`, each failing cell gets its first problem."""
    from corpus_cells import check_cell

    lines = [HEAD, "| input | " + " | ".join(COMMANDS) + " |", "|---|" + "---|" * len(COMMANDS)]
    for c in cases:
        cells = []
        for cmd in COMMANDS:
            want = c.expect.get(cmd)
            if want is None:
                cells.append("-")
                continue
            text = want.text()
            got = (observed or {}).get((c.kind, cmd))
            problems = check_cell(c, cmd, got) if got is not None else []
            if problems:
                note = problems[0].replace("|", "/").replace("\n", " ")[:160]
                text += f" ✗ now: {note}"
            cells.append(text)
        lines.append(f"| {c.kind} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def strip_observations(text: str) -> str:
    return _NOW.sub("", text)


def run() -> str:
    import torch
    from corpus_cells import run_matrix

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as d:
        cases = make_corpus(Path(d) / "in")
        observed = run_matrix(cases, Path(d) / "in" / "good.mp4", Path(d) / "work")
        return render(cases, observed).replace(d, "<corpus>")  # the temporary folder is no part of the table


def split_kept(text: str) -> tuple[str, str]:
    """(the generated part, the kept part from the newline before `KEEP_BELOW` on; "" when there is none)."""
    i = text.find("\n" + KEEP_BELOW)
    return (text, "") if i < 0 else (text[:i], text[i:])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true", help="compare a fresh run with the committed file")
    args = p.parse_args(argv)
    text = run()
    old, kept = split_kept(DOC.read_text() if DOC.exists() else "")
    if args.check:
        if old != text:
            sys.stdout.writelines(difflib.unified_diff(old.splitlines(True), text.splitlines(True), str(DOC), "now"))
            return 1
        print(f"{DOC} is up to date")
        return 0
    DOC.write_text(text + kept)
    print(f"wrote {DOC}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
