"""`bootstap export IN OUT [--format bootstap|torch|npz]`: convert between checkpoint formats."""

from __future__ import annotations

import argparse
import dataclasses
import sys

from pathlib import Path

from model.checkpoint import FORMATS, CheckpointError, build_from_config, export_checkpoint, infer_config, \
    load_checkpoint


def load_training_checkpoint(path: Path, which: str = "teacher"):
    """The teacher (or student) of a `bootstap train/pretrain` checkpoint directory."""
    from bootstap.train import checkpointing as ckpt

    if (path / "checkpoints").is_dir():  # a run directory: its newest complete checkpoint
        path = ckpt.latest(path / "checkpoints") or path
    state = ckpt.load(path)
    sd = state[which]
    # the stored config is exact (forget-gate clip, query broadcasting, ...); older checkpoints: inferred
    cfg = state.get("model_config") or dataclasses.asdict(infer_config(sd, str(path)))
    return build_from_config(cfg, sd, str(path), use_checkpointing=False)


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="bootstap export", description=(
        "Read any checkpoint (official tapnext_ckpt.npz / bootstapnext_ckpt.npz, official torch .pt/.ckpt, or a "
        "bootstap checkpoint, or a training run / checkpoint directory) and write it as the project format, the official torch state dict, or the official "
        "JAX npz layout."))
    p.add_argument("input")
    p.add_argument("output")
    p.add_argument("--student", action="store_true",
                   help="from a training checkpoint directory, export the student instead of the EMA teacher")
    p.add_argument("--format", choices=FORMATS, default=None,
                   help="output format (default: npz for a .npz output, else bootstap)")
    args = p.parse_args(argv)
    fmt = args.format or ("npz" if args.output.endswith(".npz") else "bootstap")
    if fmt == "npz" and not args.output.endswith(".npz"):
        print(f"bootstap export: an npz output should end in .npz, got {args.output}", file=sys.stderr)
        return 2
    try:
        src = Path(args.input)
        if src.is_dir():
            model = load_training_checkpoint(src, "student" if args.student else "teacher")
        else:
            model = load_checkpoint(src)
    except (CheckpointError, ValueError) as e:
        print(f"bootstap export: {e}", file=sys.stderr)
        return 2
    out = export_checkpoint(model, args.output, fmt)
    c = model.config
    n = sum(p.numel() for p in model.parameters())
    print(f"wrote {out} ({fmt}): depth {c.depth}, width {c.width}, heads {c.num_heads}, lru {c.lru_width}, "
          f"image {c.image_size[1]}x{c.image_size[0]}, {n:,} parameters")  # W×H
    return 0
