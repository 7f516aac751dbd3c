"""`bootstap track VIDEO [t,x,y ...]`: predictions (npz + JSON), an overlay video and a contact sheet.

VIDEO can be an MCAP robot log or a ROS bag (ROS 1 .bag, ROS 2 .db3 or bag folder):
`bootstap track LOG.mcap --topic /camera/image_raw [t,x,y ...]` tracks that camera topic
(`bootstap.data.robot.mcap_topic`; without --topic, the log's only camera topic) and adds each frame's
log_time, publish_time and header stamp (int64 ns) to the npz and JSON, so the tracks can be joined
with the robot's other topics.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np

from augment.affine import inside_view
from bootstap.data.core.inputs import sniff
from bootstap.evaluation.viz import contact_sheet, draw_tracks, write_png, write_video
from model.checkpoint import CheckpointError
from model.files import atomic_write
from bootstap.data.core.sampling import held_note, hold_gaps
from bootstap.data.media.video_scan import good_frames as decode_good
from model.tracker import Tracker, grid_points
from model.weights import load_model


def parse_query(text: str) -> tuple[float, float, float]:
    try:
        t, x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"query {text!r} is not 't,x,y' (frame index, x px, y px)") from None
    return t, x, y


def video_fps(path: Path) -> float:
    import av

    with av.open(str(path)) as c:
        rate = c.streams.video[0].average_rate
    return float(rate) if rate else 20.0


def probe(path: Path) -> tuple[int | None, int, int]:
    """(frame count or None where the container does not say, width, height), without decoding.
    Raises ValueError naming the file: empty, not a video, no video stream."""
    import av

    from bootstap.data.media.av_io import describe_error, video_stream

    if path.stat().st_size == 0:
        raise ValueError(f"{path}: empty file (0 bytes)")
    try:
        with av.open(str(path)) as c:
            s = video_stream(c)
            return (int(s.frames) or None), int(s.codec_context.width), int(s.codec_context.height)
    except Exception as e:  # FFmpeg's errors are ValueErrors too: only video_stream's reasons are kept as they are
        why = str(e) if type(e) is ValueError else describe_error(e)
        raise ValueError(f"{path}: {why}") from None


def bad_query(queries: np.ndarray, frames: int | None, width: int, height: int) -> str | None:
    """A message for the first query outside the video (frames None: frame index not checked)."""
    t = queries[:, 0]
    bad = (t < 0) | ~inside_view(queries[:, 1:], (height, width))  # the one border rule: 0 <= x < W, 0 <= y < H
    if frames is not None:
        bad |= t >= frames
    if not bad.any():
        return None
    count = f"{frames} frames, " if frames is not None else ""
    return f"query {queries[bad][0].tolist()} is outside the video ({count}{width}x{height} px)"


def output_dir(out: Path | None, name: str) -> tuple[Path, str | None]:
    """The folder to write, and a note when it is not the obvious one or holds an earlier run."""
    if out is not None:
        return out, (f"overwriting the earlier tracks in {out}" if (out / "tracks.npz").exists() else None)
    base = Path("outputs/track") / name
    if not base.exists() or not any(base.iterdir()):
        return base, None
    n = 2
    while (base.parent / f"{base.name}-{n}").exists():
        n += 1
    new = base.parent / f"{base.name}-{n}"
    return new, f"{base} holds an earlier run: writing {new} (--out DIR to choose)"


def read_video(path: Path, max_frames: int | None, n_frames: int | None) -> tuple[np.ndarray, np.ndarray, dict]:
    """(frames, held, counts): frame t of the file stays frame t; one that does not decode shows the nearest
    earlier good frame (`held`), with a note naming the file; a file that ends before the container's count
    (a cut faststart mp4: its index claims every frame) says 'decoded N of M frames'. ``counts`` holds
    ``decoded_frames`` and ``claimed_frames`` (None where the container does not say) for tracks.json.
    Raises ValueError naming the file."""
    from bootstap.data.media.av_io import describe_error, to_rgb
    from bootstap.runtime.progress import bar

    good: dict[int, np.ndarray] = {}
    try:
        for j, fr in bar(decode_good(path), "decode", n_frames, "frame"):
            if max_frames is not None and j >= max_frames:
                break
            good[j] = to_rgb(fr)
    except Exception as e:
        raise ValueError(f"{path}: cannot decode ({describe_error(e)})") from None
    if not good:
        raise ValueError(f"{path}: no decodable frames")
    video, held = hold_gaps(good, max(good) + 1)  # frames after the last good one are not made up
    notes = [held_note(held, {})] if held.any() else []
    want = n_frames if max_frames is None or n_frames is None else min(n_frames, max_frames)
    if want is not None and len(video) < want:
        notes.append(f"decoded {len(good)} of {want} frames; the file ends after frame {len(video) - 1}, "
                     f"{want - len(video)} frames short of the {n_frames} the container claims")
    if notes:
        print(f"bootstap track: {path}: {'; '.join(notes)}")
    return video, held, {"decoded_frames": len(good), "claimed_frames": n_frames}


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="bootstap track", description=(
        "Track points through a video, or through one camera topic of an MCAP robot log or ROS bag. Queries are 't,x,y': "
        "frame index, then x and y in input pixels (raster convention: the top-left pixel's centre is 0.5,0.5). "
        "Without queries, a grid at frame 0."))
    p.add_argument("video", type=Path, help="a video file, an MCAP log or a ROS bag")
    p.add_argument("queries", nargs="*", type=parse_query)
    p.add_argument("--topic", default=None,
                   help="MCAP / bag: the camera topic to track (default: the log's only camera topic)")
    p.add_argument("--checkpoint", default=None, help="any checkpoint `bootstap export` reads (default: bundled)")
    p.add_argument("--grid", type=int, default=8, help="n x n query grid at frame 0 when no queries are given")
    p.add_argument("--out", type=Path, default=None,
                   help="output folder (default outputs/track/<video name>, MCAP: <log name>-<topic>)")
    p.add_argument("--offline", action="store_true", help="whole clip at once instead of frame by frame")
    p.add_argument("--certainty", action="store_true", help="occlusion by visibility x certainty (method §A.8)")
    p.add_argument("--support-grid", type=int, default=0, help="n x n support points tracked jointly, not output")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--device", default="cpu")
    p.add_argument("--refine", action="store_true",
                   help="refine the tracks on the frames at 256 px on the long side by template matching (model.refine)")
    p.add_argument("--window", type=int, default=16,
                   help="run the network in windows of N frames, each re-anchored on the tracks' points (the refined "
                        "ones with --refine), so it never runs past the clip lengths it was trained on (model.windowed;"
                        " default 16; 0: one run over the whole video)")
    p.add_argument("--decode", choices=["motion", "axis"], default="motion",
                   help="motion (default): each axis's mode nearest the point's last position; axis: the official "
                        "per-axis argmax, which can jump along one axis on long footage (model.heads)")
    p.add_argument("--compile", action="store_true", help="torch.compile the per-frame step (online only; pays off on long videos)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")

    for flag, value in (("--max-frames", args.max_frames), ("--grid", args.grid)):
        if value is not None and value < 1:
            return fail(f"{flag} must be >= 1, got {value}")
    if args.window < 0 or args.window == 1:
        return fail(f"--window must be 0 (off) or >= 2 frames, got {args.window}")
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        return fail(f"--out {args.out} is a file, not a folder")
    kind = sniff(str(args.video))
    if not args.video.exists():
        return fail(f"{args.video}: no such video file")
    if not args.video.is_file() and kind != "bag":  # a ROS 2 bag is a folder
        return fail(f"{args.video}: is a folder, not a video file, MCAP log or ROS bag")
    log = None
    if kind in ("mcap", "bag"):
        from bootstap.data.robot.mcap_topic import McapTopic

        try:  # topic chosen and indexed (timestamps, frame count) before any image is decoded
            log = McapTopic(args.video, args.topic)
        except ValueError as e:
            return fail(str(e))
        n_frames, width, height = log.frames, log.width, log.height
    elif args.topic is not None:
        return fail(f"--topic is for MCAP logs and ROS bags; {args.video} is a video file")
    else:
        try:  # the queries are checked against the container's size and length before anything is decoded
            n_frames, width, height = probe(args.video)
        except ValueError as e:
            return fail(str(e))
    try:
        return _track(args, log, n_frames, width, height)
    finally:
        if log is not None:
            log.close()


def fail(msg: str) -> int:
    print(f"bootstap track: error: {msg}", file=sys.stderr)
    return 2


def _track(args: argparse.Namespace, log, n_frames: int | None, width: int, height: int) -> int:
    """Everything after the input is open: check queries, load, decode, track, write."""
    from bootstap.runtime.progress import bar

    if args.max_frames is not None and n_frames is not None:
        n_frames = min(n_frames, args.max_frames)
    queries = np.array(args.queries, np.float32) if args.queries else grid_points((height, width), args.grid)
    problem = bad_query(queries, n_frames, width, height)
    if problem:
        return fail(problem)
    try:
        model, source = load_model(args.checkpoint)
    except CheckpointError as e:
        return fail(str(e))
    times: dict[str, np.ndarray] = {}
    counts: dict = {}
    try:
        if log is not None:
            if log.damage:
                print(f"bootstap track: {args.video}: {log.damage}; tracking the frames before the damage")
            video, times = log.read(args.max_frames)
            held = log.held
            if log.note:
                print(f"bootstap track: {log.note}")
        else:
            video, held, counts = read_video(args.video, args.max_frames, n_frames)
    except ValueError as e:
        msg = str(e)
        return fail(msg if str(args.video) in msg else f"{args.video}: {msg}")
    size = video.shape[1:3]
    problem = bad_query(queries, len(video), size[1], size[0])  # the container's frame count can be missing
    if problem:
        return fail(problem)
    tracker = Tracker(model, device=args.device, use_certainty=args.certainty, support_grid=args.support_grid,
                      compile=args.compile, refine="zncc" if args.refine else None, window=args.window or None,
                      decode=args.decode)
    t0 = time.perf_counter()
    result = tracker.track(video if args.offline else bar(video, "track", len(video), "frame"), queries,
                           online=not args.offline)
    elapsed = time.perf_counter() - t0
    if held is not None and held.any():  # a frame that did not decode was not seen: no visibility is claimed there
        result.visible[:, held] = False
        result.visible_prob[:, held] = 0.0

    name = args.video.stem if log is None else f"{args.video.stem}-{log.topic.strip('/').replace('/', '_')}"
    out, note = output_dir(args.out, name)
    if note:
        print(f"bootstap track: {note}")
    out.mkdir(parents=True, exist_ok=True)
    np.savez(out / "tracks.npz", tracks=result.tracks, visible=result.visible, visible_prob=result.visible_prob,
             queries=queries, held=np.zeros(len(video), bool) if held is None else held, **times,
             **({} if result.score is None else {"score": result.score}))
    meta = {"video": str(args.video), "checkpoint": source, "frames": len(video), "size_hw": list(size),
            "refine": "zncc" if args.refine else "none", "window": args.window or None, "decode": args.decode,
            "convention": "queries (t, x, y); tracks (x, y) input raster pixels; visible per frame",
            "held_frames": [] if held is None else np.flatnonzero(held).tolist(), **counts}
    if log is not None:
        meta.update(log.describe(), timestamps="per frame, int64 ns; stamp_ns null where a message has no stamp",
                    log_time_ns=times["log_time_ns"].tolist(), publish_time_ns=times["publish_time_ns"].tolist(),
                    stamp_ns=[int(v) if v else None for v in times["stamp_ns"]])
    meta.update(queries=queries.tolist(), tracks=np.round(result.tracks, 3).tolist(), visible=result.visible.tolist())
    atomic_write(out / "tracks.json", json.dumps(meta))
    overlay = draw_tracks(video, result.tracks, result.visible, query_times=queries[:, 0].astype(int))
    fps = (log.fps or 20.0) if log is not None else video_fps(args.video)
    write_video(out / "overlay.mp4", overlay, fps=fps)
    write_png(out / "contact_sheet.png", contact_sheet(overlay))
    print(f"tracked {len(queries)} points over {len(video)} frames in {elapsed:.1f} s "
          f"({len(video) / elapsed:.1f} frames/s, {source}); wrote {out}/tracks.npz, tracks.json, overlay.mp4, "
          "contact_sheet.png")
    return 0
