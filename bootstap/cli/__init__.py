"""`bootstap <command> ...`: the single entry point.

Each command lives in its own module and is imported only when it is asked for, so
`bootstap inspect` does not pay for importing the trainer. Hydra commands (train,
pretrain, eval, eval-unlabeled) receive the remaining arguments as Hydra overrides.
"""

from __future__ import annotations

import importlib
import sys

# command -> (module, function, one-line help)
COMMANDS: dict[str, tuple[str, str, str]] = {
    "train": ("bootstap.cli.train_cmd", "main", "BootsTAP finetuning (Hydra app)"),
    "pretrain": ("bootstap.cli.pretrain_cmd", "main", "supervised pretraining on synthetic clips (Hydra app)"),
    "eval": ("bootstap.cli.eval_cmd", "main", "TAP-Vid evaluation on a labeled set (Hydra app)"),
    "eval-unlabeled": ("bootstap.cli.eval_unlabeled_cmd", "main", "label-free metrics on real video (Hydra app)"),
    "track": ("bootstap.cli.video.track_cmd", "main", "track points in a video or an MCAP / bag camera topic; writes npz/json, overlay video, contact sheet"),
    "track-report": ("bootstap.cli.video.track_report_cmd", "main", "is the tracker holding on long footage? a label-free table against Lucas-Kanade; "
                     "--boomerang: return error"),
    "ingest": ("bootstap.data.intake.ingest", "main", "videos / MCAP logs / ROS bags -> tar shards of fixed-length clips"),
    "inspect": ("bootstap.data.intake.inspect", "main", "describe the camera topics of an MCAP file or ROS bag, or a video's streams"),
    "label": ("bootstap.cli.video.label_cmd", "main", "label points on your own video / MCAP / bag in a local page -> a TAP-Vid set for eval"),
    "export": ("bootstap.cli.export_cmd", "main", "convert a checkpoint between the project, official npz and torch formats; --online: ONNX"),
}


def usage() -> str:
    lines = ["usage: bootstap <command> [args...]", "", "commands:"]
    width = max(len(c) for c in COMMANDS)
    for name, (_, _, text) in COMMANDS.items():
        lines.append(f"  {name.ljust(width)}  {text}")
    lines.append("")
    lines.append("Run `bootstap <command> --help` for a command's options.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"bootstap: unknown command {name!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module_name, func_name, _ = COMMANDS[name]
    if _bad_overrides(name, rest):
        return 2
    module = importlib.import_module(module_name)
    # Hydra and argparse both read sys.argv; present them the command's own view.
    sys.argv = [f"bootstap {name}", *rest]
    result = getattr(module, func_name)(rest)
    return int(result or 0)


def _bad_overrides(name: str, rest: list[str]) -> bool:
    """Hydra apps: unknown keys (with or without +/++) and group options fail here, before any output."""
    from bootstap.cli.overrides import HYDRA_APPS, OverrideError, check_overrides

    if name not in HYDRA_APPS:
        return False
    try:
        check_overrides(name, rest)
    except OverrideError as e:
        print(f"bootstap {name}: error: {e}", file=sys.stderr)
        return True
    return False


if __name__ == "__main__":
    raise SystemExit(main())
