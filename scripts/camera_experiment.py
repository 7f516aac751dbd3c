#!/usr/bin/env python
"""The camera-conditions experiment (docs/results.md §4): held-out nuisance sets, the robust model, and the
adaptation test with a gap to close. Every step is skipped when its output exists, so the script resumes;
runs are resumable `bootstap` run folders (`--stop-after N` makes time slices).

    python scripts/camera_experiment.py sets  --videos DIR          # held-out labeled sets + the MCAP logs
    python scripts/camera_experiment.py train --videos DIR RUN ...  # runs, in order (names: --list)
    python scripts/camera_experiment.py score [--sets all,clean] [--videos DIR] [RUN ...]   # `bootstap eval`

DIR holds the shared videos: cat, pillow and paragliding-launch are the training side (textures of the
supervised clips, frames of the unlabeled logs); backpack and apple are only ever scored on.

- Sets (20 clips each, T=24, 256², 'first' queries; bootstap.evaluation.conditions): clean, blur, noise,
  jpeg, drift, all; clean and all at twice the motion; clean at 96 frames (half the motion).
- Logs (scripts/make_ego_mcap.py, 8 camera topics x 96 frames, 320x240 JPEG): `ego_all.mcap` recorded under
  the target conditions (drift + noise + JPEG + motion blur), `ego_clean.mcap` the same paths clean; each with
  its `.truth.npz` sidecar, read only by the pseudo-label audit.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from camera_runs import HELD_OUT, OUT, SETS, TRAIN_SIDE, TUNE_SETS, runs  # noqa: E402


def sh(args: list[str]) -> None:
    print("+", " ".join(map(str, args)), flush=True)
    subprocess.run([str(a) for a in args], cwd=REPO, check=True)


def make_sets(videos: Path) -> None:
    (OUT / "sets").mkdir(parents=True, exist_ok=True)
    held, train = [str(videos / v) for v in HELD_OUT], [str(videos / v) for v in TRAIN_SIDE]
    sets = [(name, held, 1000, args) for name, args in SETS.items()]
    sets += [(name, train, seed, args) for name, (seed, args) in TUNE_SETS.items()]
    for name, sources, seed, args in sets:
        out = OUT / "sets" / f"{name}.pkl"
        if not out.is_file():
            sh([sys.executable, "scripts/make_real_texture_set.py", "--videos", *sources, "--layers", "0", "0",
                "--num", "20", "--seed", str(seed), "--out", out, *args])
    for cond in ("all", "clean"):
        log = OUT / "logs" / f"ego_{cond}.mcap"
        if not log.is_file():
            sh([sys.executable, "scripts/make_ego_mcap.py", "--videos", *train, "--nuisance", cond, "--cameras", "8",
                "--seed", "100", "--out", log])
    if not (OUT / "logs" / "ego_all_frames").is_dir():
        dump_log_frames(OUT / "logs" / "ego_all.mcap", OUT / "logs" / "ego_all_frames")


def dump_log_frames(log: Path, out: Path, clips: int = 202) -> None:
    """The frames of the target log as image folders, one per camera topic (the `selfwarp` runs' textures, session
    15): the frames of the first `clips` clips of `McapClipSource(log)` as training samples them (48 frames at
    random starts, seed 0), each frame once, so a topic keeps 91-96 of its 96 frames. Written to a temporary folder
    first, then renamed."""
    from PIL import Image

    from bootstap.data.robot.mcap_source import McapClipSource

    tmp = out.with_name(out.name + ".tmp")
    seen: set[tuple[str, float]] = set()
    for i, clip in enumerate(McapClipSource(str(log))):
        topic = clip.source.split(":")[-1].strip("/").replace("/", "_")
        (tmp / topic).mkdir(parents=True, exist_ok=True)
        for t, frame in zip(clip.timestamps, clip.frames):
            if (topic, round(float(t), 6)) not in seen:
                seen.add((topic, round(float(t), 6)))
                Image.fromarray(frame).save(tmp / topic / f"{int(round(t * 1e6)):012d}.png")
        if i + 1 >= clips:
            break
    tmp.rename(out)
    print(f"{out}: {len(seen)} frames")


def train(videos: Path, names: list[str], threads: int, stop_after: int | None) -> None:
    table = runs(videos)
    for name in names:
        run_dir = OUT / "runs" / name
        if (run_dir / "export" / "teacher.pt").is_file():
            print(f"{name}: done ({run_dir / 'export'})")
            continue
        extra = [f"trainer.threads={threads}", f"hydra.run.dir={run_dir}"]
        if stop_after:
            extra.append(f"trainer.stop_after={stop_after}")
        sh([sys.executable, "-m", "bootstap.cli", *table[name], *extra])


def _models(names: list[str], start: bool = True) -> dict[str, object]:
    models = {"ego-small": "bundled:ego-small"} if start else {}
    for name in names:
        if name in ("ego-small", "ego-robust", "ego-small-adapted"):  # bundled models by name
            models[name] = f"bundled:{name}"
            continue
        ckpt = OUT / "runs" / name / "export" / "teacher.pt"
        if ckpt.is_file():
            models[name] = ckpt
        else:
            print(f"{name}: no export yet ({ckpt}), not scored")
    return models


def score(names: list[str], sets: list[str], videos: Path | None, refine: bool = False, start: bool = True,
          kinds: tuple[str, ...] = ("zncc",)) -> None:
    """`bootstap eval` of ego-small and each run's exported teacher on `sets` (static and Lucas-Kanade once,
    with ego-small); with --videos, `bootstap eval-unlabeled` on the held-out videos as well. With refine, the
    models' tracks refined at full resolution too (`eval.refine=zncc`), scored as '<model>+zncc'."""
    for model, ckpt in _models(names, start).items():
        for s in sets:
            for r in (("none", *kinds) if refine else ("none",)):
                d = OUT / "scores" / (model if r == "none" else f"{model}+{r}") / s
                if not (d / "metrics.json").is_file():
                    base = (["eval.baselines=[static,lk]"] if model == "ego-small" and r == "none"
                            else ["eval.baselines=[]"])
                    sh([sys.executable, "-m", "bootstap.cli", "eval", f"model.checkpoint={ckpt}",
                        f"data.path={OUT / 'sets' / f'{s}.pkl'}", *base, f"eval.refine={r}", f"hydra.run.dir={d}"])
        d = OUT / "scores" / model / "unlabeled"
        if videos is not None and not (d / "metrics.json").is_file():
            held = ",".join(str(videos / v) for v in HELD_OUT)
            base = ["eval.baselines=[static]"] if model == "ego-small" else ["eval.baselines=[]"]
            sh([sys.executable, "-m", "bootstap.cli", "eval-unlabeled", f"model.checkpoint={ckpt}",
                f"data.real=[{held}]", "data.max_clips=6", "eval.num_queries=64", *base, f"hydra.run.dir={d}"])
    summary = collect()
    (OUT / "scores" / "results.json").write_text(json.dumps(summary, indent=1))
    print(json.dumps(summary, indent=1))


KEYS = ("average_jaccard", "average_pts_within_thresh", "occlusion_accuracy")


def collect() -> dict:
    """{model: {set: {AJ, δavg, OA} (×100)}, plus the baselines as models and 'unlabeled' summaries}."""
    out: dict = {}
    for d in sorted((OUT / "scores").glob("*/*/metrics.json")):
        model, s = d.parent.parent.name, d.parent.name
        m = json.loads(d.read_text())
        if s == "unlabeled":
            out.setdefault(model, {})[s] = m.get("summary", {})
            for b, bm in (m.get("baselines") or {}).items():
                out.setdefault(b, {})[s] = bm.get("summary", {})
            continue
        out.setdefault(model, {})[s] = {k: 100 * m[k] for k in KEYS}
        for b, bm in (m.get("baselines") or {}).items():
            out.setdefault(b, {})[s] = {k: 100 * bm[k] for k in KEYS}
    return out


ROW_NAMES = {"clean": "clean", "clean_2x": "clean, twice the motion", "blur": "blur only", "noise": "noise only",
             "jpeg": "JPEG only", "drift": "exposure and contrast drift only", "all": "all of them",
             "all_2x": "all of them, twice the motion", "clean_96": "clean, 96 frames (half the motion)"}
ADAPT = ["adapt", "adapt_s1", "adapt_clean_logs", "oracle", "no_real", "no_ema", "no_photometric", "no_cycle"]


def _f(x, scale=1.0, fmt="{:.1f}") -> str:
    if isinstance(x, str):  # metrics.jsonl writes non-finite numbers as strings ("nan")
        x = float(x)
    return "–" if x is None or x != x else fmt.format(x * scale)


def _audit_rows(run: str) -> list[dict] | None:
    """The pseudo-label audit records of a run's metrics.jsonl (None: the run has none yet)."""
    path = OUT / "runs" / run / "metrics.jsonl"
    if not path.is_file():
        return None
    return [json.loads(x) for x in path.read_text().splitlines() if "audit/keep_rate" in x]


def report(robust: str = "robust") -> str:
    """The markdown tables of docs/results.md §4 from the collected scores and the runs' metrics.jsonl."""
    r = collect()
    lines = ["### The robust model against ego-small (AJ / δavg / OA ×100; 20 clips each, held-out videos)", "",
             f"| condition | ego-small | {robust} | static | Lucas-Kanade | ≥ 2× static and ≥ static + 10 |",
             "|---|---|---|---|---|---|"]
    cell = lambda m, s: (" / ".join(_f(r.get(m, {}).get(s, {}).get(k)) for k in KEYS)  # noqa: E731
                         if s in r.get(m, {}) else "–")
    for s in SETS:
        aj = r.get(robust, {}).get(s, {}).get("average_jaccard")
        st = r.get("static", {}).get(s, {}).get("average_jaccard")
        ok = "–" if aj is None or st is None else ("met" if aj >= 2 * st and aj >= st + 10 else "not met")
        lines.append(f"| {ROW_NAMES[s]} | {cell('ego-small', s)} | {cell(robust, s)} | {cell('static', s)} | "
                     f"{cell('lk', s)} | {ok} |")
    start = r.get("ego-small", {}).get("all", {}).get("average_jaccard")
    oracle = r.get("oracle", {}).get("all", {}).get("average_jaccard")
    lines += ["", "### The adaptation test (target: camera-only clips under all the conditions; ×100)", "",
              "| model | target AJ | δavg | OA | Δ AJ vs start | gap closed | clean AJ | Δ clean | equivariance px | "
              "cycle px | appearance | visibility agreement % |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for m in ["ego-small", *ADAPT]:
        if m not in r:
            continue
        t, c, u = r[m].get("all", {}), r[m].get("clean", {}), r[m].get("unlabeled", {})
        aj = t.get("average_jaccard")
        d = None if aj is None or start is None else aj - start
        gap = None if d is None or oracle is None or oracle == start else d / (oracle - start)
        dc = None if c.get("average_jaccard") is None else c["average_jaccard"] - r["ego-small"]["clean"]["average_jaccard"]
        lines.append(f"| {m} | {_f(aj)} | {_f(t.get('average_pts_within_thresh'))} | {_f(t.get('occlusion_accuracy'))} | "
                     f"{_f(d, fmt='{:+.1f}')} | {_f(gap, 100, '{:.0f} %')} | {_f(c.get('average_jaccard'))} | "
                     f"{_f(dc, fmt='{:+.1f}')} | {_f(u.get('equivariance_px_median'), fmt='{:.2f}')} | "
                     f"{_f(u.get('cycle_px_median'), fmt='{:.2f}')} | {_f(u.get('appearance_median'), fmt='{:.2f}')} | "
                     f"{_f(u.get('visibility_agreement'), 100)} |")
    for run in ("adapt", "adapt_clean_logs"):
        rows = _audit_rows(run)
        if rows is None:
            continue
        lines += ["", f"### Pseudo-label audit of `{run}` (px at 256², 4 fixed clips of its logs)", "",
                  "| step | keep rate | kept: median px / ≤4 px | dropped: median / ≤4 | teacher, all | student, own view | "
                  "static |", "|---|---|---|---|---|---|---|"]
        for a in rows:
            g = lambda k: a.get(f"audit/{k}")  # noqa: E731
            lines.append(f"| {a['step']} | {_f(g('keep_rate'), 100, '{:.0f} %')} | {_f(g('kept_median_px'), fmt='{:.2f}')} / "
                         f"{_f(g('kept_within4'), 100, '{:.0f} %')} | {_f(g('dropped_median_px'), fmt='{:.2f}')} / "
                         f"{_f(g('dropped_within4'), 100, '{:.0f} %')} | {_f(g('teacher_median_px'), fmt='{:.2f}')} | "
                         f"{_f(g('student_median_px'), fmt='{:.2f}')} | {_f(g('static_median_px'), fmt='{:.2f}')} |")
    return "\n".join(lines)

REFINE_RUNS = ["adapt", "adapt_refine", "adapt_refine_s1", "oracle_long", "oracle_long_s1", "no_score_filter",
               "no_photometric_refine", "no_real"]
CLEAN_SETS = ("clean", "clean_2x", "clean_96")


def _aj(r: dict, model: str, s: str):
    return r.get(model, {}).get(s, {}).get("average_jaccard")


def _first_clips_aj(model: str, s: str, n: int = 6):
    """AJ ×100 over the first n clips of a set (the clips the runs were scored on while they trained)."""
    path = OUT / "scores" / model / s / "metrics.json"
    if not path.is_file():
        return None
    rows = json.loads(path.read_text()).get("per_video") or []
    return 100 * sum(v["average_jaccard"] for v in rows[:n]) / n if len(rows) >= n else None


def report_refine() -> str:
    """The tables of docs/results.md §5 (issue 29) from the collected scores and the runs' metrics.jsonl."""
    r = collect()
    lines = ["### The users' tracker: the default model, alone and refined (AJ ×100; 20 clips each, held-out videos)",
             "", "| condition | static | Lucas-Kanade | ego-robust | refined (`zncc`) | refined + LK candidate (`zncc+lk`) "
             "| target | met: zncc / zncc+lk |", "|---|---|---|---|---|---|---|---|"]
    for s in SETS:
        lk = _aj(r, "lk", s)
        clean = s in CLEAN_SETS

        def met(v):
            return "–" if lk is None or v is None else ("met" if (v >= lk - 10 if clean else v > lk) else "not met")

        a, b = _aj(r, "ego-robust+zncc", s), _aj(r, "ego-robust+zncc+lk", s)
        lines.append(f"| {ROW_NAMES[s]} | {_f(_aj(r, 'static', s))} | {_f(lk)} | {_f(_aj(r, 'ego-robust', s))} | "
                     f"{_f(a)} | {_f(b)} | {'within 10 of LK' if clean else 'above LK'} | {met(a)} / {met(b)} |")
    start = _aj(r, "ego-small", "all")
    oracles = [_aj(r, m, "all") for m in ("oracle_long", "oracle_long_s1") if _aj(r, m, "all") is not None]
    oracle = sum(oracles) / len(oracles) if oracles else None
    lines += ["", "### The adaptation test with the refined teacher (target: the `all` set; AJ ×100, network alone "
              "unless it says refined)", "",
              "| model | target AJ | Δ vs start | gap closed | target AJ, refined at eval | clean AJ | Δ clean |",
              "|---|---|---|---|---|---|---|"]
    for m in ["ego-small", *REFINE_RUNS]:
        aj = _aj(r, m, "all")
        if aj is None:
            continue
        d = None if start is None else aj - start
        gap = None if d is None or oracle is None or oracle == start else d / (oracle - start)
        c, c0 = _aj(r, m, "clean"), _aj(r, "ego-small", "clean")
        lines.append(f"| {m} | {_f(aj)} | {_f(d, fmt='{:+.1f}')} | {_f(gap, 100, '{:.0f} %')} | "
                     f"{_f(_aj(r, m + '+zncc', 'all'))} | {_f(c)} | {_f(None if c is None else c - c0, fmt='{:+.1f}')} |")
    lines += ["", "### Scored while training (the first 6 clips of the `all` set, AJ ×100)", "",
              "| run | " + " | ".join(str(k) for k in range(50, 1001, 50)) + " |", "|---|" + "---|" * 20]
    s6 = _first_clips_aj("ego-small", "all")
    lines.append("| ego-small (start) | " + _f(s6) + " |" * 20)
    for m in REFINE_RUNS:
        path = OUT / "runs" / m / "metrics.jsonl"
        if not path.is_file():
            continue
        at = {json.loads(x)["step"]: json.loads(x)["eval/labeled/average_jaccard"] for x in path.read_text().splitlines()
              if "eval/labeled/average_jaccard" in x}
        lines.append(f"| {m} | " + " | ".join(_f(at.get(k), 100) if k in at else "" for k in range(50, 1001, 50)) + " |")
    for run in ("adapt_refine", "adapt_refine_s1", "no_score_filter"):
        rows = _audit_rows(run)
        if rows is None:
            continue
        lines += ["", f"### Pseudo-label audit of `{run}` (px at 256², 4 fixed clips of its log; medians)", "",
                  "| step | raw teacher px / ≤4 | refined px / ≤4 | kept px / ≤4 | dropped px / ≤4 | tracks / frames kept | "
                  "score–error rank corr. | student, own view px | static px |", "|---|---|---|---|---|---|---|---|---|"]
        for a in rows:
            g = lambda k: a.get(f"audit/{k}")  # noqa: E731
            pair = lambda k: f"{_f(g(k + '_median_px'), fmt='{:.2f}')} / {_f(g(k + '_within4'), 100, '{:.0f} %')}"  # noqa: E731
            lines.append(f"| {a['step']} | {pair('raw')} | {pair('teacher')} | {pair('kept')} | {pair('dropped')} | "
                         f"{_f(g('keep_rate'), 100, '{:.0f} %')} / {_f(g('frame_keep_rate'), 100, '{:.0f} %')} | "
                         f"{_f(g('score_spearman'), fmt='{:.2f}')} | {_f(g('student_median_px'), fmt='{:.2f}')} | "
                         f"{_f(g('static_median_px'), fmt='{:.2f}')} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("what", choices=["sets", "train", "score", "report", "report-refine", "list"])
    p.add_argument("names", nargs="*")
    p.add_argument("--videos", type=Path, default=None, help="folder with the shared videos (sets, train)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--stop-after", type=int, default=None)
    p.add_argument("--sets", default=",".join(SETS), help="score: comma list of sets")
    p.add_argument("--refine", action="store_true", help="score: also with eval.refine=zncc ('<model>+zncc')")
    p.add_argument("--refine-kinds", default="zncc", help="score --refine: comma list of eval.refine values")
    p.add_argument("--no-start", action="store_true", help="score: only the named models (not ego-small and the "
                   "baselines beside it)")
    args = p.parse_intermixed_args(argv)
    if args.what == "list":
        print(" ".join(runs(Path("DIR"))))
        return 0
    if args.what == "report":
        print(report())
        return 0
    if args.what == "report-refine":
        print(report_refine())
        return 0
    if args.what in ("sets", "train") and args.videos is None:
        p.error(f"{args.what} needs --videos DIR")
    if args.what == "sets":
        make_sets(args.videos)
    elif args.what == "train":
        unknown = [n for n in args.names if n not in runs(args.videos)]
        if unknown:
            p.error(f"unknown run(s) {unknown}; choose from {list(runs(args.videos))}")
        train(args.videos, args.names, args.threads, args.stop_after)
    else:
        score(args.names or list(runs(Path("DIR"))), args.sets.split(","), args.videos, args.refine,
              not args.no_start, tuple(args.refine_kinds.split(",")))
    return 0


if __name__ == "__main__":
    sys.exit(main())
