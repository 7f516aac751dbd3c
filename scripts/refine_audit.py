#!/usr/bin/env python
"""The pseudo-label audit of the refinement, before any training: the run's own pseudo-labelling (teacher
queries, filters, the student's view) on fixed clips of logs with hidden ground truth, for several
`pseudo_label` settings, with a checkpoint as teacher (and as the student the audit compares to).

    python scripts/refine_audit.py --audit outputs/camera/logs/ego_all.mcap.truth.npz \\
        --checkpoint bundled:ego-small --clips 8 --variant none: \\
        --variant zncc:pseudo_label.refine.kind=zncc --variant lk0:pseudo_label.refine.kind=zncc,pseudo_label.refine.lk_iters=0

Each --variant is NAME:override,override,... on top of `experiment=finetune_ego augment=camera` (the
adaptation test's recipe). Prints one Markdown table row per variant (px at 256², medians), and --json
writes the rows.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

COLUMNS = ("raw_median_px", "raw_within4", "teacher_median_px", "teacher_within4", "kept_median_px",
           "kept_within4", "dropped_median_px", "dropped_within4", "frame_keep_rate", "keep_rate",
           "score_spearman", "static_median_px")


def compose(overrides: list[str]):
    from hydra import compose as hydra_compose, initialize_config_dir
    from omegaconf import OmegaConf

    from bootstap.train.train_config import register

    register()
    with initialize_config_dir(version_base="1.3", config_dir=str(REPO / "conf")):
        return OmegaConf.to_object(hydra_compose("train", ["experiment=finetune_ego", "augment=camera", *overrides]))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--audit", nargs="+", required=True, help="ground-truth sidecars (<log>.truth.npz)")
    p.add_argument("--checkpoint", default="bundled:ego-small")
    p.add_argument("--clips", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--variant", action="append", required=True, help="NAME:override,override,...")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)

    import torch

    from bootstap.train.run.audit import PseudoLabelAudit, load_audit_clips
    from model.weights import load_model

    torch.manual_seed(0)
    model, _ = load_model(args.checkpoint)
    model.eval()
    rows = {}
    clips = None
    print("| variant | " + " | ".join(COLUMNS) + " | s |")
    print("|" + "---|" * (len(COLUMNS) + 2))
    for spec in args.variant:
        name, _, rest = spec.partition(":")
        cfg = compose([o for o in rest.split(",") if o] + [f"trainer.seed={args.seed}"])
        if clips is None:
            clips = load_audit_clips(args.audit, cfg.data.clip_len, cfg.data.max_side, args.clips)
        audit = PseudoLabelAudit(clips, cfg.augment, cfg.pseudo_label, model.image_size, cfg.data.num_queries,
                                 cfg.trainer.seed)
        t0 = time.perf_counter()
        out = audit.run(model, model)
        dt = time.perf_counter() - t0
        rows[name] = {k: out.get(f"audit/{k}", float("nan")) for k in COLUMNS} | {"seconds": dt, "overrides": rest}
        print(f"| {name} | " + " | ".join(f"{rows[name][k]:.3f}" for k in COLUMNS) + f" | {dt:.1f} |", flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
