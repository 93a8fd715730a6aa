"""Distributed runs: a two-node ``ray.cluster_utils.Cluster`` and a two-trial Ray Tune sweep."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mlflow.tracking import MlflowClient

from tests.conftest import smoke_config

pytestmark = [pytest.mark.ray, pytest.mark.slow]


@pytest.fixture
def two_nodes():
    """A head and a worker node of 1 CPU each, on this machine."""
    import ray
    from ray.cluster_utils import Cluster

    if ray.is_initialized():
        ray.shutdown()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    ray.init(address=cluster.address)
    yield cluster
    ray.shutdown()
    cluster.shutdown()


def test_individuals_spread_over_both_nodes(two_nodes, tmp_path):
    import ray

    from edpc_ray.driver import run_training

    # 3 individuals x 0.5 CPU do not fit one 1-CPU node: Ray has to place them on both.
    summary = run_training(smoke_config(tmp_path, "individual.num_cpus=0.5"))
    assert len({n["NodeID"] for n in ray.nodes() if n["Alive"]}) == 2
    assert len(set(summary.nodes)) == 2
    assert summary.n_agents == 6


def test_sweep_trials_are_named_child_runs_sized_by_their_own_population(ray_local, tmp_path):
    from edpc_ray.evaluate import format_table
    from edpc_ray.sweep import parse_grid, run_sweep
    from edpc_ray.tracking import finished_runs

    config = smoke_config(tmp_path, "name=sweeptest")
    results = run_sweep(config, parse_grid(["algorithm=edpc,maddpg"]), seeds=1)
    assert [r["trial"] for r in results] == ["edpc-sigma3-seed0", "maddpg-sigma3-seed0"]
    assert [r["finished_stages"] for r in results] == [2, 1]
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri)
    sweep, parent = results[0]["sweep"], results[0]["parent_run_id"]
    assert client.get_run(parent).data.tags["sweep"] == sweep
    for result in results:
        run = client.get_run(result["run_id"])
        assert run.info.status == "FINISHED"
        assert run.data.tags["sweep"] == sweep and run.data.tags["mlflow.parentRunId"] == parent
        assert run.data.metrics["test/mean_reward"] == pytest.approx(result["test_reward"])
    assert sorted(r["algorithm"] for r in finished_runs(uri, "sweeptest", sweep=sweep)) == ["edpc", "maddpg"]
    assert "edpc" in format_table(finished_runs(uri, "sweeptest"))

    trials = sorted((tmp_path / "runs" / sweep).glob("*-seed0_*"))  # readable trial folders
    assert [t.name.split("_")[0] for t in trials] == ["edpc-sigma3-seed0", "maddpg-sigma3-seed0"]
    for trial in trials:
        params = json.loads((trial / "params.json").read_text())
        assert set(params) == {"algorithm", "seed"}  # only the overrides, not the base config
        reports = [json.loads(line) for line in (trial / "result.json").read_text().splitlines()]
        stages = 2 if params["algorithm"] == "edpc" else 1
        assert [r["finished_stages"] for r in reports] == list(range(1, stages + 1))  # one report per stage
        assert sorted(p.name for p in trial.glob("checkpoint_*")) == [f"checkpoint_{i:06d}" for i in range(stages)]


def _kill_after_first_stage(ray, runs: Path, stop: threading.Event) -> None:
    """Kill individual 0 of the first run whose stage 1 is committed (its trial then fails after stage 1)."""
    while not stop.is_set():
        for controller in runs.glob("sweeptest/*/controller.json"):
            try:
                finished = json.loads(controller.read_text())["finished_stages"]
            except ValueError:
                continue
            if finished == [0]:
                actor = ray.get_actor(f"{controller.parent.name}/individual_0")
                ray.kill(actor, no_restart=True)
                return
        time.sleep(0.1)


def test_failed_trials_are_listed_and_a_stopped_sweep_resumes(ray_local, tmp_path):
    from edpc_ray.sweep import parse_grid, run_sweep

    # Stage 2 long enough that the kill lands in it; the cuda trial fails at once (the cluster has no GPU).
    config = smoke_config(tmp_path, "name=sweeptest", "curriculum.stage_episodes=[64,160]")
    grid = parse_grid(["individual.device=cpu,cuda"])
    stop = threading.Event()
    killer = threading.Thread(target=_kill_after_first_stage, args=(ray_local, tmp_path / "runs", stop))
    killer.start()
    try:
        first = run_sweep(config, grid, seeds=1)
    finally:
        stop.set()
        killer.join()
    by_name = {r["trial"]: r for r in first}
    assert set(by_name) == {"edpc-sigma3-seed0-device=cpu", "edpc-sigma3-seed0-device=cuda"}
    assert "no GPU" in by_name["edpc-sigma3-seed0-device=cuda"]["error"]
    cpu = by_name["edpc-sigma3-seed0-device=cpu"]
    assert "error" in cpu and cpu["finished_stages"] == 1  # died in stage 2, checkpointed after stage 1
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri)
    assert client.get_run(cpu["run_id"]).info.status == "FAILED"
    assert client.get_run(cpu["parent_run_id"]).info.status == "FAILED"

    again = {r["trial"]: r for r in run_sweep(config, grid, seeds=1, resume=cpu["sweep"])}
    resumed = again["edpc-sigma3-seed0-device=cpu"]
    assert "error" not in resumed and resumed["run_id"] == cpu["run_id"]  # the same MLflow run, continued
    assert resumed["finished_stages"] == 2 and np.isfinite(resumed["test_reward"])
    assert "error" in again["edpc-sigma3-seed0-device=cuda"]
    assert client.get_run(cpu["run_id"]).info.status == "FINISHED"
    history = client.get_metric_history(cpu["run_id"], "train/N3/ind0/true_reward")
    assert max(m.step for m in history) == 64  # stage 1 was not trained again
