"""Atomic file writes: a reader sees the old file or the whole new one, never a part.

    with AtomicFile(path) as f:      # a temporary '.<name>.<random>.tmp' beside `path`
        f.write(data)                # committed (fsync, rename, fsync of the folder) on a clean exit,
                                     # removed on an exception
    atomic_write(path, b"...")       # bytes or str in one call
    atomic_write_json(path, obj)

The one implementation for checkpoints, exports, shards, manifests, pickles and metrics files.
Temporary names end in ``.tmp``, so a start-up clean-up can find what a killed process left.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
from pathlib import Path
from typing import Any, BinaryIO, Callable

log = logging.getLogger(__name__)


class WriteFailed(OSError):
    """A file could not be written (a full disk, a file-size limit, permissions); its message names the file."""


def _failed(path: str | os.PathLike, e: OSError) -> WriteFailed:
    return WriteFailed(e.errno, f"could not write {path}: {e.strerror or e}")


def fsync_dir(path: str | os.PathLike) -> None:
    """Make a rename inside ``path`` durable (best effort where directories cannot be opened)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


class CommitOnExit:
    """``with`` for writers with `commit` / `abort`: commit on a clean exit, abort when the block raises."""

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()


class AtomicFile(CommitOnExit):
    """A binary file that appears at ``path`` only on `commit` (or a clean ``with`` exit)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".tmp")
        self.tmp = Path(tmp)
        self.file: BinaryIO = os.fdopen(fd, "wb")

    def write(self, data: bytes) -> int:
        try:
            return self.file.write(data)
        except OSError as e:
            self.abort()
            raise _failed(self.path, e) from None

    def commit(self, before_replace: Callable[[Path], None] | None = None) -> Path:
        """fsync, rename over ``path``, fsync the folder; ``before_replace(path)`` runs just before the
        rename (a seam for crash tests). A failed flush is `WriteFailed`, and the temporary file is gone."""
        try:
            self.file.flush()
            os.fsync(self.file.fileno())
            self.file.close()
        except OSError as e:
            self.abort()
            raise _failed(self.path, e) from None
        if before_replace is not None:
            before_replace(self.path)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(self.tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file the usual mode
        os.replace(self.tmp, self.path)
        fsync_dir(self.path.parent)
        return self.path

    def abort(self) -> None:
        """Drop the temporary file. Closing flushes what is buffered; after a failed write that flush fails
        the same way, and that second error is not the news: the file goes all the same."""
        try:
            if not self.file.closed:
                self.file.close()
        except OSError as e:  # the caller raises the first failure (WriteFailed), which names the file
            log.debug("closing the temporary file of %s failed again: %s", self.path, e)
        finally:
            self.tmp.unlink(missing_ok=True)


def atomic_write(path: str | os.PathLike, data: bytes | str, before_replace: Callable[[Path], None] | None = None) -> Path:
    f = AtomicFile(path)
    try:
        f.write(data.encode() if isinstance(data, str) else data)
        return f.commit(before_replace)
    except BaseException:
        f.abort()
        raise


def durable_write(path: str | os.PathLike, write: Callable[[BinaryIO], Any] | bytes | str) -> None:
    """Write a file in place and fsync it (inside a temporary folder that is renamed as a whole).
    An OSError of the file system is `WriteFailed`, naming the file."""
    try:
        with open(path, "wb") as f:
            if callable(write):
                write(f)
            else:
                f.write(write.encode() if isinstance(write, str) else write)
            f.flush()
            os.fsync(f.fileno())
    except WriteFailed:
        raise
    except OSError as e:
        raise _failed(path, e) from None


def remove_stale_temp_files(folder: str | os.PathLike) -> list[Path]:
    """Delete the `.<name>.<random>.tmp` files an interrupted `AtomicFile` left in ``folder``.
    Only when no other process writes there (e.g. at the start of the run that owns it)."""
    stale = [p for p in Path(folder).glob(".*.tmp") if p.is_file()]
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


def atomic_write_json(path: str | os.PathLike, obj: Any, **dumps: Any) -> Path:
    return atomic_write(path, json.dumps(obj, **dumps) + "\n")


__all__ = ["AtomicFile", "CommitOnExit", "WriteFailed", "atomic_write", "atomic_write_json", "durable_write", "fsync_dir", "remove_stale_temp_files"]
