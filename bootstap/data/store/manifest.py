"""The ingest manifest (``DIR/manifest.json``): its version stamp and the shard list it puts in force.

`bootstap ingest` (batch or ``--watch``) rewrites the manifest after every finished input. Two fields
make it usable by a training run that re-reads it while it grows:

* ``version``: 1 for the first manifest, +1 on every write that changes anything; a write that
  changes nothing (a rerun with nothing to do) keeps the version, so the file stays byte-identical.
* per shard, ``added``: the version at which the shard first appeared; kept across rewrites.

`shard_list` orders shards by (``added``, name): a later version's list starts with the earlier
version's, so readers that adopt different versions still agree on every shard's index (the key of
the (rank, worker) split in `partition.py`).

A spec names a manifest when it is a file called ``manifest.json`` or a folder holding one
(`inputs.classify` gives such a folder as its manifest, not as its tar files).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from bootstap.data.core.inputs import MANIFEST_NAME as MANIFEST
from bootstap.data.core.inputs import paths_of
from bootstap.data.core import remote
from model.files import WriteFailed


def is_manifest(path: str | os.PathLike) -> bool:
    return Path(path).name == MANIFEST


def stamp(manifest: dict[str, Any], prev: dict[str, Any] | None) -> dict[str, Any]:
    """`manifest` with ``version`` and per-shard ``added`` set relative to the previous manifest `prev`."""
    out = json.loads(json.dumps(manifest))  # plain JSON values, comparable with a manifest read back
    old = int(prev.get("version", 0)) if prev else 0
    added = {s["name"]: int(s.get("added", old)) for s in (prev or {}).get("shards", [])}
    for s in out["shards"]:
        s["added"] = added.get(s["name"], old + 1)
    out["version"] = old
    if prev is None or out != prev:
        out["version"] = old + 1
    return out


def write_manifest(path: str | os.PathLike, manifest: dict[str, Any], prev: dict[str, Any] | None) -> dict[str, Any]:
    """Stamp (`stamp`) and write atomically; returns what was written (the next call's `prev`). A write that
    fails is `model.files.WriteFailed` naming the manifest; the previous manifest is left as it was."""
    out = stamp(manifest, prev)
    try:
        remote.write_json(path, out, indent=1, sort_keys=True)  # a local temp + rename, or one PUT
    except OSError as e:
        if not remote.is_url(path):  # a temp file whose clean-up failed too (closing it flushed into the same fault)
            for tmp in Path(path).parent.glob(f".{Path(path).name}.*.tmp"):
                tmp.unlink(missing_ok=True)
        if isinstance(e, WriteFailed):
            raise
        raise WriteFailed(e.errno, f"could not write {path}: {e.strerror or e}") from None
    return out


def read_manifest(path: str | os.PathLike) -> dict[str, Any]:
    """The manifest at `path`; `ValueError` naming the file when it is not a readable manifest."""
    try:
        m = json.loads(remote.read_text(path))
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: unreadable manifest ({type(e).__name__}: {e})"[:300]) from None
    if not isinstance(m, dict) or not isinstance(m.get("shards"), list):
        raise ValueError(f"{path}: not a `bootstap ingest` manifest (no 'shards' list)")
    return m


def shard_list(path: str | os.PathLike) -> tuple[int, list[str]]:
    """(version, shard paths in (added, name) order) of the manifest at `path`; names are relative to its folder."""
    m = read_manifest(path)
    folder = remote.parent(path)
    version = int(m.get("version", 1))
    shards = sorted(m["shards"], key=lambda s: (int(s.get("added", 1)), s["name"]))
    return version, [remote.join(folder, s["name"]) for s in shards]


def list_shards(specs: list[str], on_missing) -> tuple[dict[str, int], list[str]]:
    """({manifest: version}, shard paths) of shard specs: manifests give their lists (`shard_list`), other
    specs their tar files (`inputs.paths_of`); a spec with none, or an unreadable manifest, goes to
    ``on_missing(spec, why)``. No path twice."""
    versions: dict[str, int] = {}
    out: list[str] = []
    for path in paths_of(specs, ("shards",), on_missing):
        if not is_manifest(path):
            out.append(path)
            continue
        try:
            versions[path], listed = shard_list(path)
        except ValueError as e:
            on_missing(path, str(e))
            continue
        out += listed
    return versions, list(dict.fromkeys(out))


def build_manifest(settings: dict[str, Any], inputs: dict[str, dict], missing: list[str]) -> dict[str, Any]:
    shards, skipped = [], [{"item": m, "reason": "no such file"} for m in missing]
    salvaged = []  # damaged inputs whose frames before the damage were used (a crashed recorder's log)
    for key in sorted(inputs):
        r = inputs[key]
        if r.get("salvaged") and r["status"] == "done":
            salvaged.append(r["salvaged"])
        shards += [{"name": s["name"], "clips": s["clips"], "input": key} for s in r["shards"]]
        if r["status"] != "done":
            skipped.append({"item": key, "reason": r.get("reason", "")})
        skipped += r.get("skipped", [])
    return {
        "version": 1,
        "settings": settings,
        "shards": sorted(shards, key=lambda s: s["name"]),
        "total_clips": sum(s["clips"] for s in shards),
        "total_duration_s": round(sum(r["duration_s"] for r in inputs.values()), 6),
        "inputs": {k: inputs[k] for k in sorted(inputs)},
        "skipped": skipped,
        "salvaged": salvaged,
        "dropped_frames": dropped_frames(inputs),
    }


def dropped_frames(inputs: dict[str, dict]) -> int:
    """Frames left out of the clips because they did not decode, over every input and stream."""
    return sum(len(t.get("dropped_frames", t.get("bad_frames", []))) for r in inputs.values()
               for t in r.get("topics", {}).values())


def up_to_date(old: dict[str, Any] | None, size: int, mtime_ns: int, out: str | os.PathLike) -> bool:
    """Whether the manifest entry `old` still describes the input of this size and mtime (its shards all present)."""
    return bool(old) and old["status"] in ("done", "skipped") and old["size"] == size and \
        old["mtime_ns"] == mtime_ns and all(remote.exists(remote.join(out, s["name"])) for s in old["shards"])
