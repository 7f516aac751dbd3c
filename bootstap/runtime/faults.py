"""Deterministic crash injection: `BOOTSTAP_KILL_AT=<point>[:<at>]` makes the process SIGKILL itself.

The trainer calls `kill_point(name, at)` at the moments a hard kill is most harmful (after a
step's metrics are logged, inside a checkpoint save, before pruning, inside each export
file), so a test can kill a real run exactly there and check what the restart makes of it:

    BOOTSTAP_KILL_AT=ckpt_before_rename:4 python -m bootstap.cli train ...   # dies saving step 4
    BOOTSTAP_KILL_AT=export:teacher_ckpt.npz python -m bootstap.cli train ...

Without `:<at>` the first call of that point kills. Unset (the normal case), a call costs
one environment lookup.
"""

from __future__ import annotations

import os
import signal
import sys

ENV = "BOOTSTAP_KILL_AT"
POINTS = ("logged", "ckpt_before_marker", "ckpt_before_rename", "ckpt_before_prune", "export")


def kill_point(name: str, at: object = None) -> None:
    spec = os.environ.get(ENV)
    if not spec:
        return
    want, _, want_at = spec.partition(":")
    if want != name or (want_at and str(at) != want_at):
        return
    sys.stderr.write(f"{ENV}={spec}: killing process {os.getpid()} (SIGKILL)\n")
    sys.stderr.flush()
    os.kill(os.getpid(), signal.SIGKILL)
