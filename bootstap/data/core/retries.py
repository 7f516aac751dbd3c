"""Timeouts and retries of object-storage accesses (`remote.open_read`, `exists`, `stat`, `glob`).

A store that stops answering must not stall a run: every request has a client-side timeout
(``data.storage.timeout_s``: aiohttp's connect and read timeouts for http(s)://, botocore's for s3://,
`client_timeouts`), and a failed open or read that looks transient (a timeout, a dropped or refused
connection, a 5xx answer) is tried again up to ``data.storage.retries`` more times, with a short
back-off. After the last try the error is a `RemoteError`, one line naming the URL
("s3://b/x.tar: no answer within 60 s (3 tries; ...)"), which the sources skip and count like a
damaged local file. A missing or forbidden object is not retried.

A read retries from where it stood: fsspec's buffered files move their position only after a block
arrives (and cache no failed block), so reading again asks for the same range.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Iterator

BACKOFF_S = 0.5  # before the second try; doubles, at most MAX_BACKOFF_S
MAX_BACKOFF_S = 5.0
_TRANSIENT_NAMES = ("Timeout", "Connection", "Disconnected", "Payload", "IncompleteRead")


def _chain(e: BaseException) -> Iterator[BaseException]:
    seen: set[int] = set()
    while e is not None and id(e) not in seen and len(seen) < 8:
        seen.add(id(e))
        yield e
        e = e.__cause__ or e.__context__


def timed_out(e: BaseException) -> bool:
    """Whether ``e`` (or what it wraps: fsspec's HTTP info turns any failure into FileNotFoundError) is a timeout."""
    return any(isinstance(x, TimeoutError) or any("Timeout" in c.__name__ for c in type(x).__mro__) for x in _chain(e))


def transient(e: BaseException) -> bool:
    """A failure that another try may not meet: a timeout, a lost or refused connection, a cut body, a 5xx."""
    if isinstance(e, (PermissionError, IsADirectoryError, NotADirectoryError)):
        return False
    for x in _chain(e):
        if isinstance(x, (TimeoutError, ConnectionError)):
            return True
        if any(part in c.__name__ for c in type(x).__mro__ for part in _TRANSIENT_NAMES):
            return True
        status = getattr(x, "status", None)
        if isinstance(status, int) and status >= 500:
            return True
    return False


def client_timeouts(protocol: str, timeout_s: float) -> dict[str, Any]:
    """fsspec keywords that bound each request of one protocol by ``timeout_s`` (connect, and wait between bytes)."""
    if protocol in ("http", "https"):
        try:
            import aiohttp
        except ImportError:  # fsspec's HTTP filesystem needs it: the open fails with its own message
            return {}
        return {"client_kwargs": {"timeout": aiohttp.ClientTimeout(total=None, sock_connect=timeout_s,
                                                                   sock_read=timeout_s)}}
    if protocol in ("s3", "s3a"):
        return {"config_kwargs": {"connect_timeout": timeout_s, "read_timeout": timeout_s}}
    return {}


def retrying(url: str, fn: Callable[[], Any], timeout_s: float, retries: int,
             describe: Callable[[str, BaseException], str], error: type[Exception]) -> Any:
    """``fn()``, tried again on transient failures; after the last try ``error`` (one line naming ``url``)."""
    tries = 1 + retries
    for k in range(tries):
        try:
            return fn()
        except error:
            raise
        except Exception as e:
            if k + 1 < tries and transient(e):
                time.sleep(min(BACKOFF_S * 2 ** k, MAX_BACKOFF_S))
                continue
            n = f"{k + 1} {'try' if k == 0 else 'tries'}"
            if timed_out(e):
                msg = (f"{url}: no answer within {timeout_s:g} s ({n}; data.storage.timeout_s={timeout_s:g}, "
                       f"data.storage.retries={retries})")
            else:
                msg = describe(url, e) + (f" ({n})" if transient(e) else "")
            raise error(msg) from None
    raise AssertionError("unreachable")


class PatientReader:
    """A binary file of an object whose reads are retried (`retrying`); everything else is the file's own."""

    def __init__(self, f: Any, call: Callable[[Callable[[], Any]], Any]) -> None:
        self._f, self._call = f, call

    def read(self, n: int = -1) -> bytes:
        return self._call(lambda: self._f.read(n))

    def readinto(self, buf: Any) -> int:
        view = memoryview(buf).cast("B")
        data = self.read(len(view))
        view[:len(data)] = data
        return len(data)

    def __getattr__(self, name: str) -> Any:  # seek, tell, seekable, size, close, ... (no request of their own)
        return getattr(self._f, name)

    def __enter__(self) -> "PatientReader":
        return self

    def __exit__(self, *exc: Any) -> None:
        self._f.close()


__all__ = ["client_timeouts", "retrying", "timed_out", "transient", "PatientReader"]
