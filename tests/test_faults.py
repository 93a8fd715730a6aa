"""Faults: an individual actor killed mid-stage is restored; a stopped driver resumes between stages."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mlflow.tracking import MlflowClient

from edpc_ray.storage import Storage
from tests.conftest import SMOKE, smoke_config

pytestmark = [pytest.mark.ray, pytest.mark.slow]


def _wait_for(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def test_killed_individual_is_restored_and_the_run_completes(ray_local, tmp_path):
    import ray

    from edpc_ray.driver import run_training

    config = smoke_config(tmp_path, "curriculum.stage_episodes=[320, 64]", "name=killtest")
    result: dict = {}
    thread = threading.Thread(target=lambda: result.update(summary=run_training(config)), daemon=True)
    thread.start()
    runs = Storage(str(tmp_path / "runs")).child("killtest")

    def first_chunk_done() -> bool:
        dirs = list(Path(runs.root).glob("*/individual_1/latest.pt"))
        if not dirs:
            return False
        state = Storage(str(dirs[0].parent)).load_torch("latest.pt")["state"]
        return state["counters"][0] > 0  # episodes done in stage 1

    _wait_for(first_chunk_done, 120, "the first training chunk")
    run_dir = next(Path(runs.root).iterdir())
    assert not (run_dir / "controller.json").exists()  # still inside stage 1
    actor = ray.get_actor(f"{run_dir.name}/individual_1")
    _, pid_before = ray.get(actor.node.remote())
    ray.kill(actor, no_restart=False)
    thread.join(timeout=300)
    assert not thread.is_alive()
    summary = result["summary"]
    assert Storage(str(run_dir)).load_json("controller.json")["finished_stages"] == [0, 1]
    assert summary.n_agents == 6 and len(summary.test_rewards) == 3
    assert pid_before not in summary.pids  # individual 1 finished the run in a new process


def _cli(args: list[str], cwd: Path) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    return subprocess.Popen(
        [sys.executable, "-m", "edpc_ray.main", *args], cwd=cwd, env=env, text=True,
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True,
    )  # fmt: skip


def _mlflow(tmp_path: Path) -> MlflowClient:
    return MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")


def _steps(client: MlflowClient, run_id: str, key: str) -> list[int]:
    return [m.step for m in client.get_metric_history(run_id, key)]


# Stage 2 is long enough that the Ctrl-C, sent after 32 of its episodes, lands well before it can finish
STAGE2 = 160


def test_resume_after_stopping_the_driver_mid_stage(tmp_path):
    """Ctrl-C in stage 2 marks the run KILLED; --resume re-trains stage 2 from the stage-1 checkpoint and the run's
    metric steps continue (stage 2 starts at stage 1's 64 episodes), with each (key, step) logged once."""
    sets = ["--set", f"tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}", "--set", f"storage_path={tmp_path / 'runs'}",
            "--set", "name=resumetest", "--set", f"curriculum.stage_episodes=[64, {STAGE2}]"]  # fmt: skip
    first = _cli(["train", "--config", str(SMOKE), *sets], tmp_path)
    out: list[str] = []
    reader = threading.Thread(target=lambda: out.extend(first.stdout), daemon=True)
    reader.start()
    _wait_for(lambda: any(f"stage 2/2 N=6 ind 2: 32/{STAGE2}" in line for line in out), 240, "the start of stage 2")
    first.send_signal(signal.SIGINT)  # Ctrl-C: the driver stops, its local Ray shuts down
    assert first.wait(timeout=60) != 0
    reader.join(timeout=10)
    run_id = re.search(r"\[edpc\] run (\w+):", "".join(out)).group(1)
    controller = Storage(str(tmp_path / "runs" / "resumetest" / run_id)).load_json("controller.json")
    assert controller["finished_stages"] == [0]
    client = _mlflow(tmp_path)
    assert client.get_run(run_id).info.status == "KILLED"
    assert _steps(client, run_id, "train/N6/ind0/true_reward")[:2] == [16, 32]  # the partial stage was logged

    second = _cli(["train", "--resume", run_id, *sets], tmp_path)
    text, _ = second.communicate(timeout=300)
    assert second.returncode == 0, text
    assert "resuming after stage 1/2" in text
    assert "stage 1/2 N=3" not in text  # stage 1 was not trained again
    assert "stage 2/2 finished" in text and "chosen agent set" in text
    record = Storage(str(tmp_path / "runs" / "resumetest" / run_id)).load_json("controller.json")
    assert record["finished_stages"] == [0, 1]
    assert client.get_run(run_id).info.status == "FINISHED"
    stage2 = list(range(STAGE2 // 10, STAGE2 + 1, STAGE2 // 10))  # progress chunks of a tenth of the stage
    both = [16, 32, 48, 64] + [64 + e for e in stage2]
    assert _steps(client, run_id, "train/true_reward") == both
    assert _steps(client, run_id, "train/n_agents") == both
    for k in range(3):
        assert _steps(client, run_id, f"train/N6/ind{k}/true_reward") == list(range(16, STAGE2 + 1, 16))
        assert _steps(client, run_id, f"train/N6/ind{k}/critic_loss") == stage2
        assert _steps(client, run_id, f"validate/N3/ind{k}/fitness") == [0]
    assert _steps(client, run_id, "validate/mean_fitness") == [1]


def test_sigterm_marks_the_run_killed(tmp_path):
    sets = ["--set", f"tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}", "--set", f"storage_path={tmp_path / 'runs'}",
            "--set", "name=termtest", "--set", "curriculum.stage_episodes=[640, 64]"]  # fmt: skip
    proc = _cli(["train", "--config", str(SMOKE), *sets], tmp_path)
    out: list[str] = []
    reader = threading.Thread(target=lambda: out.extend(proc.stdout), daemon=True)
    reader.start()
    _wait_for(lambda: any("stage 1/2 N=3 ind 2:" in line for line in out), 240, "training to start")
    proc.send_signal(signal.SIGTERM)  # `kill`, `ray job stop`, a Kubernetes pod deletion
    assert proc.wait(timeout=60) != 0
    reader.join(timeout=10)
    run_id = re.search(r"\[edpc\] run (\w+):", "".join(out)).group(1)
    assert _mlflow(tmp_path).get_run(run_id).info.status == "KILLED", "".join(out)[-3000:]
    assert "\x1b[" not in "".join(out)  # progress piped to a file: no ANSI colour codes


def test_a_failure_after_the_mlflow_run_is_created_marks_it_failed(ray_local, tmp_path, monkeypatch):
    from edpc_ray.driver import run_training

    config = smoke_config(tmp_path, "name=failtest")

    def disk_full(self, name, obj):
        raise OSError(f"no space left writing {name}")

    monkeypatch.setattr(Storage, "save_json", disk_full)
    with pytest.raises(OSError, match="no space left"):
        run_training(config)
    client = _mlflow(tmp_path)
    runs = client.search_runs([client.get_experiment_by_name("failtest").experiment_id])
    assert [r.info.status for r in runs] == ["FAILED"]


def test_actor_with_a_truncated_latest_checkpoint_comes_back_from_its_stage_checkpoint(ray_local, tmp_path):
    import ray

    from edpc_ray.actors import IndividualActor

    config = smoke_config(tmp_path).to_dict()
    run = str(tmp_path / "run")
    actor = IndividualActor.remote(config, run, 0)
    ray.get(actor.start_stage.remote(0, 3, 5))
    ray.get(actor.train_until.remote(16))
    ray.get(actor.checkpoint.remote("stage_0.pt"))
    at_stage_end = ray.get(actor.agent_weights.remote(0))
    ray.get(actor.train_until.remote(32))
    ray.kill(actor)
    latest = tmp_path / "run" / "individual_0" / "latest.pt"
    latest.write_bytes(latest.read_bytes()[:1000])  # a crash mid-write of a non-atomic writer
    again = IndividualActor.remote(config, run, 0)
    try:
        fallback = ray.get(again.agent_weights.remote(0))
        assert all(np.array_equal(fallback[k], at_stage_end[k]) for k in at_stage_end)
        assert ray.get(again.train_until.remote(32)).episodes == 16  # it trains again what the fallback lost
        assert ray.get(again.restore.remote("stage_0.pt")) == 3  # what --resume asks of it
    finally:
        ray.kill(again)


def test_bad_config_fails_with_the_dotted_path_before_anything_starts(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "edpc_ray.main", "train", "--config", str(SMOKE), "--set", "evolution.mutation_prob=2"],
        cwd=tmp_path, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "evolution.mutation_prob must be in [0, 1]" in proc.stderr
    assert not (tmp_path / "mlflow.db").exists() and "Started a local Ray" not in proc.stderr
