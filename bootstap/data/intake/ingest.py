"""`bootstap ingest INPUTS... --out DIR`: MCAP files, ROS bags and videos -> tar shards of fixed-length clips.

Each input (file, or every .mcap/video file under a folder) is one task in a process pool (`ingest_input.py`). A
task cuts consecutive, non-overlapping clips of ``--clip-len`` frames from every camera stream
(MCAP and bags: each camera topic; video: the first video stream; an image folder: its frames in
natural order at 30 fps), optionally resampled to ``--fps`` and
capped to ``--max-side``, encodes each as an H.264 mp4 and writes it with a JSON record
(source, topic, start time, fps, size, frame count, per-frame timestamps) into shards named
``<input>-<hash>-NNNNNN.tar`` (`shards.ShardWriter`: a shard appears only once complete).
Frames that do not decode are dropped and clips are cut from the runs of good frames around them
(`video_scan`); the manifest lists them per stream and the summary line counts them.

``DIR/manifest.json`` (written atomically after every finished input) lists the shards, clip
counts, total duration, per-input topics and every skipped input or stream with its reason. An
input whose path, size and mtime are recorded there is not processed again, so a rerun is a
no-op; an input interrupted mid-way is redone from scratch (its partial shards are removed first).

Inputs and ``--out`` may be URLs (``s3://bucket/prefix``, `remote.py`): inputs are read as streams, each
shard is uploaded whole once complete and the manifest after it, so the manifest lists only complete
shards; ``--storage-option KEY=VALUE`` sets `remote.StorageConf` (credentials only from the environment).
The manifest's ``version`` grows with every change (`manifest.py`). ``--watch DIR`` keeps running and
ingests each new, completely written recording under DIR (`watch.py`).
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import logging
import multiprocessing
import os
import sys
from pathlib import Path
from typing import Any

from bootstap.data.media import av_io

from bootstap.data.core import remote
from bootstap.data.core.inputs import InputError, classify_one
from bootstap.data.intake.ingest_input import ingest_one
from bootstap.data.store.manifest import MANIFEST, build_manifest, up_to_date, write_manifest
from bootstap.data.core.types import ClipSampling
from model.files import WriteFailed

log = logging.getLogger(__name__)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bootstap ingest", description=__doc__.split("\n\n")[0])
    p.add_argument("inputs", nargs="*", help="MCAP files, ROS bags (.bag, .db3, ROS 2 bag folders), video files "
                                             "(mp4/mov/mkv/webm/avi), image folders or folders of these")
    p.add_argument("--out", required=True, help="output folder or URL (s3://bucket/prefix) for shards and manifest.json")
    p.add_argument("--clip-len", type=int, default=48, help="frames per clip (default 48)")
    p.add_argument("--fps", type=float, default=None, help="resample to this rate (default: source rate)")
    p.add_argument("--max-side", type=int, default=None, help="cap the longer image side (default: source size)")
    p.add_argument("--topics", nargs="+", default=None, help="MCAP / bag topics, names or globs (default: every camera topic)")
    p.add_argument("--clips-per-shard", type=int, default=64, help="clips per tar shard (default 64)")
    p.add_argument("--workers", type=int, default=min(4, os.cpu_count() or 1), help="worker processes")
    p.add_argument("--storage-option", action="append", default=[], metavar="KEY=VALUE",
                   help="object-storage option (endpoint_url, anon, region, or an fsspec keyword; repeatable); "
                        "credentials only from the environment")
    p.add_argument("--watch", metavar="DIR", default=None,
                   help="keep running: ingest every new, completely written recording under DIR (bootstap/data/intake/watch.py)")
    p.add_argument("--poll-seconds", type=float, default=5.0, help="--watch: seconds between scans (default 5)")
    p.add_argument("--settle-seconds", type=float, default=None,
                   help="--watch: a file must keep its size and mtime this long (default: one poll)")
    p.add_argument("--max-polls", type=int, default=None, help="--watch: stop after this many scans (default: never)")
    p.add_argument("--crashed-after", type=float, default=180.0, metavar="SECONDS",
                   help="--watch: an MCAP without its footer, or a ROS 2 bag not closed (no metadata.yaml, a -wal "
                        "beside its .db3, a write lock held), that has not changed for this long is a crashed "
                        "recording: ingest what it holds (default 180)")
    return p


def settings_diff(old: dict[str, Any], new: dict[str, Any]) -> str:
    """Only the settings that differ, as `--flag THERE -> NOW` (keys without a flag by name)."""
    flag = {"clip_len": "--clip-len", "fps": "--fps", "max_side": "--max-side", "topics": "--topics",
            "clips_per_shard": "--clips-per-shard"}
    parts = [f"{flag.get(k, k)} {json.dumps(old.get(k))} there, {json.dumps(new.get(k))} now"
             for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
    return "; ".join(parts)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if bool(args.inputs) == bool(args.watch):
        print("bootstap ingest: error: give INPUTS or --watch DIR (not both)", file=sys.stderr)
        return 2
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s")
    try:
        ClipSampling(length=args.clip_len, fps=args.fps, max_side=args.max_side)
        if args.clips_per_shard < 1:
            raise ValueError(f"--clips-per-shard must be >= 1, got {args.clips_per_shard}")
    except ValueError as e:
        print(f"bootstap ingest: error: {e}", file=sys.stderr)
        return 2
    try:
        remote.configure(remote.conf_from_pairs(args.storage_option))
    except ValueError as e:
        print(f"bootstap ingest: error: {e}", file=sys.stderr)
        return 2
    out = args.out
    try:
        remote.makedirs(out)
    except OSError as e:  # a file in the way, no permission, an unreachable store (RemoteError is an OSError)
        print(f"bootstap ingest: error: --out {out}: cannot create the folder ({e.strerror or e})", file=sys.stderr)
        return 2
    settings = {"clip_len": args.clip_len, "fps": args.fps, "max_side": args.max_side, "topics": args.topics,
                "clips_per_shard": args.clips_per_shard, "encoder": av_io.encoder_name()}
    mpath = remote.join(out, MANIFEST)
    inputs: dict[str, dict] = {}
    prev = None
    if remote.exists(mpath):
        try:
            prev = json.loads(remote.read_text(mpath))
        except Exception as e:
            print(f"bootstap ingest: error: {mpath}: unreadable manifest ({e})", file=sys.stderr)
            return 2
        if prev.get("settings") != settings:
            print(f"bootstap ingest: error: {out} was made with other settings ({settings_diff(prev.get('settings') or {}, settings)}); "
                  "use another --out, or the same settings", file=sys.stderr)
            return 2
        inputs = prev.get("inputs", {})
    for tmp in remote.glob(remote.join(out, "*.tmp"), hidden=True):  # an interrupted shard or manifest write
        remote.remove(tmp)
    try:
        if args.watch:
            from bootstap.data.intake.watch import watch_main

            if remote.is_url(out):
                print(f"bootstap ingest: error: --watch needs a local --out folder, got {out}", file=sys.stderr)
                return 2
            return watch_main(args, Path(out), settings, inputs, prev)
        return _batch(args, out, settings, inputs, prev)
    except WriteFailed as e:  # a shard or the manifest: the manifest on disk still lists only complete shards
        print(f"bootstap ingest: error: {e.strerror or e}", file=sys.stderr)
        return 2


def _batch(args: argparse.Namespace, out: str, settings: dict[str, Any], inputs: dict[str, dict],
           prev: dict[str, Any] | None) -> int:
    """The inputs given: each one not up to date is ingested, the manifest rewritten after each."""
    mpath = remote.join(out, MANIFEST)
    found, missing, broken = [], [], []
    for spec in args.inputs:
        try:
            found += classify_one(spec, what="bootstap ingest", skipped=broken)
        except InputError as e:
            missing.append(spec)
            print(f"{e}", file=sys.stderr)
    for e in broken:  # links that lead nowhere, inside a folder: said once each, the rest is ingested
        print(f"bootstap ingest: skipped {e.spec}: {e.reason}", file=sys.stderr)
    files = [i.path for i in dict.fromkeys(found)]
    kinds = {i.path: i.kind for i in found}
    todo = []
    for f in files:
        key, (size, mtime_ns) = remote.abspath(f), remote.stat(f)
        if up_to_date(inputs.get(key), size, mtime_ns, out):
            continue
        kind = kinds[f]
        if kind == "shards":
            why = "already a tar shard (train on it directly)"
            inputs[key] = {"input": key, "kind": kind, "size": size, "mtime_ns": mtime_ns, "status": "skipped",
                           "reason": why, "shards": [], "clips": 0, "duration_s": 0.0, "topics": {}, "skipped": []}
            continue
        todo.append((f, kind))

    def record(res: dict[str, Any]) -> None:
        nonlocal prev
        inputs[res["input"]] = res
        if res["status"] != "done":
            log.warning("ingest: skipped %s: %s", res["input"], res.get("reason"))
        prev = write_manifest(mpath, build_manifest(settings, inputs, missing), prev)

    from tqdm import tqdm

    with tqdm(total=len(todo), desc="ingest", unit="file", disable=None) as bar:
        if args.workers <= 1 or len(todo) <= 1:
            for f, kind in todo:
                record(ingest_one(f, kind, str(out), settings))
                bar.update()
        else:
            # spawn, not fork: a forked child inherits OpenCV/FFmpeg thread-pool locks and can deadlock
            ctx = multiprocessing.get_context("spawn")
            failed: WriteFailed | None = None
            with cf.ProcessPoolExecutor(max_workers=min(args.workers, len(todo)), mp_context=ctx) as pool:
                futs = {pool.submit(ingest_one, f, kind, str(out), settings): f for f, kind in todo}
                for fut in cf.as_completed(futs):
                    if fut.cancelled():
                        continue
                    try:
                        record(fut.result())
                    except WriteFailed as e:  # no more room: the inputs not started wait for the next run
                        failed = failed or e
                        for other in futs:
                            other.cancel()
                    except Exception as e:  # the worker process died (e.g. a decoder crash)
                        f = futs[fut]
                        size, mtime_ns = remote.stat(f)
                        record({"input": remote.abspath(f), "kind": kinds[f], "size": size, "mtime_ns": mtime_ns,
                                "status": "failed", "reason": f"worker failed: {type(e).__name__}", "shards": [],
                                "clips": 0, "duration_s": 0.0, "topics": {}, "skipped": []})
                    bar.update()
            if failed is not None:
                raise failed
    manifest = write_manifest(mpath, build_manifest(settings, inputs, missing), prev)
    n_ok = sum(r["status"] == "done" for r in inputs.values())
    print(f"ingest: {manifest['total_clips']} clips in {len(manifest['shards'])} shards from {n_ok} inputs "
          f"({len(manifest['skipped'])} skipped, {manifest['dropped_frames']} frames dropped"
          + (f", {len(manifest['salvaged'])} read up to the damage" if manifest["salvaged"] else "") + f") -> {out}")
    for item in manifest["skipped"]:
        print(f"  skipped {item['item']}: {item['reason']}")
    for item in manifest["salvaged"]:
        print(f"  read up to the damage {item['item']}: {item['reason']}")
    return 0 if n_ok or not files else 1
