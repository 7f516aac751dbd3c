"""What this process last opened for reading, for a stall message ("data worker 1 ... last opened X").

The readers call `opening(path)` where they open an input (`remote.open_read`: objects, shards, MCAP logs;
`media.av_io.open_input`: video files). A data worker sets a `hook` that copies the path into memory its
training process can read while the worker is blocked (`bootstap/train/feed/loader.py`); elsewhere the path is only
kept in `last`. Diagnostics only: nothing here changes what is read.
"""

from __future__ import annotations

import os
from typing import Callable, Optional

last: Optional[str] = None
hook: Optional[Callable[[str], None]] = None


def opening(path: str | os.PathLike | bytes) -> None:
    """Note that ``path`` is being opened (bytes inputs, which have no name, are not noted)."""
    global last
    if isinstance(path, (bytes, bytearray)):
        return
    last = os.fspath(path)
    if hook is not None:
        hook(last)


def set_hook(fn: Optional[Callable[[str], None]]) -> None:
    global hook
    hook = fn


__all__ = ["opening", "set_hook"]
