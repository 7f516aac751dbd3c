"""Turning user input (files, folders, globs, brace patterns) into a sorted list of files."""

from __future__ import annotations

import glob
import os
import re
from pathlib import Path
from typing import Iterable

MCAP_EXTS = (".mcap",)
VIDEO_EXTS = (".mp4", ".mov", ".mkv", ".webm", ".avi")

_BRACE = re.compile(r"\{([^{}]*)\}")


def expand_braces(pattern: str) -> list[str]:
    """'a-{000..003}.tar' -> 4 names (zero padding kept); '{x,y}' -> alternatives; nests left to right."""
    m = _BRACE.search(pattern)
    if m is None:
        return [pattern]
    body, head, tail = m.group(1), pattern[: m.start()], pattern[m.end():]
    rng = re.fullmatch(r"(-?\d+)\.\.(-?\d+)", body)
    if rng:
        a, b = rng.group(1), rng.group(2)
        width = len(a) if a.startswith("0") or len(a) == len(b) else 0
        lo, hi = int(a), int(b)
        step = 1 if hi >= lo else -1
        opts = [str(i).zfill(width) for i in range(lo, hi + step, step)]
    elif "," in body:
        opts = body.split(",")
    else:  # a literal brace
        return [head + "{" + body + "}" + p for p in expand_braces(tail)]
    return [x for o in opts for x in expand_braces(head + o + tail)]


def expand_inputs(inputs: Iterable[str | os.PathLike], exts: tuple[str, ...] | None = None) -> tuple[list[str], list[str]]:
    """(files, unmatched inputs). Folders are searched recursively for `exts`; globs and brace
    patterns are expanded; an explicit file is kept whatever its extension. Sorted, no duplicates."""
    files: list[str] = []
    missing: list[str] = []
    for item in [inputs] if isinstance(inputs, (str, os.PathLike)) else inputs:
        for pat in expand_braces(os.fspath(item)):
            hits = sorted(glob.glob(pat, recursive=True)) if glob.has_magic(pat) else ([pat] if os.path.exists(pat) else [])
            if not hits:
                missing.append(pat)
            for h in hits:
                p = Path(h)
                if p.is_dir():
                    files += sorted(str(q) for q in p.rglob("*") if q.is_file() and (exts is None or q.suffix.lower() in exts))
                else:
                    files.append(str(p))
    return sorted(dict.fromkeys(files)), missing
