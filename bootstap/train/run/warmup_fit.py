"""An inherited learning-rate warm-up shortened to fit a shortened run.

`bootstap train trainer.steps=5` should run: the warm-up comes from `conf/optim/adamw.yaml`
(or a preset), and nobody who shortens a run expects to learn about it. A warm-up the user
set on the command line is theirs: `validate` still rejects it when it cannot work.
"""

from __future__ import annotations

from bootstap.train.train_config import TrainConf

KEY = "optim.warmup_steps"


def set_on_command_line(overrides: list[str], key: str = KEY) -> bool:
    """Whether one of Hydra's task overrides (`a.b=1`, `+a.b=1`, `++a.b=1`) sets `key`."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    return any(o.key_or_group == key for o in OverridesParser.create().parse_overrides(list(overrides)))


def fit_warmup(cfg: TrainConf, explicit: bool) -> str | None:
    """Shorten a warm-up the user did not set that is not below trainer.steps; the warning, or None.

    The new warm-up is a quarter of the run (the default's share: 5 of 20 steps).
    """
    steps, warmup = cfg.trainer.steps, cfg.optim.warmup_steps
    if explicit or steps <= 1 or warmup < steps:
        return None
    cfg.optim.warmup_steps = steps // 4
    return (f"{KEY}={warmup} (not set on the command line) does not fit trainer.steps={steps}: "
            f"warming up for {cfg.optim.warmup_steps} step{'s' * (cfg.optim.warmup_steps != 1)} instead (set {KEY}=N to choose)")
