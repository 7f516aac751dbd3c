"""Plot metrics.jsonl curves of one or more runs: `python scripts/plot_run.py RUN [RUN ...] --keys loss --out x.png`.

Needs matplotlib (pip install matplotlib). Curves are smoothed with a running mean of `--smooth`
logged points (evaluation keys are drawn as points, unsmoothed).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def read(run: Path, key: str) -> list[tuple[int, float]]:
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
    return [(r["step"], float(r[key])) for r in rows if isinstance(r.get(key), (int, float))]


def smooth(points: list[tuple[int, float]], k: int) -> list[tuple[int, float]]:
    if k <= 1 or len(points) < k:
        return points
    out = []
    for i in range(k - 1, len(points)):
        window = points[i - k + 1:i + 1]
        out.append((points[i][0], sum(v for _, v in window) / k))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--keys", nargs="+", default=["loss"])
    p.add_argument("--labels", nargs="*", default=None)
    p.add_argument("--smooth", type=int, default=5)
    p.add_argument("--hlines", nargs="*", default=[], help="KEY=VALUE:LABEL reference lines (e.g. baselines)")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = args.labels or [r.name for r in args.runs]
    fig, axes = plt.subplots(1, len(args.keys), figsize=(5 * len(args.keys), 3.6), squeeze=False)
    for ax, key in zip(axes[0], args.keys):
        for run, label in zip(args.runs, labels):
            pts = read(run, key)
            if not pts:
                continue
            if key.startswith(("eval/", "audit/")):
                ax.plot(*zip(*pts), "o-", label=label)
            else:
                ax.plot(*zip(*smooth(pts, args.smooth)), label=label)
        for spec in args.hlines:
            k, _, rest = spec.partition("=")
            value, _, name = rest.partition(":")
            if k == key:
                ax.axhline(float(value), linestyle="--", color="grey")
                ax.text(ax.get_xlim()[0], float(value), f" {name}", va="bottom", fontsize=8)
        ax.set_title(key)
        ax.set_xlabel("step")
        ax.legend(fontsize=8)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
