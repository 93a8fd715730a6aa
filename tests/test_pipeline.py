"""EDPC and EPC end to end on a local 2-CPU Ray cluster, with the MLflow store read back."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from mlflow.tracking import MlflowClient
from safetensors.numpy import load_file

from edpc_ray.controller import RECORD, Controller, RunSummary
from edpc_ray.learner import resolve_dtype
from edpc_ray.population import LocalPopulation
from edpc_ray.storage import Storage
from tests.conftest import smoke_config

pytestmark = [pytest.mark.ray, pytest.mark.slow]


def _run(tmp, *overrides):
    from edpc_ray.driver import run_training

    config = smoke_config(tmp, *overrides)
    return config, run_training(config)


def _agents(storage: Storage, k: int, name: str) -> list[dict[str, torch.Tensor]]:
    return storage.child(f"individual_{k}").load_torch(name)["state"]["agents"]


def _check_lineage_is_bit_identical(summary: RunSummary) -> None:
    storage = Storage(summary.run_dir)
    record = summary.lineage[1]
    assert len(record["children"]) == 3
    for k, child in enumerate(record["children"]):
        start = _agents(storage, k, "stage_1_start.pt")
        assert len(start) == 6 == 2 * 3
        for pos, origin in enumerate(child["lineage"]):
            parent = _agents(storage, origin["parent"], "stage_0.pt")[origin["agent"]]
            assert parent.keys() == start[pos].keys()
            for key in parent:  # the shipped agent is the parent's agent, bit for bit
                assert torch.equal(parent[key], start[pos][key]), (k, pos, key)


@pytest.mark.parametrize("algorithm", ["edpc", "epc"])
def test_two_stage_run_ships_agents_bit_identical_and_logs_to_mlflow(ray_local, tmp_path, algorithm):
    _, summary = _run(tmp_path, f"algorithm={algorithm}")
    assert summary.n_agents == 6
    assert len(summary.test_rewards) == 3 and np.isfinite(summary.test_rewards).all()
    _check_lineage_is_bit_identical(summary)
    if algorithm == "epc":  # top-2 parents: children are pairings of the two best individuals
        fits = summary.lineage[1]["fitnesses"]
        top = set(np.argsort(fits)[::-1][:2].tolist())
        assert all(set(c["parents"]) <= top for c in summary.lineage[1]["children"])
        assert all(not any(slot) for c in summary.lineage[1]["children"] for slot in c["replacements"])

    client = MlflowClient(summary.tracking_uri)
    run = client.get_run(summary.run_id)
    assert run.info.status == "FINISHED"
    assert run.data.tags["algorithm"] == algorithm
    assert run.data.tags["noise_rate"] == "3.0"
    dtype = resolve_dtype("auto", torch.device("cpu"))  # what auto ran in here
    assert run.data.tags["learner_dtype"] == dtype
    curves = Storage(summary.run_dir).load_json(RECORD)["curves"]  # and the run's record says so per stage
    assert [c["dtypes"] for c in curves] == [[dtype] * 3] * 2
    assert run.data.params["learner.variant"] == ("ra_maddpg" if algorithm == "edpc" else "a_maddpg")
    assert run.data.metrics["test/mean_reward"] == pytest.approx(summary.best_test_reward)
    history = client.get_metric_history(run.info.run_id, "train/N3/ind0/true_reward")
    assert [m.step for m in history] == [16, 32, 48, 64]  # one point per round of 16 games
    assert "evolution/N6/mutations" in run.data.metrics
    assert "validate/N3/ind2/agent2" in run.data.metrics
    for n, k in ((3, 0), (3, 2), (6, 0), (6, 2)):  # idle agents at both stages' ends, one point each
        idle = client.get_metric_history(run.info.run_id, f"validate/N{n}/ind{k}/idle_agents")
        assert [m.step for m in idle] == [0] and idle[0].value in range(n + 1)
    folders = ("", "model", "evolution", "plots")
    paths = {a.path for folder in folders for a in client.list_artifacts(run.info.run_id, folder)}
    assert {"config.json", "summary.json", "model/best_agents.safetensors", "evolution/lineage_N6.json",
            "plots/learning_curve_N3.png", "plots/learning_curve_N6.png"} <= paths  # fmt: skip
    local = client.download_artifacts(run.info.run_id, "model/best_agents.safetensors", str(tmp_path))
    weights = load_file(local)
    best = _agents(Storage(summary.run_dir), summary.best_individual, "stage_1.pt")
    assert np.array_equal(weights["agent5/policy/head.weight"], best[5]["policy/head.weight"].numpy())


def test_parallel_ray_actors_decide_as_in_process_individuals(ray_local, tmp_path):
    """Completion order never matters: the Ray run makes the decisions of the same run in this process (the
    same-seed and different-seed properties themselves are unit tests: test_controller)."""
    config, on_ray = _run(tmp_path / "ray", "seed=11")
    storage = Storage(str(tmp_path / "local"))
    local = Controller(config, LocalPopulation(config, storage.uri), storage).run()
    assert on_ray.lineage == local.lineage
    assert on_ray.validation == local.validation
    assert on_ray.selection_fitness == local.selection_fitness
    assert on_ray.test_rewards == local.test_rewards


def test_reported_test_reward_is_not_the_choosing_reward_and_has_references(ray_local, tmp_path):
    _, summary = _run(tmp_path, "curriculum.stage_agents=[3]", "curriculum.stage_episodes=[32]")
    assert summary.best_of == 3 and summary.n_agents == 3 and summary.excluded == []
    fits = summary.selection_fitness
    assert summary.best_individual == int(np.argmax(fits))  # chosen on the validation episodes ...
    assert fits != summary.test_rewards  # ... and tested on other games
    ref = summary.reference
    assert ref["random"] < -5 and ref["scripted"] > 50  # N = 3, measured in this run on the test games
    expected = (summary.best_test_reward - ref["random"]) / (ref["scripted"] - ref["random"])
    assert summary.fraction_of_scripted == pytest.approx(expected)
    assert 0 < summary.test_stderr < 5
    run = MlflowClient(summary.tracking_uri).get_run(summary.run_id)
    assert run.data.tags["best_of"] == "3"
    assert run.data.metrics["test/scripted_reward"] == pytest.approx(ref["scripted"])
    assert run.data.metrics["test/fraction_of_scripted"] == pytest.approx(expected)


def test_diverged_individuals_are_never_chosen_and_fail_the_run(ray_local, tmp_path):
    from edpc_ray.driver import run_training
    from edpc_ray.evolution import NonFiniteError

    lrs = [f"learner.lr_{net}=1e30" for net in ("actor", "critic", "nature")]  # every weight becomes NaN
    config = smoke_config(tmp_path, "curriculum.stage_agents=[3]", "curriculum.stage_episodes=[64]", *lrs)
    with pytest.raises(NonFiniteError, match="non-finite"):
        run_training(config)
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    (run,) = client.search_runs([client.get_experiment_by_name(config.name).experiment_id])
    assert run.info.status == "FAILED"
    assert "test/mean_reward" not in run.data.metrics
