"""Progress bars for the commands that run longer than a few seconds (tqdm, on stderr).

Bars show only on a terminal (`disable=None`), so logs, pipes and tests see no bar. Log lines
printed while a bar runs go through `tqdm.write` (`logs_above_bar`), so they do not break it.
"""

from __future__ import annotations

import contextlib
from typing import Any, Iterable, Iterator


def bar(iterable: Iterable[Any], desc: str, total: int | None = None, unit: str = "it") -> Any:
    from tqdm import tqdm

    return tqdm(iterable, desc=desc, total=total, unit=unit, disable=None, dynamic_ncols=True, leave=False)


@contextlib.contextmanager
def logs_above_bar() -> Iterator[None]:
    from tqdm.contrib.logging import logging_redirect_tqdm

    with logging_redirect_tqdm():
        yield
