"""Inputs and outputs on object storage: any fsspec URL (``s3://``, ``gs://``, ``http(s)://``, ``memory://``,
``file://``) read and written like a local path.

    remote.is_url("s3://bucket/shards/a.tar")            # True ("shards/a.tar": False)
    with remote.open_read("s3://bucket/logs/run.mcap") as f: ...   # seekable, buffered, range requests
    remote.glob("s3://bucket/shards/*.tar")              # ['s3://bucket/shards/a.tar', ...]
    w = remote.atomic_writer("s3://bucket/out/x.tar"); w.file.write(...); w.commit()

Every function takes local paths too and then does what the standard library does, so callers need
no branch of their own.

* **Reading** is a stream: `open_read` opens the object through its fsspec filesystem with a block
  cache (`BLOCK_SIZE` blocks, or the ``default_block_size`` option, fetched by range requests), so tar shards, mp4s and MCAP logs are read
  as far as they are needed, never downloaded whole first.
* **Writing** is atomic from a reader's point of view: a local file is written beside its target and
  renamed (`model.files.AtomicFile`); an object is written to a local temporary file and uploaded in
  one PUT (or one multipart upload, which also appears only when complete) on `commit`.
* **Stalls**: every request has a timeout (``timeout_s``) and a transient failure of an open or a read is
  tried ``retries`` more times (`retries.py`); then a `RemoteError` names the URL, and the sources skip
  and count the object. Local files get no timeout (a FIFO among the inputs is left out at scan time,
  `inputs.special_file`).
* **Options** (`storage_conf.StorageConf`: endpoint, anonymous access, region, timeouts, free-form fsspec
  keywords) are set once per process by `configure`, which also exports them (`ENV_VAR`, JSON) so that worker
  processes started later see the same. Credentials never come from the config: a key, secret,
  token or password there is refused (`check_no_secrets`), because configs are saved with the run
  and logged; the clients read them from the environment (``AWS_ACCESS_KEY_ID``,
  ``AWS_SECRET_ACCESS_KEY``, ``AWS_SESSION_TOKEN``, ``AWS_ENDPOINT_URL``, ``AWS_PROFILE``,
  ``GOOGLE_APPLICATION_CREDENTIALS``, ...).
"""

from __future__ import annotations

import contextlib
import glob as _glob
import json
import os
import re
import tempfile
from typing import Any, BinaryIO, Iterator

from bootstap.data.core import reading, retries
from bootstap.data.core.storage_conf import (  # noqa: F401  (the options, re-exported: remote.configure, ...)
    ENV_VAR, StorageConf, check_endpoint, check_no_secrets, conf_from_pairs, configure, current, forget,
    storage_options)
from model.files import AtomicFile, CommitOnExit, atomic_write, atomic_write_json

BLOCK_SIZE = 4 * 1024 * 1024  # bytes per range request when reading an object
_URL = re.compile(r"^([A-Za-z][A-Za-z0-9+.\-]+)://")


class RemoteError(OSError):
    """An object that cannot be read or written; the message is one line naming the URL."""


def is_url(path: Any) -> bool:
    """True for 'scheme://...' specs (fsspec URLs); local paths and Windows drives are not URLs."""
    return isinstance(path, str) and _URL.match(path) is not None


def protocol_of(url: str) -> str:
    return _URL.match(url).group(1).lower()


def fs_of(url: str) -> tuple[Any, str]:
    """(fsspec filesystem, path inside it) of a URL, with the configured options."""
    import fsspec

    try:
        return fsspec.core.url_to_fs(url, **storage_options(protocol_of(url)))
    except (ImportError, ValueError) as e:  # unknown protocol, or its package (s3fs, gcsfs) missing
        raise RemoteError(f"{url}: cannot open this kind of URL ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None


def _url(fs: Any, protocol: str, path: str) -> str:
    return path if is_url(path) else f"{protocol}://{path.lstrip('/') if protocol in ('s3', 's3a', 'gs', 'gcs') else path}"


def describe(url: str, e: BaseException) -> str:
    """One line for a failed access: what went wrong with which URL."""
    if isinstance(e, RemoteError):
        return str(e)
    if isinstance(e, FileNotFoundError):
        return f"{url}: no such object"
    if isinstance(e, PermissionError):
        return f"{url}: access denied (check the credentials in the environment and the bucket's policy)"
    text = str(e).splitlines()[0] if str(e) else ""
    return f"{url}: {type(e).__name__}: {text}"[:300]


@contextlib.contextmanager
def _errors(url: str) -> Iterator[None]:
    try:
        yield
    except RemoteError:
        raise
    except Exception as e:  # the clients raise many types (botocore, aiohttp): all mean "unreadable"
        raise RemoteError(describe(url, e)) from None


def _patient(url: str, fn: Any) -> Any:
    """``fn()`` with the configured retries (`retries.retrying`); a `RemoteError` naming ``url`` after the last."""
    c = current()
    return retries.retrying(url, fn, c.timeout_s, c.retries, describe, RemoteError)


def open_read(path: str | os.PathLike) -> BinaryIO:
    """A seekable binary stream of a local file or an object (block-cached range requests; each open and read
    with the configured timeout and retries)."""
    reading.opening(path)  # named in a data worker's stall message (bootstap/train/feed/loader.py)
    if not is_url(path):
        return open(path, "rb")
    fs, p = fs_of(path)
    block = int(current().options.get("default_block_size") or BLOCK_SIZE)
    f = _patient(path, lambda: fs.open(p, "rb", block_size=block, cache_type="blockcache"))
    return retries.PatientReader(f, lambda fn: _patient(path, fn))


def read_bytes(path: str | os.PathLike) -> bytes:
    with open_read(path) as f:
        return f.read()


def read_text(path: str | os.PathLike) -> str:
    return read_bytes(path).decode("utf-8")


def glob(pattern: str, hidden: bool = False) -> list[str]:
    """Sorted matches of a glob pattern (``**`` recursive), as URLs when the pattern is one; ``hidden``:
    local wildcards also match names starting with a dot."""
    if not is_url(pattern):
        return sorted(_glob.glob(pattern, recursive=True, include_hidden=hidden))
    fs, p = fs_of(pattern)
    fs.invalidate_cache()  # see objects written by other processes since the last listing
    return sorted(_url(fs, protocol_of(pattern), h) for h in _patient(pattern, lambda: fs.glob(p)))


def exists(path: str | os.PathLike) -> bool:
    if not is_url(path):
        return os.path.exists(path)
    fs, p = fs_of(path)
    fs.invalidate_cache()
    # http(s): strict, else fsspec answers False for a timeout or a refused connection ("does not exist")
    kw = {"strict": True} if protocol_of(path) in ("http", "https") else {}
    return bool(_patient(path, lambda: fs.exists(p, **kw)))


def isdir(path: str | os.PathLike) -> bool:
    if not is_url(path):
        return os.path.isdir(path)
    if protocol_of(path) in ("http", "https"):  # listing a page would fetch it whole: folders end in '/'
        return str(path).endswith("/")
    fs, p = fs_of(path)
    with _errors(path):
        return bool(fs.isdir(p))


def walk(folder: str) -> Iterator[tuple[str, list[str], list[str]]]:
    """(root, folders, files) like `os.walk` (symlinks not followed); roots are URLs for a URL."""
    if not is_url(folder):
        yield from os.walk(folder)
        return
    fs, p = fs_of(folder)
    proto = protocol_of(folder)
    with _errors(folder):
        for root, dirs, files in fs.walk(p):
            yield _url(fs, proto, root), dirs, files


def join(base: str | os.PathLike, name: str) -> str:
    if is_url(base):
        return f"{str(base).rstrip('/')}/{name}"
    return os.path.join(base, name)


def parent(path: str | os.PathLike) -> str:
    """The folder (or prefix) holding ``path``."""
    return str(path).rsplit("/", 1)[0] if is_url(path) else os.path.dirname(os.fspath(path))


def abspath(path: str | os.PathLike) -> str:
    return path if is_url(path) else os.path.abspath(path)


def stat(path: str | os.PathLike) -> tuple[int, int]:
    """(size in bytes, modification time in ns; 0 where the store does not say)."""
    if not is_url(path):
        st = os.stat(path)
        return st.st_size, st.st_mtime_ns
    fs, p = fs_of(path)
    info = _patient(path, lambda: fs.info(p))
    when = info.get("LastModified") or info.get("mtime") or info.get("created") or info.get("updated")
    if hasattr(when, "timestamp"):
        ns = int(when.timestamp() * 1e9)
    elif isinstance(when, (int, float)):
        ns = int(when * 1e9)
    else:
        ns = 0
    return int(info.get("size") or 0), ns


def makedirs(path: str | os.PathLike) -> None:
    """Create a local folder; object stores have none (a prefix exists once an object is under it)."""
    if not is_url(path):
        os.makedirs(path, exist_ok=True)
    elif protocol_of(path) in ("file", "local", "memory"):
        fs, p = fs_of(path)
        fs.makedirs(p, exist_ok=True)


def remove(path: str | os.PathLike) -> None:
    """Delete a file or object; a missing one is fine."""
    if not is_url(path):
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
        return
    fs, p = fs_of(path)
    with contextlib.suppress(FileNotFoundError), _errors(path):
        fs.rm_file(p)


class AtomicUpload(CommitOnExit):
    """Like `model.files.AtomicFile` for an object: write ``.file`` (a local temporary file), then
    `commit` uploads it as one complete object; `abort` drops it and nothing appears."""

    def __init__(self, url: str) -> None:
        self.url = url
        fd, self.tmp = tempfile.mkstemp(prefix="bootstap-upload-", suffix=".tmp")
        self.file: BinaryIO = os.fdopen(fd, "w+b")

    def write(self, data: bytes) -> int:
        return self.file.write(data)

    def commit(self) -> str:
        self.file.close()
        try:
            put_file(self.tmp, self.url)
        finally:
            os.unlink(self.tmp)
        return self.url

    def abort(self) -> None:
        if not self.file.closed:
            self.file.close()
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.tmp)


def put_file(local: str, url: str) -> None:
    """Upload a complete local file as the object ``url`` (one PUT, or one multipart upload)."""
    fs, p = fs_of(url)
    with _errors(url):
        fs.put_file(local, p)


def _local(path: str | os.PathLike) -> str | None:
    """The local path of a plain path or a file:// URL; None for other URLs."""
    if not is_url(path):
        return os.fspath(path)
    return fs_of(path)[1] if protocol_of(path) in ("file", "local") else None


def atomic_writer(path: str | os.PathLike) -> AtomicFile | AtomicUpload:
    """A writer whose file appears at ``path`` only on ``commit()`` (``.file``, ``commit``, ``abort``)."""
    local = _local(path)
    return AtomicFile(local) if local is not None else AtomicUpload(path)


def write_atomic(path: str | os.PathLike, data: bytes | str) -> None:
    """Write a whole file or object at once (temp + rename locally, one PUT on object stores)."""
    local = _local(path)
    if local is not None:
        atomic_write(local, data)
        return
    with AtomicUpload(path) as w:
        w.write(data.encode() if isinstance(data, str) else data)


def write_json(path: str | os.PathLike, obj: Any, **dumps: Any) -> None:
    """`model.files.atomic_write_json` for a local path, one PUT of the same text for an object."""
    local = _local(path)
    if local is not None:
        atomic_write_json(local, obj, **dumps)
        return
    write_atomic(path, json.dumps(obj, **dumps) + "\n")


__all__ = ["ENV_VAR", "BLOCK_SIZE", "RemoteError", "StorageConf", "conf_from_pairs", "configure", "current", "storage_options",
           "check_no_secrets", "is_url", "fs_of", "describe", "open_read", "read_bytes", "read_text", "glob",
           "exists", "isdir", "walk", "join", "parent", "abspath", "stat", "makedirs", "remove", "AtomicUpload", "put_file",
           "atomic_writer", "write_atomic", "write_json"]
