"""ROS 2 sqlite3 bags that were not closed: still being written, or left behind by a recorder that died.

A finished ROS 2 bag is a folder with ``metadata.yaml`` (written when the recorder stops) beside its
``.db3`` files, with no sqlite transaction open. `unfinished(path)` says why a bag folder or a bare
``.db3`` is not that, from what is on disk, without opening the database:

* a bag folder without ``metadata.yaml``: the recorder has not stopped, or died before writing it;
* a ``-wal`` or ``-journal`` file beside a ``.db3``: a connection in WAL mode is (or was) open, or a
  write transaction is (or was) under way (a *hot* journal after a crash);
* sqlite's write lock held by another process (the RESERVED/PENDING lock bytes of the unix VFS, queried
  with ``fcntl(F_GETLK)``, which takes no lock; Linux only, elsewhere this check is left out).

`SalvagedBag` reads such a bag from its ``.db3`` files directly, the way `rosbags` reads a bare ``.db3``:
topics, types and message definitions come from the database's own ``topics`` and ``message_definitions``
tables, so a missing ``metadata.yaml`` costs nothing. Where a ``-wal`` or ``-journal`` is beside a
database, the database and that file are first copied to a temporary folder and opened there with
sqlite itself, which replays the committed WAL frames (or rolls back the half-done transaction) in the
*copy*: every committed message is read, the input's own files are never changed, and the copy is
removed on `close`. (It needs free space for one copy of such a database in the temporary folder.)
Messages compressed per message (``compression_mode: message``, zstd) are recognised by their magic
bytes, since the metadata that would say so may be missing. Several ``.db3`` splits are read one after
the other, in split order. `bag_reader.BagFile` uses this reader for every bag that `unfinished` flags,
and says so in its ``damage`` note (the ingest manifest lists such an input under ``salvaged``).
"""

from __future__ import annotations

import fcntl
import logging
import os
import re
import shutil
import sqlite3
import struct
import sys
import tempfile
from pathlib import Path
from typing import Any, Iterator

log = logging.getLogger(__name__)

SIDECARS = ("-wal", "-journal")  # sqlite files holding pages a reader of the bare database would miss
PENDING_BYTE = 0x40000000  # sqlite's unix VFS locks this byte and the next (RESERVED) to write (os_unix.c)
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"


def db3_files(path: str | os.PathLike) -> list[Path]:
    """The ``.db3`` files of a bag folder in split order (``name_0.db3``, ``name_1.db3``, ...), or [path]."""
    p = Path(path)
    if not p.is_dir():
        return [p]

    def split(f: Path) -> tuple:
        m = re.search(r"_(\d+)$", f.stem)
        return (int(m.group(1)) if m else -1, f.name)

    return sorted((f for f in p.iterdir() if f.suffix == ".db3" and f.is_file()), key=split)


def sidecars(db3: Path) -> list[Path]:
    return [Path(f"{db3}{s}") for s in SIDECARS if Path(f"{db3}{s}").exists()]


def write_locked(db3: Path) -> bool:
    """Whether another process holds sqlite's write lock on `db3` (False where it cannot be asked)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        fd = os.open(db3, os.O_RDONLY)
    except OSError:
        return False
    try:
        query = struct.pack("hhqqi4x", fcntl.F_WRLCK, os.SEEK_SET, PENDING_BYTE, 2, 0)  # struct flock
        got = fcntl.fcntl(fd, fcntl.F_GETLK, query)
        return struct.unpack("hhqqi4x", got)[0] != fcntl.F_UNLCK
    except OSError:
        return False
    finally:
        os.close(fd)


def unfinished(path: str | os.PathLike) -> str | None:
    """Why a ROS 2 sqlite3 bag (folder or bare ``.db3``) is not a finished one, or None (see the docstring)."""
    p = Path(path)
    why = []
    if p.is_dir() and not (p / "metadata.yaml").exists():
        why.append("no metadata.yaml (the recorder writes it when it stops)")
    for db in db3_files(p):
        side = sidecars(db)
        if side:
            why.append(f"{', '.join(s.name for s in side)} beside {db.name} (a write still open, or its recorder died)")
        elif write_locked(db):
            why.append(f"{db.name} is locked for writing by another process")
    return "; ".join(why) or None


def _recovered_copy(db: Path, tmp: Path) -> Path:
    """A copy of `db` and its sidecars in `tmp`, opened once with sqlite so that it replays the WAL or rolls
    back the hot journal there; the copy is then an ordinary database."""
    dst = tmp / db.name
    for f in [db, *sidecars(db)]:
        shutil.copyfile(f, tmp / f.name)
    con = sqlite3.connect(dst)
    try:
        con.execute("PRAGMA journal_mode=DELETE")  # folds a WAL into the file (a hot journal is rolled back on open)
    finally:
        con.close()
    return dst


class SalvagedBag:
    """The parts of `rosbags.highlevel.AnyReader` that `BagFile` uses, over the ``.db3`` files of an
    unfinished bag (see the module docstring)."""

    def __init__(self, path: str | os.PathLike, typestore: Any) -> None:
        from rosbags.highlevel import AnyReader

        files = db3_files(path)
        if not files:
            raise ValueError(f"no .db3 file in {path}")
        self._tmp: Path | None = None
        self.readers: list[Any] = []
        self.parts: list[Any] = []
        try:
            for db in files:
                if sidecars(db):
                    if self._tmp is None:
                        self._tmp = Path(tempfile.mkdtemp(prefix="bootstap-bag-"))
                    db = _recovered_copy(db, self._tmp)
                part = AnyReader([db], default_typestore=typestore)
                part.open()
                self.parts.append(part)
                self.readers += part.readers
        except BaseException:
            self.close()
            raise
        self.connections = [c for part in self.parts for c in part.connections]
        self.message_count = sum(int(part.message_count) for part in self.parts)

    def messages(self, connections: list[Any], start: int | None = None, stop: int | None = None) -> Iterator[tuple]:
        for part in self.parts:
            mine = [c for c in connections if any(c is x for x in part.connections)]
            if not mine:
                continue
            for con, t, raw in part.messages(mine, start=start, stop=stop):
                if bytes(raw[:4]) == ZSTD_MAGIC:  # compression_mode 'message' (CDR never starts so)
                    import zstandard

                    raw = zstandard.ZstdDecompressor().decompress(raw)
                yield con, t, raw

    def deserialize(self, raw: bytes, msgtype: str) -> Any:
        return self.parts[0].deserialize(raw, msgtype)

    def close(self) -> None:
        parts, self.parts = self.parts, []
        for part in parts:
            part.close()
        if self._tmp is not None:
            tmp, self._tmp = self._tmp, None
            try:
                shutil.rmtree(tmp)
            except OSError as e:  # the salvage is done; what is left is a temporary copy, said once
                log.warning("bag: could not remove the temporary copy %s (%s)", tmp, e.strerror or e)


__all__ = ["SalvagedBag", "db3_files", "sidecars", "unfinished", "write_locked"]
