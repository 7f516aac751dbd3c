"""`bootstap train`: the BootsTAP finetuning Hydra app (and the shared runner for `pretrain`)."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from bootstap.train.train_config import ConfigError, register

log = logging.getLogger("bootstap")
CONF_DIR = Path(__file__).resolve().parents[2] / "conf"
register()


def run(dcfg: DictConfig) -> None:
    from bootstap.train.loop import train

    try:
        cfg = OmegaConf.to_object(dcfg)  # dataclass schemas: runs every __post_init__ check
    except (ValueError, TypeError) as e:
        raise SystemExit(f"bootstap: invalid configuration: {e}") from None
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    text = OmegaConf.to_yaml(dcfg, resolve=True)
    (run_dir / "config.yaml").write_text(text)  # the resolved config, saved with the run
    from bootstap.data.types import NoUsableData
    from bootstap.train.checkpointing import ResumeError
    from model.checkpoint import CheckpointError

    try:
        train(cfg, run_dir, text)
    except (ConfigError, CheckpointError, ResumeError) as e:
        raise SystemExit(f"bootstap: {e}") from None
    except NoUsableData as e:  # bad input: one line, exit 2 (the traceback is in the run's log file)
        log.debug("no usable data", exc_info=True)
        print(f"bootstap: data.real: {e}", file=sys.stderr)
        raise SystemExit(2) from None


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="train")
def _train(dcfg: DictConfig) -> None:
    run(dcfg)


def main(argv: list[str] | None = None) -> int:
    if argv is not None:
        sys.argv = ["bootstap train", *argv]
    _train()
    return 0
