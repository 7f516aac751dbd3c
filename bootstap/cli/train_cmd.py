"""`bootstap train`: the BootsTAP finetuning Hydra app (and the shared runner for `pretrain`)."""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from bootstap.cli import help_text
from bootstap.cli.run_folder import discard_if_fresh
from bootstap.train.train_config import ConfigError, register, validate

log = logging.getLogger("bootstap")
CONF_DIR = Path(__file__).resolve().parents[2] / "conf"
register()
help_text.register()


def _checked(dcfg: DictConfig, run_dir: Path, prog: str):
    """The typed config after every check, or SystemExit with one line (and no run folder left behind)."""
    from omegaconf.errors import MissingMandatoryValue, OmegaConfBaseException

    from bootstap.cli.overrides import missing_key_message, unknown_keys
    from bootstap.runtime.dist import env_info
    from bootstap.train.warmup_fit import KEY, fit_warmup, set_on_command_line

    try:
        problems = unknown_keys(dcfg)  # keys that reached the config past the command-line check
        if problems:
            raise ConfigError(problems[0])
        cfg = OmegaConf.to_object(dcfg)  # dataclass schemas: runs every __post_init__ check
        note = fit_warmup(cfg, explicit=set_on_command_line(HydraConfig.get().overrides.task))
        info = env_info()  # torchrun / SLURM variables: no process group needed yet
        validate(cfg, info.world_size)  # before anything is written; train() checks again
    except MissingMandatoryValue as e:
        discard_if_fresh(run_dir)
        raise SystemExit(f"{prog}: error: {missing_key_message(dcfg, getattr(e, 'full_key', '') or '?')}") from None
    except (ValueError, TypeError, OmegaConfBaseException) as e:
        discard_if_fresh(run_dir)
        raise SystemExit(f"{prog}: error: invalid configuration: {str(e).splitlines()[0]}") from None
    if note:
        if info.is_main:
            log.warning(note)
        OmegaConf.update(dcfg, KEY, cfg.optim.warmup_steps)  # config.yaml records the warm-up that ran
    return cfg


def run(dcfg: DictConfig) -> None:
    from bootstap.train.loop import train

    prog = sys.argv[0] if sys.argv and sys.argv[0].startswith("bootstap") else "bootstap"
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    cfg = _checked(dcfg, run_dir, prog)
    run_dir.mkdir(parents=True, exist_ok=True)
    text = OmegaConf.to_yaml(dcfg, resolve=True)
    (run_dir / "config.yaml").write_text(text)  # the resolved config, saved with the run
    from bootstap.data.types import NoUsableData
    from bootstap.train.checkpointing import ResumeError
    from model.checkpoint import CheckpointError

    try:
        train(cfg, run_dir, text)
    except (ConfigError, CheckpointError, ResumeError) as e:
        raise SystemExit(f"{prog}: {e}") from None
    except NoUsableData as e:  # bad input: one line, exit 2 (the traceback is in the run's log file)
        log.debug("no usable data", exc_info=True)
        print(f"{prog}: data.real: {e}", file=sys.stderr)
        raise SystemExit(2) from None


@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="train")
def _train(dcfg: DictConfig) -> None:
    run(dcfg)


def main(argv: list[str] | None = None) -> int:
    if argv is not None:
        sys.argv = ["bootstap train", *argv]
    _train()
    return 0
