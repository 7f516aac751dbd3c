"""How exact are queries added (and removed) mid-stream? `model.online` schemes against from-start runs.

    python bench/midstream_bench.py                        # bundled model, /work/shared/data/videos/*.mp4
    python bench/midstream_bench.py --checkpoint model/weights/small-finetuned-real.pt --videos a.mp4 b.mp4

Per video (all its frames, or --max-frames): A = a 4x4 grid of queries at frame 0, N = 8 random points
added at t_add = T // 2, B = 8 random points at frame 0 that are removed at T // 2. Every run is online
(frame by frame) with the same Tracker; differences are in input pixels, over frames >= t_add:

* base      track(A): the run without the addition;
* reference track(A + N with query frame t_add given at frame 0);
* template  session(A), add N at t_add (state copied from the hidden unknown tube; the default);
* passive   the same with add_queries(passive=True) (the others never attend to N);
* reserve   session(A, reserve=8), add N at t_add (fills reserved unknown tubes: exact);
* fresh     N tracked alone on frames[t_add:] (a new rollout, no history: what one would do otherwise).

Columns: A pre = A before t_add vs base (must be 0); A vs base = A after the addition vs without it
(the model's own cross-track effect); A vs ref = A vs the reference; N vs ref = the new tracks vs the
reference, and Δp = N's largest visibility-probability difference to the reference. Distances are
max / 95th percentile / median over points and frames. Removal: session(A + B),
remove B at T // 2, A afterwards vs track(A), at the first frame after the removal and over the rest.
"""

from __future__ import annotations

import argparse
import glob
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from model.tracker import Tracker, grid_points, iter_video_frames  # noqa: E402
from model.weights import load_model  # noqa: E402


def random_points(size, n, t, rng):
    h, w = size
    return np.stack([np.full(n, t), rng.uniform(0.1, 0.9, n) * w, rng.uniform(0.1, 0.9, n) * h], -1).astype(np.float32)


def run_session(tracker, frames, start, add=None, t_add=None, remove=None, **kw):
    """[Q, T, 2] tracks and [Q, T] visibility probability for the ids that exist at the end, NaN before."""
    s = tracker.session(start, **kw.pop("session", {}))
    rows: dict[int, list] = {}
    for i, f in enumerate(frames):
        if i == t_add:
            if add is not None:
                s.add_queries(add, **kw)
            if remove is not None:
                s.remove_queries(remove)
        out = s.step(f)
        for j, k in enumerate(out.ids):
            rows.setdefault(int(k), [None] * len(frames))[i] = (out.tracks[j], out.visible_prob[j])
    ids = sorted(k for k in rows if rows[k][-1] is not None)
    tracks = np.full((len(ids), len(frames), 2), np.nan, np.float32)
    vis = np.full((len(ids), len(frames)), np.nan, np.float32)
    for q, k in enumerate(ids):
        for i, r in enumerate(rows[k]):
            if r is not None:
                tracks[q, i], vis[q, i] = r
    return tracks, vis


def dist(a, b):
    """(max, 95th percentile, median) of the point distances."""
    d = np.linalg.norm(a - b, axis=-1)
    return tuple(float(np.nanpercentile(d, q)) for q in (100, 95, 50)) if d.size else (0.0, 0.0, 0.0)


def one_video(tracker, frames, seed=0):
    t_len = len(frames)
    size = frames.shape[1:3]
    t_add = t_len // 2
    rng = np.random.default_rng(seed)
    a = grid_points(size, 4, margin=0.1 * min(size))
    n = random_points(size, 8, t_add, rng)
    b = random_points(size, 8, 0, rng)
    na = len(a)
    base = tracker.track(frames, a)
    ref = tracker.track(frames, np.concatenate([a, n]))
    row = {}
    for name, kw in (("template", {}), ("passive", {"passive": True}), ("reserve", {"session": {"reserve": len(n)}})):
        tr, vis = run_session(tracker, frames, a, add=n, t_add=t_add, **kw)
        row[name] = {
            "A pre": dist(tr[:na, :t_add], base.tracks[:, :t_add]),
            "A vs base": dist(tr[:na, t_add:], base.tracks[:, t_add:]),
            "A vs ref": dist(tr[:na, t_add:], ref.tracks[:na, t_add:]),
            "N vs ref": dist(tr[na:, t_add:], ref.tracks[na:, t_add:]),
            "vis": float(np.nanmax(np.abs(vis[na:, t_add:] - ref.visible_prob[na:, t_add:]))),
        }
    fresh = tracker.track(frames[t_add:], np.concatenate([np.zeros((len(n), 1), np.float32), n[:, 1:]], 1))
    row["fresh"] = {"N vs ref": dist(fresh.tracks, ref.tracks[na:, t_add:]),
                    "vis": float(np.max(np.abs(fresh.visible_prob - ref.visible_prob[na:, t_add:])))}
    tr, _ = run_session(tracker, frames, np.concatenate([a, b]), remove=np.arange(na, na + len(b)), t_add=t_add)
    row["remove"] = {"A pre": dist(tr[:, :t_add], base.tracks[:, :t_add]),
                     "first": dist(tr[:, t_add], base.tracks[:, t_add]),
                     "after": dist(tr[:, t_add:], base.tracks[:, t_add:])}
    return row


def fmt(v):
    return " / ".join(f"{x:.2g}" for x in v) if isinstance(v, tuple) else f"{v:.2g}"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default=None, help="default: the bundled small model")
    p.add_argument("--videos", nargs="*", default=sorted(glob.glob("/work/shared/data/videos/*.mp4")))
    p.add_argument("--max-frames", type=int, default=None)
    args = p.parse_args(argv)
    model, source = load_model(args.checkpoint)
    tracker = Tracker(model)
    t0 = time.perf_counter()
    results = {}
    for v in args.videos:
        frames = np.stack([f for i, f in zip(range(args.max_frames or 10**9), iter_video_frames(v))])
        results[Path(v).stem] = (frames.shape, one_video(tracker, frames))
    print(f"model {source}; max / p95 / median px in input pixels ({time.perf_counter() - t0:.0f} s)\n")
    print("| video (T, W×H) | scheme | A pre | A vs base | A vs ref | N vs ref | N max Δp(visible) |")
    print("|---|---|---|---|---|---|---|")
    for name, (shape, row) in results.items():
        for scheme in ("template", "passive", "reserve", "fresh"):
            r = row[scheme]
            cells = [fmt(r[k]) if k in r else "" for k in ("A pre", "A vs base", "A vs ref", "N vs ref", "vis")]
            print(f"| {name} ({shape[0]}, {shape[2]}×{shape[1]}) | {scheme} | " + " | ".join(cells) + " |")
    print("\n| video | removal: A pre | A at the next frame | A over the rest |")
    print("|---|---|---|---|")
    for name, (_, row) in results.items():
        r = row["remove"]
        print(f"| {name} | {fmt(r['A pre'])} | {fmt(r['first'])} | {fmt(r['after'])} |")


if __name__ == "__main__":
    main()
