"""Bad input and broken files fail before any work starts, with an error that names the culprit (issue 8)."""

from __future__ import annotations

import io
import json
import re
from pathlib import Path

import pytest
import torch

from edpc_ray import driver, main
from edpc_ray.config import ConfigError, load_config
from edpc_ray.replay import Replay
from edpc_ray.storage import CheckpointError, Storage, StorageError
from tests.conftest import SMOKE


@pytest.fixture
def no_ray(monkeypatch):
    """Starting Ray is a test failure: these errors must come first."""

    def tripwire(*args, **kwargs):
        raise AssertionError("Ray was started before the bad input was refused")

    monkeypatch.setattr(driver, "init_ray", tripwire)


def test_replay_larger_than_memory_is_refused_with_bytes_needed_and_available() -> None:
    message = r"replay_capacity=10,000,000,000 .*needs [\d,]+ bytes .*but [\d,]+ bytes .*available"
    with pytest.raises(ConfigError, match=message):
        Replay(10**10, 3, 3, torch.Generator(), torch.device("cpu"))


def test_train_refuses_a_replay_larger_than_memory_before_ray(no_ray, tmp_path, capsys) -> None:
    code = main.cli(["train", "--set", "learner.replay_capacity=1e10", "--set", f"storage_path={tmp_path}"])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "learner.replay_capacity" in err and "bytes" in err and "available" in err


def _valid_pt() -> bytes:
    buf = io.BytesIO()
    torch.save({"n_agents": 3, "seed": 0, "state": {"w": torch.zeros(4)}}, buf)
    return buf.getvalue()


@pytest.mark.parametrize(
    "content", [b"", b"not a zip", _valid_pt()[:100], _valid_pt()[:-30]], ids=["empty", "junk", "head", "truncated"]
)
def test_a_corrupt_checkpoint_raises_a_checkpoint_error_naming_the_file(tmp_path, content) -> None:
    (tmp_path / "latest.pt").write_bytes(content)
    with pytest.raises(CheckpointError, match=rf"{tmp_path / 'latest.pt'}"):
        Storage(str(tmp_path)).load_torch("latest.pt")


def test_a_checkpoint_with_pickled_code_is_refused_naming_the_file(tmp_path) -> None:
    buf = io.BytesIO()
    torch.save({"fn": print}, buf)  # weights_only=True refuses arbitrary objects
    (tmp_path / "latest.pt").write_bytes(buf.getvalue())
    with pytest.raises(CheckpointError, match=rf"{tmp_path / 'latest.pt'}"):
        Storage(str(tmp_path)).load_torch("latest.pt")


@pytest.mark.parametrize("content", [b"", b'{"run_id": "x", ', b"\xff\xfe{}"], ids=["empty", "truncated", "binary"])
def test_corrupt_json_raises_a_storage_error_naming_the_file(tmp_path, content) -> None:
    (tmp_path / "controller.json").write_bytes(content)
    with pytest.raises(StorageError, match=rf"{tmp_path / 'controller.json'}"):
        Storage(str(tmp_path)).load_json("controller.json")


def test_a_missing_file_raises_a_storage_error_naming_it(tmp_path) -> None:
    with pytest.raises(StorageError, match=rf"{tmp_path / 'nothing.json'}"):
        Storage(str(tmp_path)).load_json("nothing.json")


def _run_folder(tmp_path: Path, run_id: str = "abc123") -> Path:
    folder = tmp_path / "runs" / "smoke" / run_id
    folder.mkdir(parents=True)
    config = load_config(SMOKE, [f"storage_path={tmp_path / 'runs'}"])
    (folder / "config.json").write_text(json.dumps(config.to_dict()))
    (folder / "controller.json").write_text(json.dumps({"run_id": run_id, "finished_stages": [0], "lineage": [None],
                                                        "validation": []}))  # fmt: skip
    return folder


def _train(tmp_path: Path, *args: str) -> list[str]:
    return ["train", *args, "--set", f"storage_path={tmp_path / 'runs'}", "--set", "name=smoke",
            "--set", f"tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}"]  # fmt: skip


@pytest.mark.parametrize(
    ("file", "content", "message"),
    [
        ("controller.json", "{oops", "controller.json"),
        ("controller.json", "[1, 2]", "controller.json"),
        ("controller.json", '{"finished_stages": []}', "controller.json.*run_id"),
        (
            "controller.json",
            '{"run_id": "abc123", "finished_stages": [1], "lineage": [], "validation": []}',
            "controller.json.*finished_stages",
        ),
        ("config.json", "", "config.json"),
        ("config.json", '{"learner": {"hidden": -1}}', "config.json.*learner.hidden"),
        ("config.json", '["smoke"]', "config.json"),
    ],
)
@pytest.mark.parametrize("with_config", [False, True], ids=["from-run", "with-config"])
def test_resume_from_a_corrupt_run_folder_names_the_file_before_ray(
    no_ray, tmp_path, capsys, file, content, message, with_config
) -> None:
    folder = _run_folder(tmp_path)
    (folder / file).write_text(content)
    if with_config and file == "config.json":
        pytest.skip("with --config the run's config.json is not read")
    config = ["--config", str(SMOKE)] if with_config else []
    code = main.cli(_train(tmp_path, *config, "--resume", "abc123"))
    err = capsys.readouterr().err
    assert code == 2, err
    assert str(folder) in err
    assert re.search(message, err), err
    assert not (tmp_path / "mlflow.db").exists()


@pytest.mark.parametrize("run_id", ["", "  ", "..", ".", "a/b", "../smoke"])
def test_resume_needs_a_run_id_that_stays_in_the_experiment_folder(no_ray, tmp_path, capsys, run_id) -> None:
    _run_folder(tmp_path)
    code = main.cli(_train(tmp_path, "--config", str(SMOKE), "--resume", run_id))
    err = capsys.readouterr().err
    assert code == 2, err
    assert "--resume" in err


@pytest.mark.parametrize("name", ["..", "."])
def test_a_name_that_escapes_storage_path_is_refused(name) -> None:
    with pytest.raises(ConfigError, match=r"name must"):
        load_config(None, [f"name={name}"])


@pytest.mark.parametrize("part", ["..", ".", "", "a/b"])
def test_storage_child_stays_below_its_root(tmp_path, part) -> None:
    with pytest.raises(StorageError, match="folder name"):
        Storage(str(tmp_path)).child(part)


@pytest.mark.parametrize("uri", ["sqlite:///{tmp}/mlflw.db", "{tmp}/typo"], ids=["sqlite", "folder"])
def test_report_refuses_a_store_that_does_not_exist(tmp_path, capsys, monkeypatch, uri) -> None:
    monkeypatch.chdir(tmp_path)
    code = main.cli(["report", "--set", f"tracking_uri={uri.format(tmp=tmp_path)}", "--plot", str(tmp_path / "p.png")])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "does not exist" in err and "tracking_uri" in err
    assert list(tmp_path.iterdir()) == []  # no empty database was created


@pytest.fixture
def fake_tune(monkeypatch):
    """run_sweep up to the Tuner, without Ray: the Tuner runs no trial (what reaches it is ``sweep_points``')."""
    import ray

    from edpc_ray import sweep

    class Tuner:
        def __init__(self, *args, **kwargs):
            pass

        def fit(self):
            return []

    monkeypatch.setattr(ray, "cluster_resources", lambda: {"CPU": 2.0})
    monkeypatch.setattr(sweep.tune, "Tuner", Tuner)


def _sweep_configs(tmp_path: Path, grid: list[str], sets: list[str], config_path: Path | None = None):
    """The trials' configs as run_sweep builds them (``sweep_points``: the same function, no Ray)."""
    from edpc_ray.sweep import parse_grid, sweep_points

    sets = [*sets, f"storage_path={tmp_path / 'runs'}"]
    config = load_config(config_path, sets, check_preset=False)  # a sweep's base over algorithm (main.cmd_sweep)
    return [c for _, _, c in sweep_points(config, parse_grid(grid), 1, sets, config_path)]


def test_sweep_over_algorithms_keeps_preset_fields_set_with_set(tmp_path) -> None:
    configs = _sweep_configs(tmp_path, ["algorithm=maddpg,r_maddpg"], ["evolution.mutation=false"])
    assert [c.algorithm for c in configs] == ["maddpg", "r_maddpg"]
    assert [c.learner.variant for c in configs] == ["maddpg", "r_maddpg"]  # each algorithm's own preset applies
    assert [c.evolution.mutation for c in configs] == [False, False]  # and the explicit setting survives


def test_sweep_keeps_preset_fields_the_config_file_sets(tmp_path) -> None:
    path = tmp_path / "sweep.yaml"
    path.write_text("evolution:\n  mutation: false\n")
    configs = _sweep_configs(tmp_path, ["algorithm=maddpg,r_maddpg"], [], path)
    assert [c.evolution.mutation for c in configs] == [False, False]


def test_sweep_explicit_setting_wins_over_each_swept_preset_and_is_reported(tmp_path, fake_tune, capsys) -> None:
    from edpc_ray.sweep import parse_grid, run_sweep

    configs = _sweep_configs(tmp_path, ["algorithm=edpc,epc"], ["evolution.mutation=false"])
    assert [(c.learner.variant, c.evolution.mutation) for c in configs] == [("ra_maddpg", False), ("a_maddpg", False)]
    sets = ["evolution.mutation=false", f"storage_path={tmp_path / 'runs'}", f"tracking_uri=sqlite:///{tmp_path}/m.db"]
    run_sweep(load_config(None, sets, check_preset=False), parse_grid(["algorithm=edpc,epc"]), seeds=1, overrides=sets)
    out = capsys.readouterr().out
    assert "evolution.mutation=False (set explicitly) overrides algorithm=edpc's preset evolution.mutation=True" in out
    assert "algorithm=epc's preset" not in out  # epc's preset agrees


def test_sweep_accepts_settings_that_agree_and_grid_axes_over_preset_fields(tmp_path) -> None:
    configs = _sweep_configs(tmp_path, ["algorithm=epc,ra_epc"], ["evolution.mutation=false"])
    assert [(c.learner.variant, c.evolution.mutation) for c in configs] == [("a_maddpg", False), ("ra_maddpg", False)]
    configs = _sweep_configs(tmp_path, ["algorithm=edpc,epc", "evolution.mutation=false,true"], [])
    got = [(c.algorithm, c.evolution.mutation) for c in configs]
    assert got == [("edpc", False), ("edpc", True), ("epc", False), ("epc", True)]  # an axis is each point's own


def test_sweep_refuses_bad_points_before_ray(no_ray, tmp_path, capsys) -> None:
    sets = ["--set", "algorithm=maddpg", "--set", "learner.variant=maddpg", "--set", f"storage_path={tmp_path}"]
    code = main.cli(["sweep", "--config", str(SMOKE), "--grid", "algorithm=maddpg,edpc", *sets])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "sweep point algorithm=edpc-seed=0" in err and "MLP networks" in err


def test_train_refuses_a_preset_contradiction_that_a_sweep_over_algorithm_accepts(no_ray, tmp_path, capsys) -> None:
    sets = ["--set", "evolution.mutation=false", "--set", "learner.variant=maddpg", "--set", f"storage_path={tmp_path}"]
    assert main.cli(["train", "--config", str(SMOKE), *sets]) == 2
    err = capsys.readouterr().err
    assert "learner.variant=maddpg contradicts algorithm=edpc" in err and "evolution.mutation=false contradicts" in err
    grid = ["--grid", "algorithm=maddpg,edpc", "--set", "algorithm=maddpg"]
    assert main.cli(["sweep", "--config", str(SMOKE), *grid, *sets]) == 2
    err = capsys.readouterr().err  # the base loads; the point the explicit MLP variant makes invalid fails
    assert "sweep point algorithm=edpc-seed=0" in err and "MLP networks" in err and "contradicts" not in err
    assert main.cli(["sweep", "--config", str(SMOKE), "--grid", "seed=0,1", *sets]) == 2
    assert "learner.variant=maddpg contradicts algorithm=edpc" in capsys.readouterr().err  # no algorithm axis


def test_sweep_gives_an_explicit_population_size_to_the_k1_baselines(tmp_path) -> None:
    configs = _sweep_configs(tmp_path, ["algorithm=edpc,maddpg"], [])
    assert [c.evolution.population_size for c in configs] == [3, 1]  # the presets: K = 1 for the baselines
    configs = _sweep_configs(tmp_path, ["algorithm=edpc,maddpg"], ["evolution.population_size=2"])
    assert [c.evolution.population_size for c in configs] == [2, 2]  # unless the user asks for more
