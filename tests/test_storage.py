"""Storage: round trips, atomic writes on a local disk and on an object store (pyarrow's mock filesystem),
listing, and the errors it raises. Corrupt files and folder names are in test_bad_input.py, a failed fsync in
test_faults_offline.py."""

from __future__ import annotations

import os
from pathlib import Path

import pyarrow.fs as pafs
import pytest
import torch

from edpc_ray.storage import CheckpointError, Storage, StorageError


@pytest.fixture(params=["local", "object_store"])
def storage(request: pytest.FixtureRequest, tmp_path: Path) -> Storage:
    """A local folder, or a folder of an in-memory object store (writes go through an output stream + move)."""
    return Storage(str(tmp_path / "store")) if request.param == "local" else Storage("mock:///bucket/store")


def test_round_trips(storage: Storage) -> None:
    storage.write_bytes("a.bin", b"\x00\x01")
    storage.save_json("c.json", {"b": [1, 2], "a": None})
    storage.save_torch("d.pt", {"w": torch.arange(3.0), "n": 3})
    assert storage.read_bytes("a.bin") == b"\x00\x01"
    assert storage.load_json("c.json") == {"a": None, "b": [1, 2]}
    ckpt = storage.load_torch("d.pt")
    assert ckpt["n"] == 3 and torch.equal(ckpt["w"], torch.arange(3.0))


def test_a_rewrite_replaces_the_file_whole_and_leaves_no_temporary(storage: Storage) -> None:
    storage.write_bytes("latest.pt", b"old" * 1000)
    storage.write_bytes("latest.pt", b"new")
    assert storage.read_bytes("latest.pt") == b"new"
    assert storage.names() == ["latest.pt"]


def test_names_lists_files_only_sorted_and_nothing_for_a_missing_folder(storage: Storage) -> None:
    assert storage.names() == [] and not storage.exists("x")
    for name in ("b.json", "a.json"):
        storage.save_json(name, {})
    storage.child("individual_0").save_json("inner.json", {})  # a folder is not a file of this folder
    assert storage.names() == ["a.json", "b.json"]
    assert storage.exists("a.json") and storage.exists("individual_0")
    assert storage.child("individual_0").names() == ["inner.json"]


def test_child_paths_and_uris(tmp_path: Path) -> None:
    local = Storage(str(tmp_path / "runs"))
    assert local.uri == str((tmp_path / "runs").resolve())
    assert local.child("exp", "run1").uri == f"{local.uri}/exp/run1"
    assert local.child("exp").uri_of("controller.json") == f"{local.uri}/exp/controller.json"
    remote = Storage("mock:///bucket/runs/")
    assert remote.child("exp", "run1").uri == "mock:///bucket/runs/exp/run1"
    assert remote.child("exp").uri_of("latest.pt") == "mock:///bucket/runs/exp/latest.pt"
    local.child("exp", "run1").write_bytes("f", b"1")
    assert (tmp_path / "runs" / "exp" / "run1" / "f").read_bytes() == b"1"


def test_a_user_path_is_expanded_and_resolved(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    assert Storage("~/runs").uri == str(tmp_path.resolve() / "runs")
    assert Storage("rel/../runs").uri == str(tmp_path.resolve() / "runs")


def test_check_writable_creates_the_folder_and_leaves_nothing(tmp_path: Path) -> None:
    storage = Storage(str(tmp_path / "new" / "folder"))
    storage.check_writable()
    assert (tmp_path / "new" / "folder").is_dir() and storage.names() == []


def test_check_writable_fails_with_an_os_error_where_no_folder_can_be(tmp_path: Path) -> None:
    (tmp_path / "file").write_bytes(b"")
    with pytest.raises(OSError):
        Storage(str(tmp_path / "file" / "below")).check_writable()


def test_reading_a_folder_is_a_storage_error_naming_it(tmp_path: Path) -> None:
    storage = Storage(str(tmp_path))
    (tmp_path / "latest.pt").mkdir()
    with pytest.raises(StorageError, match=rf"{tmp_path / 'latest.pt'}: cannot be read"):
        storage.read_bytes("latest.pt")
    with pytest.raises(StorageError, match="no such file") as missing:
        storage.load_torch("nothing.pt")
    assert not isinstance(missing.value, CheckpointError)  # missing is not corrupt: a caller may fall back
    assert issubclass(CheckpointError, StorageError)


class _FailingMove:
    """An object store whose server-side move fails (the rest is pyarrow's mock filesystem)."""

    def __init__(self, fs: pafs.FileSystem) -> None:
        self._fs = fs

    def __getattr__(self, name: str) -> object:
        return getattr(self._fs, name)

    def move(self, src: str, dst: str) -> None:
        raise OSError("connection reset during copy")


def test_an_object_store_write_that_fails_keeps_the_old_object_and_removes_the_temporary() -> None:
    storage = Storage("mock:///bucket/store")
    storage.write_bytes("latest.pt", b"old")
    storage.fs = _FailingMove(storage.fs)
    with pytest.raises(OSError, match="connection reset"):
        storage.write_bytes("latest.pt", b"new")
    assert storage.read_bytes("latest.pt") == b"old"
    assert storage.names() == ["latest.pt"]


def test_the_temporary_file_is_per_process(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A restarted actor may overlap its old self: the temporaries of two processes never collide."""
    storage = Storage(str(tmp_path))
    seen: list[str] = []
    real_replace = os.replace

    def record(src: str, dst: str) -> None:
        seen.append(os.path.basename(src))
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", record)
    storage.write_bytes("latest.pt", b"x")
    assert seen == [f"latest.pt.tmp-{os.getpid()}"]
