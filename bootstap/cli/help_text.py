"""`bootstap <hydra app> --help`: the resolvers behind the help templates in conf/hydra/help/.

The prose and the key list live in the YAML templates; these resolvers fill in what the
composed config knows, so the help cannot drift from the configs:

    ${bootstap_groups:}                 every config group of the app with its real choices
                                        (conf/<group>/*.yaml; the *_schema entries are not choices)
    ${bootstap_key:optim.lr,'text'}     one line: the key, its value in the composed config, the text

Values are those of the composed config, so `bootstap train experiment=debug --help` shows
the preset's. `print_help` composes the config and prints the resolved template itself: Hydra's own
`--help` also formats every config group of Hydra's (launchers, sweepers, ...) and of the app for
``$APP_CONFIG_GROUPS``, which these templates do not use, and that took ~90 % of its 5-8 s here.
The templates therefore use no ``$`` placeholders (`print_help` refuses one).
"""

from __future__ import annotations

import sys
from typing import Any

KEY_WIDTH = 34


def _format(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_format(v) for v in value) + "]"
    if hasattr(value, "value") and not isinstance(value, (int, float, str)):  # an Enum
        return str(value.value)
    return str(value)


def key_line(key: str, text: str, *, _root_: Any) -> str:
    from omegaconf import OmegaConf

    parent, _, leaf = key.rpartition(".")
    if OmegaConf.is_missing(OmegaConf.select(_root_, parent) if parent else _root_, leaf):
        value = "???  (required)"
    else:
        node = OmegaConf.select(_root_, key)
        value = _format(OmegaConf.to_container(node) if OmegaConf.is_config(node) else node)
    return f"  {key}={value}".ljust(KEY_WIDTH) + f"  {text}"


def groups_block(*, _root_: Any) -> str:
    from bootstap.cli.overrides import app_groups, group_choices

    choices = _root_.hydra.runtime.choices
    groups = app_groups(_root_.hydra.job.config_name)
    if not groups:
        return "  (none: every setting is a key below)"
    width = max(len(g) for g in groups) + 2
    lines = []
    for group in groups:
        chosen = choices.get(group)
        names = [f"{c}*" if c == chosen else c for c in group_choices(group)]
        lines.append(f"  {group.ljust(width)}{', '.join(names)}")
    return "\n".join(lines) + "\n  (* = selected now; pick another with group=option)"


HELP_FLAGS = ("--help", "-h")


def wants_help(argv: list[str]) -> bool:
    """``--help`` among plain overrides (other flags, such as ``-m`` or ``--cfg``, go to Hydra as they are)."""
    flags = [a for a in argv if a.startswith("-")]
    return bool(flags) and all(a in HELP_FLAGS for a in flags)


def print_help(config_dir: str, config_name: str, argv: list[str], prog: str) -> int:
    """``<app> [overrides] --help``: the app's help template, resolved on the composed config; an override
    that does not compose is one line and exit code 2."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    register()
    overrides = [a for a in argv if a not in HELP_FLAGS]
    try:
        with initialize_config_dir(version_base="1.3", config_dir=config_dir, job_name=config_name):
            cfg = compose(config_name, overrides=overrides, return_hydra_config=True)
        text = cfg.hydra.help.template
    except (HydraException, OmegaConfBaseException) as e:
        print(f"{prog}: error: {str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__}", file=sys.stderr)
        return 2
    if "$" in text:
        raise ValueError(f"conf/hydra/help for {config_name}: a '$' placeholder in the template (not supported)")
    print(text)
    return 0


def register() -> None:
    from omegaconf import OmegaConf

    OmegaConf.register_new_resolver("bootstap_key", key_line, replace=True)
    OmegaConf.register_new_resolver("bootstap_groups", groups_block, replace=True)
