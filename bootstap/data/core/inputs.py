"""The one rule from user input to data: specs (files, folders, globs, brace patterns) -> typed inputs.

    classify(["logs/*.mcap", "videos/", "shards/real-{000..015}.tar"])
    # [Input(kind='mcap', path='logs/a.mcap'), Input(kind='video', path='videos/cat.mp4'), ...]

Kinds: ``video`` (a video file), ``frames`` (a folder of images: one stream), ``shards`` (a tar
shard written by `bootstap ingest`), ``mcap`` (an MCAP log), ``bag`` (a ROS 1 ``.bag``, a ROS 2
``.db3``, or a ROS 2 bag folder: metadata.yaml beside its .db3/.mcap files). Rules:

* A spec is expanded with brace patterns (``{000..015}``, ``{a,b}``) first, then globs
  (``*``, ``?``, ``[...]``, ``**``). A spec that matches nothing is an `InputError` naming it.
* A file is classified by its extension; a file with an unknown extension by its first bytes
  (MCAP magic, tar header), else it is handed to the video reader, which says what it is not.
* A folder is searched recursively: tar shards, MCAP logs, bags and video files in it are inputs of
  their kinds, and every folder that holds images is one ``frames`` input. A ROS 2 bag folder is
  one ``bag`` input (its files are not searched). Symlinked folders are not followed (no loops).
  A FIFO, socket or device file (a folder's or given by name) is left out with one line, unopened
  (`special_file`: opening a FIFO nobody writes to blocks for ever).
  A folder made by `bootstap ingest` (one holding ``manifest.json``) gives
  its manifest as its ``shards`` input instead of its tar files (the manifest lists the complete
  shards, and a source re-reading it sees new ones: `manifest.py`, ``data.refresh_every``).
* A spec may be an fsspec URL (``s3://bucket/shards/*.tar``, ``gs://``, ``https://``, ``memory://``,
  ``file://``): expanded by the store's listing, classified the same way over a stream
  (`bootstap.data.core.remote`); image folders are local only.

Training, pretraining, eval-unlabeled, ingest and inspect all go through `classify`; the sources
(`sources.build_clip_source`) are built from its output.
"""

from __future__ import annotations

import dataclasses
import errno
import glob
import logging
import os
import re
import stat
from pathlib import Path
from typing import Iterable, Sequence

from bootstap.data.core import remote

log = logging.getLogger(__name__)

MCAP_EXTS = (".mcap",)
VIDEO_EXTS = (".mp4", ".mov", ".mkv", ".webm", ".avi")
IMAGE_EXTS = (".png", ".jpg", ".jpeg")
SHARD_EXTS = (".tar",)
BAG_EXTS = (".bag", ".db3")
BAG_STORAGE_EXTS = (".db3", ".mcap", ".db3.zstd", ".mcap.zstd")  # files of a ROS 2 bag folder
KINDS = ("video", "frames", "shards", "mcap", "bag")
MCAP_MAGIC = b"\x89MCAP"
MANIFEST_NAME = "manifest.json"  # the shard list `bootstap ingest` writes (bootstap/data/store/manifest.py)

_BRACE = re.compile(r"\{([^{}]*)\}")


class InputError(ValueError):
    """A spec that matches nothing usable; the message is one line naming it: '<what>: <spec> <reason>'."""

    def __init__(self, what: str, spec: str, reason: str) -> None:
        super().__init__(f"{what}: {spec} {reason}")
        self.spec, self.reason = spec, reason


@dataclasses.dataclass(frozen=True, order=True)
class Input:
    kind: str  # one of KINDS
    path: str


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


def expand(spec: str | os.PathLike) -> list[str]:
    """Existing paths a spec names: braces, then globs; a plain path if it exists. Sorted."""
    hits: list[str] = []
    for pat in expand_braces(os.fspath(spec)):
        if glob.has_magic(pat):
            hits += remote.glob(pat)  # local paths: glob.glob(recursive=True); URLs: the store's listing
        elif remote.exists(pat):
            hits.append(pat)
    return list(dict.fromkeys(hits))


def is_bag_folder(names: Iterable[str]) -> bool:
    """Whether a folder holding these file names is a ROS 2 bag (metadata.yaml + storage files)."""
    names = list(names)
    return "metadata.yaml" in names and any(n.lower().endswith(BAG_STORAGE_EXTS) for n in names)


def is_bag_dir(path: str | os.PathLike) -> bool:
    try:
        return os.path.isdir(path) and is_bag_folder(os.listdir(path))
    except OSError:
        return False


def sniff(path: str) -> str:
    """The kind of a file from its extension, else from its first bytes (default: video); 'bag' for a
    ROS 2 bag folder."""
    if Path(path).name == MANIFEST_NAME:
        return "shards"
    ext = Path(path).suffix.lower()
    if ext in BAG_EXTS or is_bag_dir(path):
        return "bag"
    if ext in MCAP_EXTS:
        return "mcap"
    if ext in SHARD_EXTS:
        return "shards"
    if ext in VIDEO_EXTS:
        return "video"
    try:
        with remote.open_read(path) as f:
            head = f.read(512)
    except OSError:
        return "video"
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if len(head) >= 262 and head[257:262] == b"ustar":
        return "shards"
    return "video"


def broken_link(path: str) -> str | None:
    """Why a local path is a link that leads nowhere (a loop, a dangling target), or None."""
    if remote.is_url(path) or not os.path.islink(path):
        return None
    try:
        os.stat(path)
    except OSError as e:
        return "is a symbolic-link loop" if e.errno == errno.ELOOP else f"is a dangling symbolic link ({e.strerror})"
    return None


_SPECIAL = ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
            (stat.S_ISBLK, "a block device"))


def special_file(path: str) -> str | None:
    """Why a local path is no regular file (a FIFO, a socket, a device), or None. Opening a FIFO that nobody
    writes to blocks for ever, and a signal cannot end it (Python retries the interrupted open): such paths are
    left out at scan time, before any reader touches them."""
    if remote.is_url(path):
        return None
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None  # a missing file or a link that leads nowhere: `broken_link` and the readers say so
    for test, what in _SPECIAL:
        if test(mode):
            return f"is {what}, not a regular file"
    return None


def _walk(folder: str, broken: list[tuple[str, str]] | None = None) -> list[Input]:
    """The inputs under a folder; links that lead nowhere go to `broken` as (path, reason), not into the list."""
    found: list[Input] = []
    for root, dirs, files in remote.walk(folder):  # followlinks=False: a symlink loop cannot recurse
        dirs.sort()
        if is_bag_folder(files):  # a ROS 2 bag: one input, not a folder of loose files
            found.append(Input("bag", root))
            dirs[:] = []
            continue
        exts = [Path(f).suffix.lower() for f in files]
        if any(e in IMAGE_EXTS for e in exts) and not remote.is_url(root):  # image folders: local only
            found.append(Input("frames", root))
        listed = MANIFEST_NAME in files  # its tar files come through the manifest
        if listed:
            found.append(Input("shards", os.path.join(root, MANIFEST_NAME)))
        for name, ext in sorted(zip(files, exts)):
            if listed and ext in SHARD_EXTS:
                continue
            kind = ("shards" if ext in SHARD_EXTS else "mcap" if ext in MCAP_EXTS else "bag" if ext in BAG_EXTS
                    else "video" if ext in VIDEO_EXTS else None)
            path = os.path.join(root, name)
            why = (broken_link(path) or special_file(path)) if kind else None
            if why:
                if broken is not None:
                    broken.append((path, why))
                continue
            if kind:
                found.append(Input(kind, path))
    return found


def classify_one(spec: str | os.PathLike, kinds: Sequence[str] = KINDS, what: str = "input",
                 skipped: list[InputError] | None = None) -> list[Input]:
    """The inputs of one spec, restricted to ``kinds``; `InputError` if there are none. Links inside a folder
    that lead nowhere (a loop, a dangling target) are left out and go to ``skipped`` (else a warning)."""
    spec = os.fspath(spec)
    try:
        hits = expand(spec)
        if not hits:
            plain = not glob.has_magic(spec) and expand_braces(spec) == [spec]
            why = broken_link(spec) if plain else None
            raise InputError(what, spec, why or ("does not exist" if plain else "matches no file"))
        found: list[Input] = []
        broken: list[tuple[str, str]] = []
        for hit in hits:
            if remote.isdir(hit):
                found += _walk(hit, broken)
            elif special_file(hit):  # never opened (sniff would block on a FIFO)
                broken.append((hit, special_file(hit)))
            else:
                found.append(Input(sniff(hit), hit))
        if not found and broken and len(hits) == 1 and not remote.isdir(hits[0]):
            raise InputError(what, *broken[0])
        for path, why in broken:
            if skipped is not None:
                skipped.append(InputError(what, path, why))
            else:
                log.warning("skipped %s: %s", path, why)
    except remote.RemoteError as e:  # no permission, unreachable endpoint, ...: one line naming the URL
        raise InputError(what, spec, f"cannot be read ({str(e).removeprefix(spec + ': ')})") from None
    if any(i.kind == "bag" and remote.is_url(i.path) for i in found):  # rosbags reads local files only
        raise InputError(what, spec, "is or holds a ROS bag; bags are read from local files only (copy it, "
                                     "or `bootstap ingest` it to shards)")
    bags = {os.path.normpath(i.path) for i in found if i.kind == "bag" and os.path.isdir(i.path)}
    if bags:  # 'logs/**' also lists the files of a ROS 2 bag folder: the folder is the input, once
        found = [i for i in found if os.path.normpath(os.path.dirname(i.path)) not in bags]
    kept = [i for i in found if i.kind in kinds]
    if not kept:
        if remote.isdir(hits[0]) and not found:
            raise InputError(what, spec, "is a folder with no video, image, tar, MCAP or bag file in it")
        got = sorted({i.kind for i in found})
        raise InputError(what, spec, f"holds {'/'.join(got) or 'nothing'}, expected {' or '.join(kinds)}")
    return kept


def classify(specs: Iterable[str | os.PathLike] | str | os.PathLike, kinds: Sequence[str] = KINDS,
             what: str = "input") -> list[Input]:
    """Every input of ``specs`` (in spec order, each spec's hits sorted, no duplicates)."""
    if isinstance(specs, (str, os.PathLike)):
        specs = [specs]
    out: list[Input] = []
    for spec in specs:
        out += classify_one(spec, kinds, what)
    return list(dict.fromkeys(out))


def classify_lenient(specs: Iterable[str | os.PathLike], kinds: Sequence[str] = KINDS,
                     what: str = "input") -> tuple[list[Input], list[InputError]]:
    """As `classify`, except that a folder with nothing of ``kinds`` in it is returned as an error to warn
    about instead of raised, as long as another spec gives inputs (a path that does not exist still raises)."""
    out: list[Input] = []
    empty: list[InputError] = []
    for spec in specs:
        try:
            out += classify_one(spec, kinds, what, skipped=empty)
        except InputError as e:
            if not os.path.isdir(os.fspath(spec)):
                raise
            empty.append(e)
    if not out and empty:
        raise empty[0]
    return list(dict.fromkeys(out)), empty


def by_kind(inputs: Iterable[Input]) -> dict[str, list[str]]:
    """{kind: [path, ...]} for the kinds present, in `KINDS` order."""
    groups: dict[str, list[str]] = {}
    for kind in KINDS:
        paths = [i.path for i in inputs if i.kind == kind]
        if paths:
            groups[kind] = paths
    return groups


def paths_of(specs: Iterable[str | os.PathLike], kinds: Sequence[str], on_missing=None) -> list[str]:
    """Paths of ``kinds`` under ``specs``, for the sources: a spec with none goes to ``on_missing(spec, why)``
    (or raises when it is None)."""
    out: list[str] = []
    for spec in specs:
        try:
            out += [i.path for i in classify_one(spec, kinds)]
        except InputError as e:
            if on_missing is None:
                raise
            on_missing(os.fspath(spec), e.reason)
    return list(dict.fromkeys(out))


__all__ = ["Input", "InputError", "KINDS", "MCAP_EXTS", "VIDEO_EXTS", "IMAGE_EXTS", "SHARD_EXTS", "BAG_EXTS", "MCAP_MAGIC",
           "expand_braces", "expand", "is_bag_dir", "is_bag_folder", "special_file", "sniff", "classify",
           "classify_lenient", "classify_one", "by_kind", "paths_of"]
