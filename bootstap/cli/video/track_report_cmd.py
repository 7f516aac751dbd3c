"""`bootstap track-report VIDEO [VIDEO ...]`: is the tracker holding on long footage, with no labels?

An n x n grid of points at frame 0 of every video is tracked by Lucas-Kanade (a strong reference for camera
motion on textured footage), the static baseline and each checkpoint (with ``--refine`` also each checkpoint
with the full-resolution refinement, ``NAME+zncc``). The metrics are those of
`bootstap.evaluation.long_footage`; ``--boomerang`` plays each video forward then backward, so the camera
comes back and every point should end where it started (the return error). Writes ``report.json``,
``report.md`` (the table printed to stdout) and one contact sheet per video and tracker into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
import time
from pathlib import Path

import numpy as np

from bootstap.evaluation import long_footage as lf

PROG = "bootstap track-report"
COLUMNS = ("video", "tracker", "axis-aligned %", "late axis-aligned %", "axis-only %", "late axis-only %",
           "median px to LK", "return error px", "tracked at end %", "mean move px")


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description=(
        "Label-free report on long footage: per video and tracker (Lucas-Kanade, static, each checkpoint), "
        "the share of axis-aligned and axis-only moves (whole clip and last third), the median distance to "
        "Lucas-Kanade, the share of points tracked at the end and, with --boomerang, the return error."))
    p.add_argument("videos", nargs="+", metavar="VIDEO",
                   help="video files or folders of frames (or URLs the data readers open, e.g. s3://)")
    p.add_argument("--checkpoint", nargs="+", action="extend", default=None, metavar="CKPT",
                   help="checkpoint(s), repeatable; any file `bootstap export` reads or bundled:NAME "
                        "(default: the bundled default model, as `bootstap track` uses)")
    p.add_argument("--refine", action="store_true",
                   help="also report each checkpoint with the full-resolution refinement (NAME+zncc)")
    p.add_argument("--window", nargs="+", action="extend", type=int, default=None, metavar="N",
                   help="also run each checkpoint in windows of N frames, re-anchored (NAME+winN; 0: the whole "
                        "clip at once, the default), repeatable")
    p.add_argument("--decode", nargs="+", action="extend", choices=["axis", "motion"], default=None,
                   help="how each checkpoint's coordinates are read: axis (official, the default here) and/or motion "
                        "(NAME+motion: the mode nearest the last point, `bootstap track`'s default)")
    p.add_argument("--frames", type=int, default=None, help="the first N frames of each video (default: all)")
    p.add_argument("--max-side", type=int, default=256, help="decode at most this many px on the long side")
    p.add_argument("--grid", type=int, default=8, help="n x n query grid at frame 0")
    p.add_argument("--boomerang", action="store_true",
                   help="each video forward then backward (frames 0..n-1, n-2..0): adds the return error")
    p.add_argument("--out", type=Path, default=Path("track_report"), help="output folder (default ./track_report)")
    p.add_argument("--threads", type=int, default=0, help="torch and OpenCV threads (0: chosen from the free cores)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--min-move", type=float, default=lf.MIN_MOVE,
                   help="px: shorter moves are not counted (axis-only)")
    p.add_argument("--eps", type=float, default=lf.EPS, help="px: a coordinate that moves less did not change")
    p.add_argument("--aligned-min-move", type=float, default=lf.ALIGNED_MIN_MOVE,
                   help="px: shorter moves are not counted (axis-aligned)")
    p.add_argument("--aligned-ratio", type=float, default=lf.ALIGNED_RATIO,
                   help="a move whose smaller coordinate change is under this share of the larger is axis-aligned")
    p.add_argument("--border", type=float, default=lf.BORDER, help="px: a point this close to the edge is at the border")
    return p


def fail(msg: str) -> int:
    print(f"{PROG}: error: {msg}", file=sys.stderr)
    return 2


def _unique(name: str, taken) -> str:
    """``name``, or ``name-2``, ``name-3``, ... when it is already in ``taken``."""
    out, n = name, 2
    while out in taken:
        out, n = f"{name}-{n}", n + 1
    return out


def _file_name(text: str) -> str:
    return re.sub(r"[^\w.+-]+", "_", text).strip("_") or "x"


def _set_threads(n: int) -> None:
    if n <= 0:
        from bootstap.runtime import threads

        threads.apply(0, 0)
        return
    import cv2
    import torch

    torch.set_num_threads(n)
    cv2.setNumThreads(n)


def load_trackers(checkpoints: list[str] | None, refine: bool, device: str, windows: list[int] | None = None,
                  decodes: list[str] | None = None) -> dict:
    """name -> `Predictor`: the two baselines, then each checkpoint (and its refined twin, NAME+zncc), run
    offline over the whole clip as evaluation runs them (`model_predictor`); for each window n > 0 in
    `windows` also in windows of n frames, re-anchored (NAME+winN, NAME+winN+zncc: `model.windowed`); for
    each of `decodes` (default: the official "axis"; "motion" adds +motion to the name: `model.heads`). Raises
    ValueError / FileNotFoundError naming a checkpoint that does not load."""
    from bootstap.evaluation.baselines import lucas_kanade_predictor, static_predictor
    from bootstap.evaluation.predictor import model_predictor
    from model.weights import load_model

    trackers: dict = {"lucas-kanade": lucas_kanade_predictor(), "static": static_predictor}
    for ck in checkpoints or [None]:
        model, source = load_model(ck)
        name = _unique("random-init" if ck is None and not Path(source).is_file() else Path(source).stem, trackers)
        for dec in decodes or ["axis"]:
            for w in windows or [0]:
                tag = name + ("" if dec == "axis" else f"+{dec}") + ("" if w == 0 else f"+win{w}")
                trackers[tag] = model_predictor(model, device=device, window=w or None, decode=dec)
                if refine:
                    trackers[f"{tag}+zncc"] = model_predictor(model, device=device, refine="zncc", window=w or None,
                                                              decode=dec)
    return trackers


def report_video(video: np.ndarray, trackers: dict, args: argparse.Namespace
                 ) -> tuple[dict[str, dict], dict[str, tuple[np.ndarray, np.ndarray]], np.ndarray]:
    """(metrics per tracker, (tracks, visible) per tracker, queries) for one clip."""
    from bootstap.evaluation.baselines import run_predictor
    from model.tracker import grid_points

    size = video.shape[1:3]
    queries = grid_points(size, args.grid, margin=0.1 * min(size))
    results = {}
    for name, predict in trackers.items():
        results[name] = run_predictor(predict, video, queries)
    ref = results["lucas-kanade"]
    metrics = {name: lf.track_metrics(tr, vis, queries, size, ref=ref, boomerang_clip=args.boomerang,
                                      min_move=args.min_move, eps=args.eps, aligned_min_move=args.aligned_min_move,
                                      aligned_ratio=args.aligned_ratio, border=args.border)
               for name, (tr, vis) in results.items()}
    return metrics, results, queries


def _num(v: float, scale: float = 1.0, digits: int = 1) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{scale * v:.{digits}f}"


def markdown_table(videos: dict[str, dict], boomerang: bool) -> str:
    cols = [c for c in COLUMNS if boomerang or c != "return error px"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for video, rec in videos.items():
        for name, r in rec["trackers"].items():
            cells = [f"{video} ({rec['frames']} frames)", name, _num(r["axis_aligned_share"], 100),
                     _num(r["late_axis_aligned_share"], 100), _num(r["axis_only_share"], 100),
                     _num(r["late_axis_only_share"], 100), _num(r["median_px_to_lk"], digits=2)]
            if boomerang:
                cells.append(_num(r["return_error_px"], digits=2))
            cells += [_num(r["visible_at_end"], 100, 0), _num(r["mean_move_px"], digits=2)]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _json_safe(obj):
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    from bootstap.data.core.remote import is_url
    from bootstap.data.media.video_streams import StreamError, probe, read_video
    from model.files import atomic_write

    for flag, value, low in (("--frames", args.frames, 1), ("--grid", args.grid, 1), ("--max-side", args.max_side, 8),
                             ("--threads", args.threads, 0)):
        if value is not None and value < low:
            return fail(f"{flag} must be >= {low}, got {value}")
    if args.out.exists() and not args.out.is_dir():
        return fail(f"--out {args.out} is a file, not a folder")
    for path in args.videos:  # every input is checked before any model loads or any frame is tracked
        if not is_url(path) and not Path(path).exists():
            return fail(f"{path}: no such video file or image folder")
        try:
            probe(path)
        except StreamError as e:
            return fail(f"{path}: {e}")
    _set_threads(args.threads)
    try:
        trackers = load_trackers(args.checkpoint, args.refine, args.device, args.window, args.decode)
    except (ValueError, FileNotFoundError) as e:  # CheckpointError is a ValueError; it names the file
        return fail(str(e).splitlines()[0] if str(e) else type(e).__name__)

    from bootstap.evaluation.viz import contact_sheet, draw_tracks, write_png

    videos: dict[str, dict] = {}
    stems: set[str] = set()  # contact sheets <video stem>_<tracker>.png: a.mp4 and a.avi must not share one
    sheets = 0
    try:
        args.out.mkdir(parents=True, exist_ok=True)
        for path in args.videos:
            try:
                frames, _ = read_video(path, max_side=args.max_side, max_frames=args.frames)
            except ValueError as e:
                msg = str(e).splitlines()[0]
                return fail(msg if str(path) in msg else f"{path}: {msg}")
            clip = lf.boomerang(frames) if args.boomerang and len(frames) > 1 else frames
            t0 = time.perf_counter()
            metrics, results, queries = report_video(clip, trackers, args)
            name = path.rstrip("/").rsplit("/", 1)[-1] if is_url(path) else Path(path).name
            key = _unique(name, videos)
            print(f"{PROG}: {key}: {len(clip)} frames, {len(trackers)} trackers in {time.perf_counter() - t0:.1f} s",
                  file=sys.stderr)
            videos[key] = {"path": path, "frames": len(clip), "source_frames": len(frames),
                           "size_hw": list(clip.shape[1:3]), "trackers": metrics}
            stem = _unique(_file_name(Path(name).stem), stems)
            stems.add(stem)
            for name, (tracks, visible) in results.items():
                overlay = draw_tracks(clip, tracks, visible, query_times=queries[:, 0].astype(int))
                write_png(args.out / f"{stem}_{_file_name(name)}.png", contact_sheet(overlay))
                sheets += 1
        settings = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "videos"}
        table = markdown_table(videos, args.boomerang)
        atomic_write(args.out / "report.json", json.dumps(_json_safe({"settings": settings, "videos": videos}),
                                                          indent=1) + "\n")
        command = " ".join(sys.argv[1:] if argv is None else argv)
        atomic_write(args.out / "report.md", f"# Track report\n\n`{PROG} {command}`\n\n{table}\n")
    except OSError as e:  # model.files.WriteFailed names the file
        return fail(str(e).splitlines()[0] if str(e) else type(e).__name__)
    print(table)
    print(f"\nwrote {args.out}/report.json, report.md and {sheets} contact sheets")
    return 0


if __name__ == "__main__":
    sys.exit(main())
