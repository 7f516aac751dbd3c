"""Command-line overrides checked against the config schemas before Hydra runs.

Hydra rejects `optim.lrr=1` but suggests `+optim.lrr=1`, which it then accepts: the key is
ignored by the trainer and stored in `config.yaml`. Here every override is checked the same
way whatever its prefix (none, `+`, `++`, `~`), against the dataclass schema of the app, with
a "did you mean" suggestion; a group selection (`data=...`) is checked against the YAML files
of its group (`conf/<group>/*.yaml`, never the `*_schema` entries). Nothing is written before
these checks pass, so a typo leaves no run folder behind. `unknown_keys` does the same for a
composed config (keys that reached it some other way).
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import typing
from pathlib import Path
from typing import Any, Iterable

CONF_DIR = Path(__file__).resolve().parents[2] / "conf"  # the Hydra configs, at the repository root


# command -> (primary config in conf/, "module:Schema" of its root)
HYDRA_APPS: dict[str, tuple[str, str]] = {
    "train": ("train", "bootstap.train.train_config:TrainConf"),
    "pretrain": ("pretrain", "bootstap.train.train_config:TrainConf"),
    "eval": ("eval", "bootstap.evaluation.eval_config:EvalAppConfig"),
    "eval-unlabeled": ("eval_unlabeled", "bootstap.evaluation.eval_config:EvalUnlabeledAppConfig"),
}


class OverrideError(ValueError):
    """One line saying which override is wrong and what would be right."""


def app_groups(config_name: str) -> list[str]:
    """The config groups named in the defaults list of conf/<config_name>.yaml and the configs it includes
    (Hydra's own excluded)."""
    from omegaconf import OmegaConf

    groups = []
    for entry in OmegaConf.to_container(OmegaConf.load(CONF_DIR / f"{config_name}.yaml")).get("defaults", []):
        if isinstance(entry, dict):
            for key in entry:
                name = key.split("@")[0].removeprefix("override ").strip().lstrip("/")
                if not name.startswith("hydra"):
                    groups.append(name)
        elif isinstance(entry, str) and (CONF_DIR / f"{entry}.yaml").is_file():  # a shared list (train_groups)
            groups += app_groups(entry)
    return groups


def group_choices(group: str) -> list[str]:
    """The options of a config group: its YAML files (the `*_schema` entries are not choices)."""
    return sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))


def closest(word: str, candidates: Iterable[str]) -> str | None:
    close = difflib.get_close_matches(word, list(candidates), n=1, cutoff=0.6)
    return close[0] if close else None


def _fields(schema: type) -> dict[str, Any]:
    hints = typing.get_type_hints(schema)
    return {f.name: hints.get(f.name, Any) for f in dataclasses.fields(schema)}


def _unwrap(tp: Any) -> Any:
    """Optional[X] -> X; anything else unchanged."""
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    return args[0] if typing.get_origin(tp) is typing.Union and len(args) == 1 else tp


def check_key(schema: type, key: str) -> None:
    """Raise OverrideError unless `key` (dotted) names a field of `schema` or lies inside a free-form dict."""
    node: Any = schema
    for depth, part in enumerate(key.split(".")):
        if not (isinstance(node, type) and dataclasses.is_dataclass(node)):
            return  # a dict / list / Any field: free-form below this point
        fields = _fields(node)
        if part not in fields:
            where = ".".join(key.split(".")[:depth])
            near = closest(part, fields)
            hint = (f"did you mean {where + '.' if where else ''}{near}?" if near
                    else f"the keys{' of ' + where if where else ''} are: {', '.join(fields)}")
            raise OverrideError(f"{key} is not a config key; {hint}")
        node = _unwrap(fields[part])


def _values(override: Any) -> list[str]:
    try:
        if override.is_sweep_override():
            return list(override.sweep_string_iterator())
        return [override.get_value_element_as_str()]
    except Exception:  # range()/glob() sweeps need Hydra's config loader: let Hydra check those
        return []


def check_overrides(command: str, argv: list[str]) -> None:
    """Raise OverrideError for the first unknown key or group option among the overrides of argv."""
    from hydra._internal.utils import get_args_parser
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    config_name, schema_path = HYDRA_APPS[command]
    args, _ = get_args_parser().parse_known_args(argv)
    if args.config_name or args.config_path or args.config_dir:
        return  # another primary config: Hydra's own checks only
    try:
        overrides = OverridesParser.create().parse_overrides(args.overrides)
    except HydraException:
        return  # a syntax error: Hydra's message is the right one
    module, name = schema_path.split(":")
    schema = getattr(importlib.import_module(module), name)
    groups = app_groups(config_name)
    for o in overrides:
        key = o.key_or_group
        if key.startswith("hydra") or o.package is not None:
            continue
        if key in groups:
            if o.is_delete():
                continue
            choices = group_choices(key)
            for value in _values(o):
                if value not in choices:
                    near = closest(value, choices)
                    raise OverrideError(f"{key}={value} is not an option of group {key}; "
                                        f"{f'did you mean {near}? ' if near else ''}choices: {', '.join(choices)}")
            continue
        if "." not in key and key not in _fields(schema):
            near = closest(key, [*groups, *_fields(schema)])
            raise OverrideError(f"{key} is neither a config group nor a key; " + (
                f"did you mean {near}?" if near else f"groups: {', '.join(groups)}; keys: {', '.join(_fields(schema))}"))
        check_key(schema, key)


def unknown_keys(cfg: Any) -> list[str]:
    """Dotted keys of a composed DictConfig that are not fields of the node's dataclass schema."""
    from omegaconf import DictConfig, OmegaConf

    found: list[str] = []

    def walk(node: Any, prefix: str) -> None:
        kind = OmegaConf.get_type(node)
        names = {f.name for f in dataclasses.fields(kind)} if dataclasses.is_dataclass(kind) else None
        for k in node.keys():
            full = f"{prefix}{k}"
            if names is not None and k not in names:
                near = closest(str(k), names)
                found.append(f"{full} is not a config key" + (f"; did you mean {prefix}{near}?" if near else ""))
                continue
            child = node._get_node(k)
            if isinstance(child, DictConfig) and not child._is_missing() and not child._is_none():
                walk(child, f"{full}.")

    walk(cfg, "")
    return found


def missing_key_message(cfg: Any, key: str) -> str:
    """One line for a required key (`???`) left unset: which key, and the form of its value."""
    from omegaconf import ListConfig

    node = cfg
    for part in key.split("."):
        node = node._get_node(part) if node is not None and hasattr(node, "_get_node") else None
    example = f"'{key}=[PATH, ...]'" if isinstance(node, ListConfig) else f"{key}=..."
    return f"{key} is required: add {example} to the command line"
