"""`bootstap pretrain`: supervised TAPNext training on synthetic clips, on the trainer's infrastructure."""

from __future__ import annotations

import sys

import hydra
from omegaconf import DictConfig

from bootstap.cli.train_cmd import CONF_DIR, run


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="pretrain")
def _pretrain(dcfg: DictConfig) -> None:
    run(dcfg)


def main(argv: list[str] | None = None) -> int:
    if argv is not None:
        sys.argv = ["bootstap pretrain", *argv]
    _pretrain()
    return 0
