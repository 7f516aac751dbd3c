"""`bootstap pretrain`: supervised TAPNext training on synthetic clips, on the trainer's infrastructure."""

from __future__ import annotations

from bootstap.cli.app import run_app
from bootstap.cli.train_cmd import run


def main(argv: list[str] | None = None) -> int:
    return run_app("pretrain", "bootstap pretrain", argv, run)
