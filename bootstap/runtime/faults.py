"""Deterministic crash injection: `BOOTSTAP_KILL_AT=<point>[:<at>]` makes the process SIGKILL itself.

The trainer calls `kill_point(name, at)` at the moments a hard kill is most harmful (after a
step's metrics are logged, inside a checkpoint save, before pruning, inside each export
file), so a test can kill a real run exactly there and check what the restart makes of it:

    BOOTSTAP_KILL_AT=ckpt_before_rename:4 python -m bootstap.cli train ...   # dies saving step 4
    BOOTSTAP_KILL_AT=export:teacher_ckpt.npz python -m bootstap.cli train ...

Without `:<at>` the first call of that point kills. Unset (the normal case), a call costs
one environment lookup.

Under torchrun, `BOOTSTAP_KILL_RANK=<r>` limits the kill to the process whose `RANK` is r (one rank
dies, the others are left to notice), and a worker group that the elastic agent restarted
(`TORCHELASTIC_RESTART_COUNT` > 0) never fires: the fault is one crash, and the restart must recover it.
"""

from __future__ import annotations

import os
import signal
import sys

ENV = "BOOTSTAP_KILL_AT"
RANK_ENV = "BOOTSTAP_KILL_RANK"
POINTS = ("logged", "ckpt_before_marker", "ckpt_before_rename", "ckpt_before_prune", "export")


def kill_point(name: str, at: object = None) -> None:
    spec = os.environ.get(ENV)
    if not spec:
        return
    want, _, want_at = spec.partition(":")
    if want != name or (want_at and str(at) != want_at):
        return
    rank = os.environ.get(RANK_ENV)
    if rank is not None and os.environ.get("RANK", "0") != rank:
        return
    if int(os.environ.get("TORCHELASTIC_RESTART_COUNT", 0)):  # a restarted group: the crash already happened
        return
    where = f" (rank {rank})" if rank is not None else ""
    sys.stderr.write(f"{ENV}={spec}: killing process {os.getpid()}{where} (SIGKILL)\n")
    sys.stderr.flush()
    os.kill(os.getpid(), signal.SIGKILL)
