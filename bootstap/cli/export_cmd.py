"""`bootstap export IN OUT [--format bootstap|torch|npz]`: convert between checkpoint formats.

`bootstap export IN OUT.onnx --online` writes the per-frame online step as an ONNX graph instead
(`model.onnx_export`; needs `pip install 'bootstap[onnx]'`) and checks it against PyTorch in
onnxruntime on a few random frames unless `--no-check`.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

from pathlib import Path

from model.checkpoint import FORMATS, CheckpointError, build_from_config, export_checkpoint, infer_config, \
    load_checkpoint


def load_training_checkpoint(path: Path, which: str = "teacher"):
    """The teacher (or student) of a `bootstap train/pretrain` checkpoint directory."""
    from bootstap.runtime.sharding import own_keys
    from bootstap.train.run import checkpointing as ckpt

    if (path / "checkpoints").is_dir():  # a run directory: its newest complete checkpoint
        path = ckpt.latest(path / "checkpoints") or path
    state = ckpt.load(path)
    sd = own_keys(state[which])  # a compiled student saved before its keys were the model's own
    # the stored config is exact (forget-gate clip, query broadcasting, ...); older checkpoints: inferred
    cfg = state.get("model_config") or dataclasses.asdict(infer_config(sd, str(path)))
    return build_from_config(cfg, sd, str(path), use_checkpointing=False)


def export_onnx(model, args) -> int:
    try:
        import onnx  # noqa: F401

        from model import onnx_export
        if args.exporter == "dynamo":
            import onnxscript  # noqa: F401
    except ImportError as e:
        print(f"bootstap export --online: {e.name} is not installed (pip install 'bootstap[onnx]')", file=sys.stderr)
        return 2
    opset = args.opset or onnx_export.DEFAULT_OPSET
    out = onnx_export.export_online(model, args.output, opset=opset, dynamo=args.exporter == "dynamo")
    c = model.config
    print(f"wrote {out} (ONNX online step, {args.exporter} exporter, opset {opset}): depth {c.depth}, "
          f"width {c.width}, image {c.image_size[0]}x{c.image_size[1]}; inputs frame uint8 [B,{c.image_size[0]},"
          f"{c.image_size[1]},3], query_points float32 [B,Q,3] (t,x,y), step int64, "
          f"lru_state_i/conv_state_i for i < {c.depth}")
    if not args.no_check:
        try:
            err = onnx_export.verify_online(model, out)
        except ImportError as e:
            print(f"bootstap export --online: not checked, {e.name} is not installed", file=sys.stderr)
            return 0
        print("check (onnxruntime vs PyTorch, 4 random frames): " + ", ".join(f"max |d {k}| {v:.2e}"
                                                                         for k, v in err.items()))
        if err["tracks_px"] > 1e-2 or err["visible_logits"] > 1e-3:
            print("bootstap export --online: the graph disagrees with PyTorch beyond 1e-2 px / 1e-3 logits",
                  file=sys.stderr)
            return 1
    return 0


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="bootstap export", description=(
        "Read any checkpoint (official tapnext_ckpt.npz / bootstapnext_ckpt.npz, official torch .pt/.ckpt, or a "
        "bootstap checkpoint, or a training run / checkpoint directory) and write it as the project format, the "
        "official torch state dict, or the official JAX npz layout; with --online, as an ONNX graph of the "
        "per-frame online step."))
    p.add_argument("input")
    p.add_argument("output")
    p.add_argument("--student", action="store_true",
                   help="from a training checkpoint directory, export the student instead of the EMA teacher")
    p.add_argument("--format", choices=FORMATS, default=None,
                   help="output format (default: npz for a .npz output, else bootstap)")
    p.add_argument("--online", action="store_true",
                   help="write the per-frame online step as an ONNX graph (flat state tensors; see README 'ONNX')")
    p.add_argument("--opset", type=int, default=None, help="ONNX opset with --online (default 18)")
    p.add_argument("--exporter", choices=("dynamo", "torchscript"), default="dynamo",
                   help="with --online: torch.onnx.export(dynamo=True) (default) or the TorchScript exporter")
    p.add_argument("--no-check", action="store_true",
                   help="with --online: skip the onnxruntime-vs-PyTorch check on random frames")
    args = p.parse_args(argv)
    if args.online and args.format:
        print("bootstap export: --online writes ONNX; it does not take --format", file=sys.stderr)
        return 2
    if args.output.endswith(".onnx") and not args.online:
        print("bootstap export: an .onnx output needs --online (the per-frame online step)", file=sys.stderr)
        return 2
    if not args.online and (args.opset is not None or args.no_check or args.exporter != "dynamo"):
        print("bootstap export: --opset, --exporter and --no-check go with --online", file=sys.stderr)
        return 2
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
    if args.online:
        return export_onnx(model, args)
    out = export_checkpoint(model, args.output, fmt)
    c = model.config
    n = sum(p.numel() for p in model.parameters())
    print(f"wrote {out} ({fmt}): depth {c.depth}, width {c.width}, heads {c.num_heads}, lru {c.lru_width}, "
          f"image {c.image_size[1]}x{c.image_size[0]}, {n:,} parameters")  # W×H
    return 0
