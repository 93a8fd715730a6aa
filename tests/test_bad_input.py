"""Bad input and broken files fail before any work starts, with an error that names the culprit (issue 8)."""

from __future__ import annotations

import pytest
import torch

from edpc_ray import main
from edpc_ray.config import ConfigError
from edpc_ray.replay import Replay


@pytest.fixture
def no_ray(monkeypatch):
    """Starting Ray is a test failure: these errors must come first."""

    def tripwire(*args, **kwargs):
        raise AssertionError("Ray was started before the bad input was refused")

    monkeypatch.setattr(main, "_init_ray", tripwire)


def test_replay_larger_than_memory_is_refused_with_bytes_needed_and_available() -> None:
    message = r"replay_capacity=10,000,000,000 .*needs [\d,]+ bytes .*but [\d,]+ bytes .*available"
    with pytest.raises(ConfigError, match=message):
        Replay(10**10, 3, 3, torch.Generator(), torch.device("cpu"))


def test_train_refuses_a_replay_larger_than_memory_before_ray(no_ray, tmp_path, capsys) -> None:
    code = main.cli(["train", "--set", "learner.replay_capacity=1e10", "--set", f"storage_path={tmp_path}"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "learner.replay_capacity" in err and "bytes" in err and "available" in err
