#!/usr/bin/env python
"""docs/reliability.md's "Faults of the surroundings" table, from tests/fault_cases.py.

Every row names the tests that assert it; the script fails when one of them does not exist (a renamed or
deleted test), or when one marked `(slow)` is not marked slow, so the table says only what a test checks.

  python scripts/faults_table.py            # rewrite the section between the markers
  python scripts/faults_table.py --check    # exit 1 when the file differs or a named test is missing
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "reliability.md"
sys.path.insert(0, str(REPO / "tests"))

from fault_cases import FAULTS  # noqa: E402

BEGIN = "<!-- scripts/faults_table.py: begin -->"
END = "<!-- scripts/faults_table.py: end -->"

INTRO = """## Faults of the surroundings

Issue 24: not a bad file but a fault around a long job — a recorder that crashed, a read that never returns,
a rank that dies, a scheduler's SIGTERM, a disk that fills. Each row is one fault met by one command; the
tests named beside it assert what the row says (`(slow)`: run with `pytest -m slow`). Regenerate with
`python scripts/faults_table.py` (from `tests/fault_cases.py`); `--check` also fails when a named test is
gone."""


def _tests_in(path: Path) -> dict[str, bool]:
    """test function name -> marked slow, for one test file."""
    tree = ast.parse(path.read_text())
    out = {}
    for node in tree.body:
        if isinstance(node, ast.FunctionDef) and node.name.startswith("test"):
            out[node.name] = any("slow" in ast.unparse(d) for d in node.decorator_list)
    return out


def missing_tests() -> list[str]:
    problems, cache = [], {}
    for f in FAULTS:
        for ref in f.tests:
            node, _, note = ref.partition(" ")
            file, _, name = node.partition("::")
            path = REPO / file
            if not path.is_file():
                problems.append(f"{ref}: no file {file}")
                continue
            tests = cache.setdefault(file, _tests_in(path))
            if name not in tests:
                problems.append(f"{ref}: no test {name} in {file}")
            elif tests[name] != (note == "(slow)"):
                problems.append(f"{ref}: the slow mark and the table disagree")
    return problems


def render() -> str:
    lines = [BEGIN, INTRO, "", "| fault | command | what happens | what is lost | tests |", "|---|---|---|---|---|"]
    for f in FAULTS:
        tests = "<br>".join(f"`{t.split('::')[1].split(' ')[0]}`" + (" (slow)" if t.endswith("(slow)") else "")
                            for t in f.tests)
        lines.append(f"| {f.fault} | {f.command} | {f.happens} | {f.lost} | {tests} |")
    lines.append(END)
    return "\n".join(lines)


def with_table(text: str) -> str:
    """The document with the table section replaced (or put before the soak run, or at the end)."""
    table = render()
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        return head + table + rest.split(END, 1)[1]
    anchor = "\n## Soak run"
    i = text.find(anchor)
    return (text.rstrip("\n") + "\n\n" + table + "\n") if i < 0 else text[:i] + "\n" + table + "\n" + text[i:]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--check", action="store_true")
    args = p.parse_args(argv)
    problems = missing_tests()
    for line in problems:
        print(f"faults_table: {line}", file=sys.stderr)
    text = DOC.read_text()
    new = with_table(text)
    if args.check:
        if new != text:
            print(f"faults_table: {DOC} is not what tests/fault_cases.py gives; run scripts/faults_table.py",
                  file=sys.stderr)
            return 1
        return 1 if problems else 0
    DOC.write_text(new)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
