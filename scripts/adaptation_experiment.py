"""Adaptation evidence: finetune a small model with the BootsTAP recipe on real videos and measure.

Runs, in order (each step is skipped when its output already exists, so the script resumes):
  1. the real-texture labeled set (scripts/make_real_texture_set.py) from the held-out videos
     (``--camera-only``: no pasted layers, the ego-motion domain);
  2. with ``--mcap``, an MCAP log of the training videos' frames under camera motion
     (scripts/make_ego_mcap.py), trained on beside the videos;
  3. finetunes with `bootstap train experiment=<--experiment>`: the recipe (one run per ``--seeds``)
     and the ablations chosen by ``--runs``;
  4. `bootstap eval` (real-texture set, generator validation split; static + LK baselines) and
     `bootstap eval-unlabeled` (held-out videos) for the initial and every finetuned teacher;
  5. results.json, the table (stdout) and PNG curves (matplotlib).

    python scripts/adaptation_experiment.py --videos DIR [--init model/weights/small-synthetic.pt] [--steps 150]
    python scripts/adaptation_experiment.py --videos DIR --experiment finetune_ego --camera-only --mcap \
        --init model/weights/ego-small.pt --seeds 0 1 --runs recipe no_ema no_augment no_synthetic no_cycle

`--videos` is a folder holding the footage: cat.mp4, pillow.mp4 and paragliding-launch.mp4 train,
backpack.mp4 and apple.mp4 are held out.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TRAIN = ["cat.mp4", "pillow.mp4", "paragliding-launch.mp4"]  # names inside --videos
HELD_OUT = ["backpack.mp4", "apple.mp4"]
RUNS = {
    "recipe": [],
    "no_ema": ["ema.momentum=1.0", "ema.final_momentum=1.0"],  # the teacher stays the frozen start
    "no_synthetic": ["data.real_ratio=1.0"],
    "no_augment": ["augment=none"],
    "no_cycle": ["pseudo_label.cycle_filter=false"],
}


def sh(args: list[str]) -> None:
    print("+", " ".join(args), flush=True)
    subprocess.run(args, cwd=REPO, check=True)


def bootstap(*args: str) -> None:
    sh([sys.executable, "-m", "bootstap.cli", *args])


def evaluate(name: str, ckpt: Path, out: Path, real_texture: Path, n_gen: int, held_out: list[Path],
             gen_args: list[str]) -> dict:
    res = {}
    for kind, args in (
        ("real_texture", [f"data.path={real_texture}"]),
        ("generator", ["data.path=generator", f"data.num_videos={n_gen}", *gen_args]),
    ):
        d = out / name / kind
        if not (d / "metrics.json").is_file():
            bootstap("eval", f"model.checkpoint={ckpt}", *args, "eval.baselines=[static,lk]", f"hydra.run.dir={d}")
        res[kind] = json.loads((d / "metrics.json").read_text())
    d = out / name / "unlabeled"
    if not (d / "metrics.json").is_file():
        held = ",".join(str(p) for p in held_out)
        bootstap("eval-unlabeled", f"model.checkpoint={ckpt}", f"data.real=[{held}]", "data.max_clips=6",
                 "eval.num_queries=64", "eval.baselines=[static,lk]", f"hydra.run.dir={d}")
    res["unlabeled"] = json.loads((d / "metrics.json").read_text())
    return res


def fmt(x) -> str:
    return "–" if x is None else f"{100 * x:.1f}"


def table(results: dict) -> list[str]:
    lines = ["| model | real-texture AJ | δavg | OA | generator AJ | δavg | OA | equivariance px (median) | cycle px (median) | jitter | appearance |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in results.items():
        rt, gen, un = r["real_texture"], r["generator"], r["unlabeled"]["summary"]
        lines.append(f"| {name} | {fmt(rt['average_jaccard'])} | {fmt(rt['average_pts_within_thresh'])} | "
                     f"{fmt(rt['occlusion_accuracy'])} | {fmt(gen['average_jaccard'])} | "
                     f"{fmt(gen['average_pts_within_thresh'])} | {fmt(gen['occlusion_accuracy'])} | "
                     f"{un.get('equivariance_px_median', float('nan')):.2f} | {un.get('cycle_px_median', float('nan')):.2f} | "
                     f"{un.get('jitter_px_median', float('nan')):.3f} | {un.get('appearance_median', float('nan')):.1f} |")
    first = next(iter(results.values()))
    for base in ("static", "lk"):
        rt = first["real_texture"].get("baselines", {}).get(base)
        gen = first["generator"].get("baselines", {}).get(base)
        un = first["unlabeled"].get("baselines", {}).get(base, {}).get("summary", {})
        if rt and gen:
            lines.append(f"| baseline: {base} | {fmt(rt['average_jaccard'])} | {fmt(rt['average_pts_within_thresh'])} | "
                         f"{fmt(rt['occlusion_accuracy'])} | {fmt(gen['average_jaccard'])} | "
                         f"{fmt(gen['average_pts_within_thresh'])} | {fmt(gen['occlusion_accuracy'])} | "
                         f"{un.get('equivariance_px_median', float('nan')):.2f} | {un.get('cycle_px_median', float('nan')):.2f} | "
                         f"{un.get('jitter_px_median', float('nan')):.3f} | {un.get('appearance_median', float('nan')):.1f} |")
    return lines


def plot_curves(run_dirs: dict[str, Path], path: Path, keys: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(keys), figsize=(5 * len(keys), 3.5))
    for ax, key in zip(axes if len(keys) > 1 else [axes], keys):
        for name, run in run_dirs.items():
            rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
            pts = [(r["step"], r[key]) for r in rows if isinstance(r.get(key), (int, float))]
            if pts:
                ax.plot(*zip(*pts), label=name)
        ax.set_title(key)
        ax.set_xlabel("step")
        ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--videos", type=Path, required=True,
                   help=f"folder holding the training videos {', '.join(TRAIN)} and the held-out {', '.join(HELD_OUT)}")
    p.add_argument("--init", type=Path, default=REPO / "model" / "weights" / "small-synthetic.pt")
    p.add_argument("--out", type=Path, default=REPO / "outputs" / "adaptation")
    p.add_argument("--experiment", default="finetune_real", help="conf/experiment preset of the finetunes")
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--gen-videos", type=int, default=8)
    p.add_argument("--runs", nargs="*", default=["recipe", "no_synthetic", "no_augment"], choices=list(RUNS))
    p.add_argument("--seeds", type=int, nargs="*", default=[0], help="seeds of the recipe run (ablations use the first)")
    p.add_argument("--camera-only", action="store_true", help="real-texture set without pasted layers (ego motion)")
    p.add_argument("--mcap", action="store_true", help="also train on an MCAP log made from the training videos")
    p.add_argument("--tag", default="", help="suffix of the docs/img/finetune*_{losses,eval}.png plots")
    args = p.parse_args()
    train, held_out = [args.videos / v for v in TRAIN], [args.videos / v for v in HELD_OUT]
    missing = [str(v) for v in train + held_out if not v.is_file()]
    if missing:
        print(f"error: not found: {', '.join(missing)}", file=sys.stderr)
        return 2
    real_texture = args.out / ("camera_only.pkl" if args.camera_only else "real_texture.pkl")
    if not real_texture.is_file():
        sh([sys.executable, "scripts/make_real_texture_set.py", "--out", str(real_texture), "--num", "20",
            "--videos", *map(str, held_out), *(["--layers", "0", "0"] if args.camera_only else [])])
    real = [str(v) for v in train]
    if args.mcap:
        log = args.out / "ego.mcap"
        if not log.is_file():
            sh([sys.executable, "scripts/make_ego_mcap.py", "--videos", *real, "--out", str(log)])
        real.append(str(log))
    data = [f"data.real=[{','.join(real)}]", f"data.held_out=[{','.join(map(str, held_out))}]"]
    gen_args = ["++data.generator={num_layers:0,camera_tilt:0.08,motion_blur:true,blur_samples:3}"] if args.camera_only else []
    jobs = [(f"recipe_seed{s}" if len(args.seeds) > 1 else "recipe", RUNS["recipe"], s) for s in args.seeds]
    jobs += [(name, RUNS[name], args.seeds[0]) for name in args.runs if name != "recipe"]
    run_dirs = {}
    for name, extra, seed in jobs:
        run = args.out / "runs" / name
        if not (run / "export" / "teacher.pt").is_file():
            bootstap("train", f"experiment={args.experiment}", f"model.checkpoint={args.init}", *data,
                     f"trainer.steps={args.steps}", f"trainer.seed={seed}", f"data.seed={seed}", *extra,
                     f"hydra.run.dir={run}")
        run_dirs[name] = run
    ev = dict(out=args.out / "eval", real_texture=real_texture, n_gen=args.gen_videos, held_out=held_out,
              gen_args=gen_args)
    results = {f"before ({args.init.stem})": evaluate("before", args.init, **ev)}
    for name, run in run_dirs.items():
        ckpt = run / "export" / "teacher.pt"
        if name == "no_ema":  # its EMA teacher is the frozen start: score the student trained against it
            ckpt = run / "export" / "student.pt"
            if not ckpt.is_file():
                bootstap("export", str(run), str(ckpt), "--student")
        results[f"after: {name}"] = evaluate(name, ckpt, **ev)
    (args.out / "results.json").write_text(json.dumps(results, indent=1, default=str))
    plot_curves(run_dirs, REPO / "docs" / "img" / f"finetune{args.tag}_losses.png", ["loss", "real/loss", "keep_rate"])
    plot_curves(run_dirs, REPO / "docs" / "img" / f"finetune{args.tag}_eval.png",
                ["eval/labeled/average_jaccard", "eval/unlabeled/equivariance_median"])
    print("\n".join(table(results)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
