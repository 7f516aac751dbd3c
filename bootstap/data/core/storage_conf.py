"""How URLs in data specs are opened: `StorageConf` (`data.storage` in the training config, or
``--storage-option KEY=VALUE`` pairs), set once per process by `configure` and exported (`ENV_VAR`, JSON)
to the worker processes started later; `storage_options` turns it into one protocol's fsspec keywords.

Credentials never come from the config: a key, secret, token or password there, or a user:password@ part
of an endpoint URL, is refused (`check_no_secrets`, `check_endpoint`), because configs are saved with the
run and logged; the clients read them from the environment.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from dataclasses import dataclass, field
from typing import Any, Dict, Optional

from bootstap.data.core import retries

ENV_VAR = "BOOTSTAP_STORAGE"
_SECRET_PARTS = {"key", "secret", "token", "password", "passwd", "credential", "credentials", "sas"}
_SECRET_NAMES = {"connection_string", "aws_access_key_id", "aws_secret_access_key", "aws_session_token"}


def check_no_secrets(options: Any, where: str) -> None:
    """Raise ValueError when ``options`` (nested dicts included) holds a credential-like key."""
    if not isinstance(options, dict):
        return
    for k, v in options.items():
        name = str(k).lower()
        if name in _SECRET_NAMES or _SECRET_PARTS & set(re.split(r"[_\-.]", name)):
            raise ValueError(f"{where}{' ' if where.startswith('-') else '.'}{k}: credentials are not taken from the config (it is saved with the run "
                             "and logged); set them in the environment (AWS_ACCESS_KEY_ID / AWS_SECRET_ACCESS_KEY / "
                             "AWS_SESSION_TOKEN, AWS_PROFILE, GOOGLE_APPLICATION_CREDENTIALS)")
        check_no_secrets(v, f"{where}.{k}")


@dataclass
class StorageConf:
    """How URLs in data specs are opened (`data.storage` in the training config)."""

    endpoint_url: Optional[str] = None  # S3-compatible server (MinIO, Ceph, ...); null: AWS_ENDPOINT_URL or AWS
    anon: bool = False  # anonymous access (public buckets)
    region: Optional[str] = None  # S3 region; null: AWS_REGION / AWS_DEFAULT_REGION / the client's default
    # seconds a request may go without an answer (to connect, or between bytes of a read) before its try fails
    # (http(s):// and s3:// clients; other stores only retry); then `retries` more tries, then the object is skipped
    timeout_s: float = 60.0
    retries: int = 2
    options: Dict[str, Any] = field(default_factory=dict)  # more fsspec filesystem keywords, passed as given

    def __post_init__(self) -> None:
        check_no_secrets(self.options, "data.storage.options")
        check_endpoint(self.endpoint_url, "data.storage.endpoint_url")
        if not self.timeout_s > 0:
            raise ValueError(f"data.storage.timeout_s must be > 0, got {self.timeout_s:g}")
        if self.retries < 0:
            raise ValueError(f"data.storage.retries must be >= 0, got {self.retries}")


def check_endpoint(url: str | None, where: str) -> None:
    """Refuse an endpoint URL with a user:password@ part (it would be saved and logged)."""
    if url and re.match(r"^[A-Za-z][A-Za-z0-9+.\-]*://[^/@]*@", str(url)):
        raise ValueError(f"{where}: credentials are not taken from the config (it is saved with the run and "
                         "logged); drop the user:password@ part and set them in the environment")


def conf_from_pairs(pairs: list[str], where: str = "--storage-option") -> StorageConf:
    """``["endpoint_url=http://host:9000", "anon=true", "default_block_size=1048576"]`` -> `StorageConf`
    (the named fields, everything else into ``options``; values read as YAML scalars)."""
    import yaml

    fields = {f.name for f in dataclasses.fields(StorageConf)} - {"options"}
    kw: dict[str, Any] = {"options": {}}
    for pair in pairs:
        key, eq, text = pair.partition("=")
        key = key.strip()
        if not eq or not key:
            raise ValueError(f"{where} {pair!r}: expected KEY=VALUE")
        value = yaml.safe_load(text) if text.strip() else ""
        check_no_secrets({key: value}, where)
        if key == "endpoint_url":
            check_endpoint(value, f"{where} endpoint_url")
        if key in fields:
            kw[key] = value
        else:
            kw["options"][key] = value
    return StorageConf(**kw)


_CONF: StorageConf | None = None


def configure(conf: StorageConf | dict | None) -> StorageConf:
    """Set this process's storage options (and export them to child processes through `ENV_VAR`)."""
    global _CONF
    if conf is None:
        conf = StorageConf()
    elif isinstance(conf, dict):
        conf = StorageConf(**conf)
    else:
        conf = StorageConf(**dataclasses.asdict(conf))  # re-checks a config built without __post_init__
    _CONF = conf
    os.environ[ENV_VAR] = json.dumps(dataclasses.asdict(conf), sort_keys=True)
    return conf


def forget() -> None:
    """Drop the options `configure` set (a new job in the same process, or a test); the exported copy stays
    in the environment until the caller removes it."""
    global _CONF
    _CONF = None


def current() -> StorageConf:
    """The options `configure` set, else those exported by a parent process, else the defaults."""
    global _CONF
    if _CONF is None:
        raw = os.environ.get(ENV_VAR)
        _CONF = StorageConf(**json.loads(raw)) if raw else StorageConf()
    return _CONF


def storage_options(protocol: str) -> dict[str, Any]:
    """fsspec keywords for one protocol from the current `StorageConf`."""
    c = current()
    opts: dict[str, Any] = retries.client_timeouts(protocol, c.timeout_s)
    if protocol in ("s3", "s3a"):
        if c.endpoint_url:
            opts["endpoint_url"] = c.endpoint_url
        if c.anon:
            opts["anon"] = True
        if c.region:
            opts["client_kwargs"] = {"region_name": c.region}
    elif protocol in ("gs", "gcs") and c.anon:
        opts["token"] = "anon"
    for k, v in c.options.items():
        if isinstance(v, dict) and isinstance(opts.get(k), dict):
            opts[k] = {**opts[k], **v}
        else:
            opts[k] = v
    return opts
