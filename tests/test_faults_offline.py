"""Faults that need no Ray cluster: a truncated checkpoint, unusable storage, a corrupt ``controller.json`` and two
runs racing on a fresh MLflow store. The CLI cases assert that the run fails before Ray starts and that no MLflow
run is left RUNNING."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from edpc_ray.individual import Individual
from edpc_ray.storage import Storage
from tests.conftest import smoke_config


def _checkpoint(config, n_agents: int, seed: int, episodes: int) -> dict:
    ind = Individual(config.env.with_agents(n_agents), config.learner, config.individual, seed)
    if episodes:
        ind.train(episodes)
    return {"n_agents": n_agents, "seed": seed, "state": ind.checkpoint()}


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def test_truncated_latest_falls_back_to_the_newest_intact_stage_checkpoint(tmp_path, capsys):
    from edpc_ray.actors import load_latest

    config = smoke_config(tmp_path)
    storage = Storage(str(tmp_path / "individual_0"))
    storage.save_torch("stage_0_start.pt", _checkpoint(config, 3, 1, 0))
    storage.save_torch("stage_0.pt", _checkpoint(config, 3, 1, 16))
    storage.save_torch("stage_1_start.pt", _checkpoint(config, 6, 2, 0))
    storage.save_torch("stage_1.pt", b"")  # a stage checkpoint can be damaged too: skipped
    _truncate(tmp_path / "individual_0" / "stage_1.pt")
    storage.save_torch("latest.pt", _checkpoint(config, 6, 2, 16))
    _truncate(tmp_path / "individual_0" / "latest.pt")
    ckpt = load_latest(storage)
    assert ckpt["n_agents"] == 6 and ckpt["state"]["counters"][0] == 0  # stage_1_start.pt, not stage_0.pt
    out = capsys.readouterr().out
    assert "latest.pt" in out and "stage_1_start.pt" in out and "warning" in out


def test_intact_latest_is_used_and_no_checkpoint_means_a_fresh_actor(tmp_path, capsys):
    from edpc_ray.actors import load_latest

    config = smoke_config(tmp_path)
    storage = Storage(str(tmp_path / "individual_0"))
    assert load_latest(storage) is None
    storage.save_torch("stage_0.pt", _checkpoint(config, 3, 1, 0))
    storage.save_torch("latest.pt", _checkpoint(config, 3, 1, 16))
    assert load_latest(storage)["state"]["counters"][0] == 16
    assert "warning" not in capsys.readouterr().out


def test_truncated_latest_without_any_intact_checkpoint_names_the_file(tmp_path):
    from edpc_ray.actors import load_latest

    config = smoke_config(tmp_path)
    storage = Storage(str(tmp_path / "individual_0"))
    storage.save_torch("latest.pt", _checkpoint(config, 3, 1, 0))
    _truncate(tmp_path / "individual_0" / "latest.pt")
    with pytest.raises(RuntimeError, match=r"latest\.pt"):
        load_latest(storage)


def test_a_checkpoint_write_that_fails_leaves_the_previous_file_whole_and_no_temporary(tmp_path, monkeypatch):
    storage = Storage(str(tmp_path))
    storage.save_torch("latest.pt", {"x": torch.ones(3)})

    def disk_error(fd: int) -> None:
        raise OSError("I/O error while flushing")

    monkeypatch.setattr(os, "fsync", disk_error)  # the data must reach the disk before the rename
    with pytest.raises(OSError, match="flushing"):
        storage.save_torch("latest.pt", {"x": torch.zeros(3)})
    monkeypatch.undo()
    assert torch.equal(storage.load_torch("latest.pt")["x"], torch.ones(3))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest.pt"]
