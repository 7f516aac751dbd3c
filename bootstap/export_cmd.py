"""`bootstap export IN OUT [--format bootstap|torch|npz]`: convert between checkpoint formats."""

from __future__ import annotations

import argparse
import sys

from model.checkpoint import FORMATS, CheckpointError, export_checkpoint, load_checkpoint


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="bootstap export", description=(
        "Read any checkpoint (official tapnext_ckpt.npz / bootstapnext_ckpt.npz, official torch .pt/.ckpt, or a "
        "bootstap checkpoint) and write it as the project format, the official torch state dict, or the official "
        "JAX npz layout."))
    p.add_argument("input")
    p.add_argument("output")
    p.add_argument("--format", choices=FORMATS, default=None,
                   help="output format (default: npz for a .npz output, else bootstap)")
    args = p.parse_args(argv)
    fmt = args.format or ("npz" if args.output.endswith(".npz") else "bootstap")
    if fmt == "npz" and not args.output.endswith(".npz"):
        print(f"bootstap export: an npz output should end in .npz, got {args.output}", file=sys.stderr)
        return 2
    try:
        model = load_checkpoint(args.input)
    except CheckpointError as e:
        print(f"bootstap export: {e}", file=sys.stderr)
        return 2
    out = export_checkpoint(model, args.output, fmt)
    c = model.config
    n = sum(p.numel() for p in model.parameters())
    print(f"wrote {out} ({fmt}): depth {c.depth}, width {c.width}, heads {c.num_heads}, lru {c.lru_width}, "
          f"image {c.image_size[0]}x{c.image_size[1]}, {n:,} parameters")
    return 0
