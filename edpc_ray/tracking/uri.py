"""Where a run's MLflow store is: the tracking URI (the config's, MLFLOW_TRACKING_URI, or a local sqlite file),
the check that a tracking server answers, and the lock that serialises the first connection to a sqlite store.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows: no lock; start runs on a fresh sqlite store one at a time there
    fcntl = None


def resolve_tracking_uri(config_uri: str = "") -> str:
    """The config's URI, else MLFLOW_TRACKING_URI, else sqlite:///<absolute cwd>/mlflow.db."""
    uri = config_uri or os.environ.get("MLFLOW_TRACKING_URI", "")
    if not uri:
        return f"sqlite:///{Path.cwd().resolve() / 'mlflow.db'}"
    if uri.startswith("sqlite:///") and not uri.startswith("sqlite:////"):
        return f"sqlite:///{Path(uri[len('sqlite:///') :]).resolve()}"  # relative sqlite path -> absolute
    if "://" not in uri:  # a plain directory would be the refused file store; take it as a folder for the db
        return f"sqlite:///{Path(uri).resolve() / 'mlflow.db'}"
    return uri


def check_tracking_server(uri: str, timeout_s: float = 5.0) -> None:
    """An http(s) tracking URI must answer ``/health`` within ``timeout_s``; else a ``ConfigError`` naming it
    (MLflow itself retries for minutes without a word). Other URIs (sqlite, databricks, ...) pass unchecked."""
    import urllib.error
    import urllib.request

    from edpc_ray.config import ConfigError

    if not uri.startswith(("http://", "https://")):
        return
    try:
        with urllib.request.urlopen(f"{uri.rstrip('/')}/health", timeout=timeout_s) as response:
            response.read(64)
    except urllib.error.HTTPError as err:
        if err.code in (401, 403):  # an authenticating proxy answered: the server is there
            return
        raise ConfigError(f"MLflow tracking server {uri} answered /health with HTTP {err.code}") from err
    except (OSError, ValueError) as err:  # refused, DNS, timeout (socket.timeout is an OSError)
        reason = getattr(err, "reason", err)
        raise ConfigError(
            f"MLflow tracking server {uri} is unreachable ({reason}; waited at most {timeout_s:g} s): start it, "
            "fix MLFLOW_TRACKING_URI / tracking_uri, or unset both for a local sqlite store"
        ) from err


def local_store(uri: str) -> Path | None:
    """The folder of a local sqlite store (its artifacts go beside it), None for any other store."""
    return Path(uri[len("sqlite:///") :]).parent if uri.startswith("sqlite:///") else None


@contextlib.contextmanager
def sqlite_lock(tracking_uri: str) -> Iterator[None]:
    """Holds an exclusive lock file beside a local sqlite store (``<db>.lock``); a no-op for other stores.

    MLflow migrates a fresh sqlite file on first connect, and two processes migrating at once collide
    ("duplicate column name", "No such index"): the second run of two started together died. Under this
    lock the first process migrates and the others find the schema current.
    """
    if not tracking_uri.startswith("sqlite:///") or fcntl is None:
        yield
        return
    db = Path(tracking_uri[len("sqlite:///") :])
    db.parent.mkdir(parents=True, exist_ok=True)
    with open(db.with_name(db.name + ".lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
