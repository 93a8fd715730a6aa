"""Checkpoint storage: a local path or any URI pyarrow's filesystems read (s3://, gs://, hdfs://, file://).

On a cluster, ``storage_path`` must be a location every node reaches (a bucket or a shared mount), as for
Ray's own ``storage_path``: a checkpoint written by an actor on one node is read by its restart on another.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
from pathlib import Path
from typing import Any

import pyarrow.fs as pafs
import torch


class StorageError(Exception):
    """A stored file is missing, unreadable or corrupt; the message names the file."""


class CheckpointError(StorageError):
    """A torch checkpoint (``.pt``) cannot be loaded: truncated, not a checkpoint, or holding more than tensors."""


class Storage:
    """A directory under ``storage_path``; writes are atomic (temporary file, then move)."""

    def __init__(self, root: str) -> None:
        if "://" in root:
            self.fs, self.root = pafs.FileSystem.from_uri(root)
        else:
            self.fs, self.root = pafs.LocalFileSystem(), str(Path(root).expanduser().resolve())
        self.uri = root if "://" in root else self.root

    def child(self, *parts: str) -> Storage:
        """A folder below this one; each part is one folder name (never empty, '.', '..', or holding a '/')."""
        for part in parts:
            if not isinstance(part, str) or part.strip() in ("", ".", "..") or "/" in part or "\\" in part:
                raise StorageError(f"{part!r} is not a folder name below {self.uri}")
        sub = Storage.__new__(Storage)
        sub.fs, sub.root = self.fs, "/".join([self.root.rstrip("/"), *parts])
        sub.uri = "/".join([self.uri.rstrip("/"), *parts])
        return sub

    def _path(self, name: str) -> str:
        return f"{self.root.rstrip('/')}/{name}"

    def write_bytes(self, name: str, data: bytes) -> None:
        """Write ``name`` whole or not at all: a crash mid-write leaves the previous version (or nothing)."""
        path = self._path(name)
        self.fs.create_dir(path.rsplit("/", 1)[0], recursive=True)
        tmp = f"{path}.tmp-{os.getpid()}"  # one writer per name, but a restarted actor may overlap its old self
        try:
            if isinstance(self.fs, pafs.LocalFileSystem):
                with open(tmp, "wb") as f:
                    f.write(data)
                    f.flush()
                    os.fsync(f.fileno())  # the bytes on disk before the rename makes them the file
                os.replace(tmp, path)
            else:  # object stores publish an object whole; the move is a copy on the server side
                with self.fs.open_output_stream(tmp) as f:
                    f.write(data)
                self.fs.move(tmp, path)
        except BaseException:
            with contextlib.suppress(OSError):
                self.fs.delete_file(tmp)
            raise

    def uri_of(self, name: str) -> str:
        """Where ``name`` lives, for messages."""
        return f"{self.uri.rstrip('/')}/{name}"

    def read_bytes(self, name: str) -> bytes:
        try:
            with self.fs.open_input_stream(self._path(name)) as f:
                return f.read()
        except FileNotFoundError:
            raise StorageError(f"{self.uri_of(name)}: no such file") from None
        except OSError as err:
            raise StorageError(f"{self.uri_of(name)}: cannot be read ({err})") from err

    def check_writable(self) -> None:
        """Raise OSError unless a file can be written (and removed) in this directory; creates the directory."""
        probe = f".write-check-{os.getpid()}"
        self.write_bytes(probe, b"")
        self.fs.delete_file(self._path(probe))

    def names(self) -> list[str]:
        """The file names directly in this directory (none when it does not exist)."""
        infos = self.fs.get_file_info(pafs.FileSelector(self.root, allow_not_found=True))
        return sorted(i.base_name for i in infos if i.type == pafs.FileType.File)

    def exists(self, name: str) -> bool:
        return self.fs.get_file_info(self._path(name)).type != pafs.FileType.NotFound

    def save_torch(self, name: str, obj: Any) -> None:
        buf = io.BytesIO()
        torch.save(obj, buf)
        self.write_bytes(name, buf.getvalue())

    def load_torch(self, name: str) -> Any:
        """A checkpoint of tensors and plain data; ``CheckpointError`` naming the file when it is unreadable."""
        data = self.read_bytes(name)
        try:
            return torch.load(io.BytesIO(data), weights_only=True)
        except Exception as err:  # truncated zip, junk, or objects weights_only refuses: all mean "not usable"
            first = str(err).strip().splitlines()[0][:200] if str(err).strip() else type(err).__name__
            raise CheckpointError(
                f"{self.uri_of(name)}: not a readable torch checkpoint ({len(data):,} bytes; {first})"
            ) from err

    def save_json(self, name: str, obj: Any) -> None:
        self.write_bytes(name, json.dumps(obj, indent=1, sort_keys=True).encode())

    def load_json(self, name: str) -> Any:
        """Parsed JSON; ``StorageError`` naming the file (and the line) when it is not valid UTF-8 JSON."""
        data = self.read_bytes(name)
        try:
            return json.loads(data.decode("utf-8"))
        except UnicodeDecodeError as err:
            raise StorageError(f"{self.uri_of(name)}: not UTF-8 text (byte {err.start + 1})") from None
        except json.JSONDecodeError as err:
            where = f"line {err.lineno}, column {err.colno}"
            raise StorageError(
                f"{self.uri_of(name)}: corrupt JSON at {where} ({err.msg}; {len(data):,} bytes)"
            ) from None
