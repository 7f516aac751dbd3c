"""`bootstap ingest --watch DIR --out SHARDS`: live ingestion of recordings as they are written.

A poll loop (no inotify dependency) scans DIR every ``--poll-seconds`` with `inputs.classify_one`, so
it takes every kind the batch ingest takes (MCAP, video, and any kind `ingest_one` learns later);
tar shards and image folders are left alone. A file is ingested once it is *complete*:

* its signature (size and mtime; for a folder input, those of every file in it) is the same at two
  polls at least ``--settle-seconds`` apart (default: one poll interval), and
* an MCAP file also ends with the MCAP magic (the footer is written last), so a recorder that pauses
  mid-file is never read early. One that never gets its footer (the recorder crashed, the robot lost
  power) is taken once it has not changed for ``--crashed-after`` seconds (default 180): everything before
  the damage is salvaged, and the manifest lists it under ``salvaged``.
* a ROS 2 sqlite3 bag is likewise complete only when finished (`bag_salvage.unfinished`: metadata.yaml
  written, no ``-wal``/``-journal`` beside a ``.db3``, no write lock held by another process). A ``.db3`` in
  a sub-folder without metadata.yaml is a bag being recorded: that folder is the input (so it keeps its
  name, and its shards, when metadata.yaml appears). An unfinished bag that has not changed for
  ``--crashed-after`` seconds is a crashed recording: its committed messages are read from the ``.db3``
  (topics and types from the database's own tables) and the manifest lists it under ``salvaged``.

Links in the folder that lead nowhere (a loop, a dangling target) are said once each, not at every poll.

Complete files are ingested one at a time, in path order, by `ingest_input.ingest_one`; after each, the
manifest is rewritten atomically with its ``version`` one higher (`manifest.write_manifest`), so a
training run with ``data.refresh_every`` picks the new shards up. An input already in the manifest
with the same path, size and mtime is not ingested again, so a restarted watcher resumes where it
stopped; a changed file is ingested again.

Stopping: SIGINT / SIGTERM (or `Watcher.stop` set from another thread, or ``--max-polls``) finish the
file in progress, write the manifest and return 0. The signal handler only sets a flag: it runs in the
main thread between any two bytecodes, also while that thread holds the stop event's lock in its poll
sleep, so `Event.set` there could wait for ever; the sleep is cut into slices of at most
``STOP_SLICE`` seconds that look at the flag. Only local folders are watched.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from bootstap.data.intake.ingest_input import ingest_one
from bootstap.data.robot.bag_salvage import SIDECARS, unfinished
from bootstap.data.core.inputs import Input, InputError, classify_one
from bootstap.data.store.manifest import MANIFEST, build_manifest, up_to_date, write_manifest

log = logging.getLogger(__name__)

MCAP_END = b"\x89MCAP0\r\n"  # the magic that closes a finished MCAP file, after the footer
CRASHED_AFTER = 180.0  # s: an MCAP without its footer that has not changed for this long is a crashed recording
NOT_INGESTED = ("shards", "frames")  # kinds training reads directly
STOP_SLICE = 0.2  # s: the longest a signalled watcher sleeps before it sees the stop


def signature(path: str) -> tuple | None:
    """What must stay unchanged for a file to count as written: (size, mtime_ns), per file for a folder;
    a bare ``.db3`` with its ``-wal``/``-journal`` (in WAL mode the rows land in the log, not the file)."""
    try:
        if os.path.isdir(path):
            return tuple(sorted((str(p.relative_to(path)), p.stat().st_size, p.stat().st_mtime_ns)
                                for p in Path(path).rglob("*") if p.is_file()))
        st = os.stat(path)
        if not path.endswith(".db3"):
            return st.st_size, st.st_mtime_ns
        side = [os.stat(path + s) for s in SIDECARS if os.path.exists(path + s)]
        return (st.st_size, st.st_mtime_ns, *((s.st_size, s.st_mtime_ns) for s in side))
    except OSError:  # removed or renamed between the scan and the stat
        return None


def ends_closed(path: str, kind: str) -> bool:
    """An MCAP file ends with the closing magic; a ROS 2 sqlite3 bag is finished (`bag_salvage.unfinished`);
    other kinds have no such mark (the settle rule decides)."""
    if kind == "bag":
        return not _is_sqlite_bag(path) or unfinished(path) is None
    if kind != "mcap":
        return True
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            if f.tell() < 2 * len(MCAP_END):
                return False
            f.seek(-len(MCAP_END), os.SEEK_END)
            return f.read() == MCAP_END
    except OSError:
        return False


def _is_sqlite_bag(path: str) -> bool:
    return path.endswith(".db3") or (os.path.isdir(path) and any(n.endswith(".db3") for n in os.listdir(path)))


class Watcher:
    """Polls `folder` and ingests complete recordings into `out` (see the module docstring)."""

    def __init__(self, folder: str | os.PathLike, out: str | os.PathLike, settings: dict[str, Any],
                 inputs: dict[str, dict] | None = None, prev: dict[str, Any] | None = None,
                 poll_seconds: float = 5.0, settle_seconds: float | None = None, max_polls: int | None = None,
                 clock=time.monotonic, crashed_after: float = CRASHED_AFTER) -> None:
        self.folder, self.out = os.fspath(folder), Path(out)
        self.settings = settings
        self.inputs: dict[str, dict] = dict(inputs or {})
        self.manifest = prev
        self.poll_seconds = float(poll_seconds)
        self.settle_seconds = self.poll_seconds if settle_seconds is None else float(settle_seconds)
        self.max_polls = max_polls
        self.clock = clock
        self.crashed_after = float(crashed_after)
        self.stop = threading.Event()
        self.signalled: str | None = None  # set by `on_signal`; no lock taken
        self.polls = 0
        self.ingested: list[str] = []  # inputs ingested by this watcher, in order
        self._seen: dict[str, tuple[tuple | None, float]] = {}  # path -> (signature, first time seen with it)
        self._broken: set[str] = set()  # links that lead nowhere, already said
        self.out.mkdir(parents=True, exist_ok=True)

    def _scan(self) -> list[Input]:
        broken: list[InputError] = []
        try:
            found = classify_one(self.folder, what="bootstap ingest --watch", skipped=broken)
        except InputError:  # nothing usable yet (an empty folder)
            found = []
        for e in broken:
            if e.spec not in self._broken:
                print(f"ingest --watch: skipped {e.spec}: {e.reason}", flush=True)
        self._broken = {e.spec for e in broken}  # a link mended and broken again is said again
        out = os.path.abspath(self.out)
        return sorted({self._recording(i) for i in found
                       if i.kind not in NOT_INGESTED and not os.path.abspath(i.path).startswith(out + os.sep)})

    def _recording(self, inp: Input) -> Input:
        """A ``.db3`` in a sub-folder without metadata.yaml is a ROS 2 bag being recorded: the folder is the input."""
        parent = os.path.dirname(inp.path)
        if inp.kind == "bag" and inp.path.endswith(".db3") and os.path.abspath(parent) != os.path.abspath(self.folder) \
                and not os.path.exists(os.path.join(parent, "metadata.yaml")):
            return Input("bag", parent)
        return inp

    def ready(self, inp: Input, now: float) -> bool:
        """Record this poll's observation of `inp`; True when it counts as completely written."""
        sig = signature(inp.path)
        old = self._seen.get(inp.path)
        if old is None or old[0] != sig:
            self._seen[inp.path] = (sig, now)
            return False
        if sig is None or now - old[1] < self.settle_seconds:
            return False
        # no closing magic: still being written, unless unchanged for crashed_after (a crashed recorder's log)
        return ends_closed(inp.path, inp.kind) or now - old[1] >= self.crashed_after

    def on_signal(self, signum, frame) -> None:
        """The SIGINT / SIGTERM handler: a flag and a line, nothing that takes a lock the main thread may hold."""
        self.signalled = signal.Signals(signum).name
        try:  # straight to fd 1: a print here could meet the main thread inside a print (a reentrant call)
            os.write(1, f"ingest --watch: {self.signalled}: stopping after the current file\n".encode())
        except OSError:  # stdout closed: nobody to tell, and the stop still happens
            pass

    def stopping(self) -> bool:
        return self.signalled is not None or self.stop.is_set()

    def _sleep(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while not self.stopping() and (left := end - time.monotonic()) > 0:
            self.stop.wait(min(left, STOP_SLICE))

    def poll(self) -> list[str]:
        """One scan; ingests every complete new file (stopping early when asked to). Returns their paths."""
        self.polls += 1
        done = []
        for inp in self._scan():
            if self.stopping():
                break
            key = os.path.abspath(inp.path)
            try:
                st = os.stat(inp.path)
            except OSError:
                continue
            if up_to_date(self.inputs.get(key), st.st_size, st.st_mtime_ns, self.out):
                self._seen.pop(inp.path, None)
                continue
            if not self.ready(inp, self.clock()):
                continue
            res = ingest_one(inp.path, inp.kind, str(self.out), self.settings)
            self.inputs[res["input"]] = res
            self.manifest = write_manifest(self.out / MANIFEST, build_manifest(self.settings, self.inputs, []), self.manifest)
            self._seen.pop(inp.path, None)
            done.append(inp.path)
            self.ingested.append(inp.path)
            if res["status"] == "done":
                salvaged = f"; read up to the damage: {res['salvaged']['reason']}" if res.get("salvaged") else ""
                print(f"ingest --watch: {inp.path}: {res['clips']} clips in {len(res['shards'])} shards "
                      f"(manifest version {self.manifest['version']}){salvaged}", flush=True)
            else:
                print(f"ingest --watch: skipped {inp.path}: {res.get('reason', '')}", flush=True)
        return done

    def run(self) -> int:
        """Poll until `stop` is set or `max_polls` polls are done; the manifest is written before returning."""
        while not self.stopping():
            self.poll()
            if self.max_polls is not None and self.polls >= self.max_polls:
                break
            self._sleep(self.poll_seconds)
        self.manifest = write_manifest(self.out / MANIFEST, build_manifest(self.settings, self.inputs, []), self.manifest)
        return 0


def watch_main(args, out: Path, settings: dict[str, Any], inputs: dict[str, dict], prev: dict[str, Any] | None) -> int:
    """`bootstap ingest --watch`: the checks, the signal handlers, the loop."""
    if not os.path.isdir(args.watch):
        print(f"bootstap ingest: error: --watch {args.watch}: not a folder", file=sys.stderr)
        return 2
    if args.poll_seconds <= 0 or (args.settle_seconds is not None and args.settle_seconds < 0):
        print("bootstap ingest: error: --poll-seconds must be > 0 and --settle-seconds >= 0", file=sys.stderr)
        return 2
    w = Watcher(args.watch, out, settings, inputs, prev, args.poll_seconds, args.settle_seconds, args.max_polls,
                crashed_after=args.crashed_after)
    handlers = {}
    if threading.current_thread() is threading.main_thread():
        handlers = {s: signal.signal(s, w.on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    print(f"ingest --watch: watching {args.watch} every {w.poll_seconds:g} s -> {out}", flush=True)
    try:
        rc = w.run()
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
    m = w.manifest
    print(f"ingest --watch: stopped after {w.polls} polls; {len(w.ingested)} files ingested; "
          f"{m['total_clips']} clips in {len(m['shards'])} shards (manifest version {m['version']})")
    return rc
