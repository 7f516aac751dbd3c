"""`bootstap label INPUT --out SET.pkl`: label points on your own footage in a local page -> a TAP-Vid set.

    bootstap label /data/my_log.mcap --topic /camera/front --out sets/my_log.pkl     # serves the page
    bootstap label /data/my_log.mcap --out sets/my_log.pkl --export-cvat my_log.xml  # tracks for CVAT
    bootstap label /data/my_log.mcap --out sets/my_log.pkl --import-cvat cvat.xml    # tracks from CVAT
    bootstap eval data.path=sets/my_log.pkl 'eval.checkpoints=[bundled:ego-long,runs/mine/export/teacher.pt]'

INPUT: a video, an image folder, an MCAP log or a ROS bag (`bootstap.label.clips`: ``--clips`` clips of
``--clip-len`` frames on ingest's grid, spread over the input). The page (`bootstap.label.server`,
http://127.0.0.1:8765/) shows one clip at a time; a click adds a point that the tracker (``--checkpoint``,
default the bundled model, as `bootstap track`) follows both ways, a drag corrects it, and the keys mark
occlusion and accept it. Beside SET.pkl: ``SET.label.json`` (the work, saved at every edit; running the
same command again resumes) and ``SET.json`` (keyframes and provenance), both written with the pickle on
"Export", on Ctrl+C, and by ``--no-serve``. Only accepted points go into the set.
"""

from __future__ import annotations

import argparse
import errno
import ipaddress
import os
import signal
import sys
import tempfile
from pathlib import Path
from typing import Any

from bootstap.label.clips import DEFAULT_LONG_SIDE, FrameSize
from model.files import WriteFailed

PROG = "bootstap label"
DEFAULT_PORT = 8765


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0].split(": ", 1)[1])
    p.add_argument("input", help="a video file, an image folder, an MCAP log or a ROS bag (.bag, .db3, bag folder)")
    p.add_argument("--out", type=Path, required=True,
                   help="the labeled set, a TAP-Vid pickle (SET.pkl); SET.label.json and SET.json go beside it")
    p.add_argument("--topic", default=None, help="MCAP / bag: the camera topic (default: the log's only one)")
    p.add_argument("--clip-len", type=int, default=48, help="frames per clip (default 48, as ingest)")
    p.add_argument("--clips", type=int, default=5, help="clips to label, spread over the input (default 5)")
    p.add_argument("--size", default=str(DEFAULT_LONG_SIDE),
                   help=f"frame size of the set: N caps the longer side at N px (default {DEFAULT_LONG_SIDE}; never "
                        "upscaled), WxH is exact, 'source' keeps the recorded size")
    p.add_argument("--checkpoint", default=None, help="the proposing tracker: any checkpoint `bootstap export` reads "
                                                      "(default: the bundled model)")
    p.add_argument("--refine", choices=("none", "zncc"), default="none", help="refine the tracker's positions")
    p.add_argument("--device", default="cpu")
    p.add_argument("--host", default=None, help="listen on this address instead of 127.0.0.1 (anyone who can reach "
                                                "it can edit the labels)")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"default {DEFAULT_PORT}; 0: any free port")
    p.add_argument("--import-cvat", type=Path, default=None, metavar="FILE.xml",
                   help="add the point tracks of a 'CVAT for video 1.1' file, write the set, exit")
    p.add_argument("--export-cvat", type=Path, default=None, metavar="FILE.xml",
                   help="write every point as 'CVAT for video 1.1' tracks, exit")
    p.add_argument("--no-serve", action="store_true", help="write SET.pkl and SET.json from the saved work, exit")
    return p


def loopback(host: str) -> bool:
    try:
        return host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name: it may reach other machines
        return False


def fail(msg: str) -> int:
    print(f"{PROG}: error: {msg}", file=sys.stderr)
    return 2


def writable(path: Path, flag: str) -> str | None:
    """Why ``path`` cannot be written (its folder is made if missing), or None."""
    if path.is_dir():
        return f"{flag} {path} is a folder; give a file name"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        return f"{flag} {path}: cannot write in {path.parent} ({e.strerror or e})"
    return None


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    for flag, value, low in (("--clip-len", args.clip_len, 2), ("--clips", args.clips, 1)):
        if value < low:
            return fail(f"{flag} must be >= {low}, got {value}")
    if not 0 <= args.port <= 65535:
        return fail(f"--port must be in 0-65535, got {args.port}")
    try:
        size = FrameSize.parse(args.size)
    except ValueError as e:
        return fail(str(e))
    for flag, path in (("--out", args.out), ("--export-cvat", args.export_cvat)):
        problem = path is not None and writable(path, flag)
        if problem:
            return fail(problem)
    if args.import_cvat is not None and not args.import_cvat.is_file():
        return fail(f"--import-cvat {args.import_cvat}: no such file")
    serving = not (args.no_serve or args.import_cvat or args.export_cvat)
    sock = None
    if serving:
        from bootstap.label.server import listen

        host = args.host or "127.0.0.1"
        try:  # before anything slow: a port in use fails at once
            sock = listen(host, args.port)
        except OSError as e:
            why = "is in use" if e.errno == errno.EADDRINUSE else f"cannot be opened ({e.strerror or e})"
            return fail(f"port {args.port} on {host} {why} (--port N, or --port 0 for any free port)")
    try:
        return _run(args, size, sock)
    except KeyboardInterrupt:  # Ctrl+C before the page is up: nothing was changed
        print(f"\n{PROG}: stopped", file=sys.stderr)
        return 130
    except WriteFailed as e:  # the sidecar, the set or the CVAT file (a full disk, no permission): it names the file
        return fail(e.strerror or str(e))
    finally:
        if sock is not None:
            sock.close()


def _run(args: argparse.Namespace, size: FrameSize, sock: Any) -> int:
    from bootstap.label.clips import read_clips
    from bootstap.label.cvat import CvatError, export_cvat, import_cvat
    from bootstap.label.export import write_set
    from bootstap.label.session import Session, SessionError, sidecar_path

    try:
        clips, src = read_clips(args.input, args.topic, args.clip_len, args.clips, size)
    except ValueError as e:
        return fail(str(e))
    for note in src.notes:
        print(f"{PROG}: {args.input}: {note}")
    settings = {"input": src.path, "topic": src.topic, "clip_len": args.clip_len, "clips": args.clips,
                "size": str(size)}
    provenance: dict[str, Any] = {**src.describe(), "checkpoints": [], "refine": []}
    proposer = None
    if sock is not None:
        proposer, described = _proposer(args, [c.frames for c in clips])
        if proposer is None:
            return fail(described)
        provenance.update(checkpoints=[described], refine=[args.refine])
    try:
        session = Session.open(clips, settings, sidecar_path(args.out), proposer, provenance)
    except SessionError as e:
        return fail(str(e))
    h, w = clips[0].size_hw
    print(f"{PROG}: {len(clips)} clips of {args.clip_len} frames at {w}x{h} from {args.input}"
          + (f" ({src.topic})" if src.topic else "") + f"; work in {session.path}")

    def export() -> dict[str, Any]:
        n = write_set(session, args.out)
        counts = session.counts()
        where = f"wrote {args.out} ({n['points']} accepted points in {n['videos']} clips)" if n["videos"] else \
            f"no accepted point yet: {args.out} not written (the work is in {session.path})"
        return {**n, "message": where, "counts": counts, "out": str(args.out)}

    try:
        if args.import_cvat:
            c = import_cvat(session, args.import_cvat)
            print(f"{PROG}: {args.import_cvat}: {c['points']} points from {c['tracks']} point tracks"
                  + (f"; {c['skipped']} tracks visible in no clip" if c["skipped"] else "")
                  + (f"; {c['other_shapes']} tracks of other shapes left out" if c["other_shapes"] else ""))
        if args.export_cvat:
            n = export_cvat(session, args.export_cvat)
            print(f"{PROG}: wrote {n} point tracks to {args.export_cvat}")
        if sock is None:
            if args.import_cvat or args.no_serve:
                print(f"{PROG}: {export()['message']}")
            return 0
    except CvatError as e:
        return fail(str(e))
    return _serve(args, session, sock, export)


def _proposer(args: argparse.Namespace, frames: list) -> tuple[Any, str]:
    """(Proposer, checkpoint description), or (None, the reason) when the checkpoint does not load."""
    from bootstap.label.propose import Proposer
    from model.checkpoint import CheckpointError
    from model.tracker import Tracker
    from model.weights import load_model

    try:
        model, described = load_model(args.checkpoint)
    except (CheckpointError, FileNotFoundError, OSError) as e:
        return None, f"--checkpoint {args.checkpoint}: {e}"
    kw = {} if args.refine == "none" else {"refine": args.refine}
    tracker = Tracker(model, device=args.device, **kw)
    tracker.track(frames[0][:2], [[0.0, 0.5, 0.5]], online=False)  # the first model call is slow: not on the first click
    return Proposer(tracker, frames), described


def _serve(args: argparse.Namespace, session: Any, sock: Any, export: Any) -> int:
    from bootstap.label.server import address, create_app, serve

    app = create_app(session, export)
    host = args.host or "127.0.0.1"
    if args.host and not loopback(args.host):
        print(f"{PROG}: warning: listening on {args.host}, not only on this machine: anyone who can reach it can "
              "see the frames and edit the labels (no password)", file=sys.stderr)
    print(f"{PROG}: open {address(sock, host)}  (Ctrl+C writes {args.out} and stops)", flush=True)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # kill: the same clean stop as Ctrl+C
    try:
        serve(app, sock, host)
    except (KeyboardInterrupt, SystemExit):
        pass
    for sig in (signal.SIGINT, signal.SIGTERM):  # a second Ctrl+C does not cut the set's write short
        signal.signal(sig, signal.SIG_IGN)
    print(f"\n{PROG}: {export()['message']}", flush=True)
    return 0
