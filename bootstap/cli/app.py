"""How every Hydra command starts and ends: one runner for train, pretrain, eval and eval-unlabeled.

    def main(argv=None) -> int:
        return run_app("eval", "bootstap eval", argv, lambda cfg, out_dir: evaluate(typed(cfg, EvalAppConfig), out_dir))

`run_app` composes ``conf/<config_name>.yaml`` with the command line (Hydra), calls ``task(dcfg,
run_dir)`` and returns the exit code (the task's int, else 0). A problem the user can fix (`UserError`, ValueError,
FileNotFoundError, OmegaConf errors, a write that fails: `model.files.WriteFailed`) is one line, ``<prog>: error: <message>``, exit code 2, and a run
folder that nothing was written to is removed; ``HYDRA_FULL_ERROR=1`` shows the traceback instead.
`typed` turns the composed config into its dataclass schema after the checks every app shares.
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path
from typing import Any, Callable

from bootstap.cli import help_text
from bootstap.cli.overrides import CONF_DIR


class UserError(ValueError):
    """A problem with the user's input, reported as one line without a traceback."""


def typed(dcfg: Any, schema: type) -> Any:
    """The dataclass config of ``schema`` from a composed DictConfig, or a one-line `UserError`
    (unknown keys that got past the command-line check, missing mandatory values, bad types)."""
    from omegaconf import OmegaConf
    from omegaconf.errors import MissingMandatoryValue, OmegaConfBaseException

    from bootstap.cli.overrides import missing_key_message, unknown_keys

    problems = unknown_keys(dcfg)
    if problems:
        raise UserError(problems[0])
    try:
        obj = OmegaConf.to_object(dcfg)  # every __post_init__ check runs here
    except MissingMandatoryValue as e:
        raise UserError(missing_key_message(dcfg, getattr(e, "full_key", None) or "?")) from None
    except OmegaConfBaseException as e:
        raise UserError(str(e).splitlines()[0]) from None
    if not isinstance(obj, schema):
        raise UserError(f"the composed config is a {type(obj).__name__}, expected {schema.__name__}")
    return obj


def run_app(config_name: str, prog: str, argv: list[str] | None, task: Callable[[Any, Path], Any]) -> int:
    """Run ``task(dcfg, run_dir)`` as the Hydra app of ``conf/<config_name>.yaml``; the exit code."""
    import hydra
    from hydra.core.hydra_config import HydraConfig

    from bootstap.cli.run_folder import discard_if_fresh
    from augment.device_view import forget_warnings as forget_view_warnings
    from bootstap.data.sources import forget_warnings
    from model.files import WriteFailed

    if argv is not None:
        sys.argv = [prog, *argv]
    if help_text.wants_help(sys.argv[1:]):
        return help_text.print_help(str(CONF_DIR), config_name, sys.argv[1:], prog)
    state: dict[str, int] = {"rc": 0}

    @hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name=config_name)
    def _app(dcfg: Any) -> None:
        run_dir = Path(HydraConfig.get().runtime.output_dir)
        forget_warnings()
        forget_view_warnings()
        try:
            rc = task(dcfg, run_dir)
            state["rc"] = rc if isinstance(rc, int) else 0  # tasks may return their result
        except (UserError, ValueError, FileNotFoundError, WriteFailed) as e:
            discard_if_fresh(run_dir)  # nothing was written: leave no run folder behind
            if os.environ.get("HYDRA_FULL_ERROR") == "1":
                raise
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
            print(f"{prog}: error: {msg}", file=sys.stderr)
            state["rc"] = 2

    root = logging.getLogger()
    before = (list(root.handlers), root.level)
    try:
        _app()
    except SystemExit as e:  # Hydra's own exits (bad override syntax, --help, --cfg)
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    finally:
        _restore_logging(root, *before)
    return state["rc"]


def _restore_logging(root: logging.Logger, handlers: list[logging.Handler], level: int) -> None:
    """Hydra points the root logger at the run's app.log and console for the job and leaves them there. In a
    long-lived process (a notebook, a test session, a sweep's next job) the next record would go to a
    finished run's file, reopened even after that folder was removed; put back what was there before."""
    for h in list(root.handlers):
        if h not in handlers:
            root.removeHandler(h)
            h.close()
    for h in handlers:
        if h not in root.handlers:
            root.addHandler(h)
    root.setLevel(level)


__all__ = ["CONF_DIR", "UserError", "run_app", "typed"]
