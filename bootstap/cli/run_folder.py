"""The Hydra run folder of a run that failed its checks before doing anything.

Hydra creates the run folder (`.hydra/` and `<job>.log`) before it calls the app, so a
config that fails validation inside the app would otherwise leave an empty run behind.
"""

from __future__ import annotations

import shutil
from pathlib import Path


def discard_if_fresh(run_dir: Path) -> bool:
    """Remove `run_dir` if it holds only what Hydra wrote for this process; True when removed.

    A folder with anything else in it (a run being resumed, the user's files) is left alone.
    Empty parent folders below the working directory (`outputs/train/`) go too.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return False
    if any(p.name != ".hydra" and not (p.is_file() and p.suffix == ".log") for p in run_dir.iterdir()):
        return False
    shutil.rmtree(run_dir / ".hydra", ignore_errors=True)
    for log in run_dir.glob("*.log"):
        log.unlink(missing_ok=True)
    cwd = Path.cwd().resolve()
    folder = run_dir.resolve()
    while folder != cwd:
        try:
            folder.rmdir()  # only when empty
        except OSError:
            break
        if cwd not in folder.parents:
            break
        folder = folder.parent
    return not run_dir.exists()
