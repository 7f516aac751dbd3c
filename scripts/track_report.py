#!/usr/bin/env python
"""The old entry point of `bootstap track-report` (`bootstap/cli/video/track_report_cmd.py`, metrics in
`bootstap/evaluation/long_footage.py`), kept so that the commands in docs/results.md still run:

  python scripts/track_report.py --videos /data/a.mp4 /data/b.mp4 --checkpoints model/weights/ego-small.pt

``--videos`` become the command's VIDEO arguments, ``--checkpoints`` its ``--checkpoint``; ``--frames`` keeps
its old default of 48 and its old meaning, the length of the clip tracked: with ``--boomerang`` that is the
first (F + 1) // 2 frames forward and back (F - 1 frames for an even F), so the camera does come back.
``--json PATH`` also writes the report's JSON there. Every other option is the command's
(`bootstap track-report --help`): the table, report.md and the contact sheets go to ``--out`` (default
track_report/).
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from bootstap.cli.video import track_report_cmd  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--videos", nargs="+", required=True)
    p.add_argument("--checkpoints", nargs="+", default=[])
    p.add_argument("--frames", type=int, default=48)
    p.add_argument("--boomerang", action="store_true")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--out", type=Path, default=Path("track_report"))
    args, rest = p.parse_known_args(argv)
    frames = (args.frames + 1) // 2 if args.boomerang else args.frames
    new = [*args.videos, "--frames", str(max(1, frames)), "--out", str(args.out), *rest]
    if args.checkpoints:
        new += ["--checkpoint", *args.checkpoints]
    if args.boomerang:
        new.append("--boomerang")
    rc = track_report_cmd.main(new)
    if rc == 0 and args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(args.out / "report.json", args.json)
    return rc


if __name__ == "__main__":
    sys.exit(main())
