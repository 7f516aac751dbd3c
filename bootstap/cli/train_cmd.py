"""`bootstap train`: the BootsTAP finetuning Hydra app (and the shared runner for `pretrain`)."""

from __future__ import annotations

import logging
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from bootstap.cli import help_text
from bootstap.cli.app import UserError, run_app, typed
from bootstap.train.train_config import ConfigError, register, validate
from model.files import atomic_write

log = logging.getLogger("bootstap")
register()
help_text.register()


def _checked(dcfg: DictConfig):
    """The typed config after every check (`app.typed`, the warm-up fit, `validate`), before anything is written."""
    from bootstap.runtime.dist import env_info
    from bootstap.train.train_config import TrainConf
    from bootstap.train.run.warmup_fit import KEY, fit_warmup, set_on_command_line

    cfg = typed(dcfg, TrainConf)
    note = fit_warmup(cfg, explicit=set_on_command_line(HydraConfig.get().overrides.task))
    info = env_info()  # torchrun / SLURM variables: no process group needed yet
    try:
        validate(cfg, info.world_size)  # train() checks again
    except ConfigError as e:
        raise UserError(str(e)) from None
    if note:
        if info.is_main:
            log.warning(note)
        OmegaConf.update(dcfg, KEY, cfg.optim.warmup_steps)  # config.yaml records the warm-up that ran
    return cfg


def run(dcfg: DictConfig, run_dir: Path) -> None:
    """The train / pretrain task: check, save the resolved config, train (`train.loop.train`)."""
    from bootstap.data.core.types import NoUsableData
    from bootstap.train.run.checkpointing import ResumeError
    from bootstap.train.run.loop import train
    from model.checkpoint import CheckpointError

    cfg = _checked(dcfg)
    run_dir.mkdir(parents=True, exist_ok=True)
    text = OmegaConf.to_yaml(dcfg, resolve=True)
    atomic_write(run_dir / "config.yaml", text)  # the resolved config, saved with the run
    try:
        train(cfg, run_dir, text)
    except (ConfigError, CheckpointError, ResumeError) as e:
        raise UserError(str(e)) from None
    except NoUsableData as e:  # bad input: one line (the traceback is in the run's log file)
        log.debug("no usable data", exc_info=True)
        raise UserError(f"data.real: {e}") from None


def main(argv: list[str] | None = None) -> int:
    return run_app("train", "bootstap train", argv, run)
