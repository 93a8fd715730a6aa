"""Faults that need no Ray cluster: a truncated checkpoint, unusable storage, a corrupt ``controller.json`` and two
runs racing on a fresh MLflow store. The CLI cases assert that the run fails before Ray starts and that no MLflow
run is left RUNNING."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from mlflow.tracking import MlflowClient

from edpc_ray.individual import Individual
from edpc_ray.storage import Storage
from tests.conftest import ROOT, SMOKE, smoke_config


def _checkpoint(config, n_agents: int, seed: int, episodes: int) -> dict:
    ind = Individual(config.env.with_agents(n_agents), config.learner, config.individual, seed)
    if episodes:
        ind.train(episodes)
    return {"n_agents": n_agents, "seed": seed, "state": ind.checkpoint()}


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def test_truncated_latest_falls_back_to_the_newest_intact_stage_checkpoint(tmp_path, capsys):
    from edpc_ray.population import load_latest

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
    from edpc_ray.population import load_latest

    config = smoke_config(tmp_path)
    storage = Storage(str(tmp_path / "individual_0"))
    assert load_latest(storage) is None
    storage.save_torch("stage_0.pt", _checkpoint(config, 3, 1, 0))
    storage.save_torch("latest.pt", _checkpoint(config, 3, 1, 16))
    assert load_latest(storage)["state"]["counters"][0] == 16
    assert "warning" not in capsys.readouterr().out


def test_truncated_latest_without_any_intact_checkpoint_names_the_file(tmp_path):
    from edpc_ray.population import load_latest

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


def _cli(tmp_path: Path, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    return subprocess.run(
        [sys.executable, "-m", "edpc_ray.main", "train", *args], cwd=tmp_path, env=env, capture_output=True,
        text=True, timeout=180,
    )  # fmt: skip


def _statuses(db: Path, experiment: str) -> list[str]:
    client = MlflowClient(f"sqlite:///{db}")
    exp = client.get_experiment_by_name(experiment)
    return [r.info.status for r in client.search_runs([exp.experiment_id])] if exp else []


@pytest.mark.slow
def test_unwritable_storage_fails_before_ray_and_leaves_no_running_run(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("storage_path below a regular file cannot be created, not even by root")
    db = tmp_path / "mlflow.db"
    proc = _cli(tmp_path, "--config", str(SMOKE), "--set", f"tracking_uri=sqlite:///{db}",
                "--set", f"storage_path={blocker / 'runs'}")  # fmt: skip
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "not writable" in proc.stderr and str(blocker / "runs") in proc.stderr
    assert "Started a local Ray" not in proc.stdout + proc.stderr
    assert "RUNNING" not in _statuses(db, "smoke")


@pytest.mark.slow
def test_resume_with_a_corrupt_controller_record_fails_before_ray_and_marks_the_run_failed(tmp_path):
    from edpc_ray.tracking import start_run

    db = tmp_path / "mlflow.db"
    config = smoke_config(tmp_path, "name=corrupt")
    run_id = start_run(config, f"sqlite:///{db}", "corrupt")  # a run whose driver was killed: still RUNNING
    run_dir = Storage(config.storage_path).child("corrupt", run_id)
    run_dir.save_json("config.json", config.to_dict())
    run_dir.write_bytes("controller.json", b'{"finished_stages": [0], "run_')
    proc = _cli(tmp_path, "--resume", run_id, "--set", f"storage_path={tmp_path / 'runs'}", "--set", "name=corrupt")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "controller.json" in proc.stderr
    assert "Started a local Ray" not in proc.stdout + proc.stderr
    assert MlflowClient(f"sqlite:///{db}").get_run(run_id).info.status == "FAILED"


@pytest.mark.slow
def test_two_runs_started_at_once_on_a_fresh_sqlite_store(tmp_path):
    """Both processes import everything first, then create their run at the same instant (a file as the gun)."""
    script = (
        "import sys, time, pathlib\n"
        "from edpc_ray.config import load_config\n"
        "from edpc_ray.tracking import start_run\n"
        "tmp, me = pathlib.Path(sys.argv[1]), sys.argv[2]\n"
        f"config = load_config({str(SMOKE)!r}, [])\n"
        "(tmp / f'ready{me}').touch()\n"
        "while not (tmp / 'go').exists(): time.sleep(0.005)\n"
        "print('run', start_run(config, f'sqlite:///{tmp / \"mlflow.db\"}', f'race{me}'))\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    command = [sys.executable, "-c", script, str(tmp_path)]
    procs = [
        subprocess.Popen([*command, str(i)], env=env, text=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        for i in range(2)
    ]
    try:
        deadline = time.monotonic() + 120
        while not all((tmp_path / f"ready{i}").exists() for i in range(2)) and time.monotonic() < deadline:
            time.sleep(0.01)
        (tmp_path / "go").touch()
        outs = [p.communicate(timeout=120)[0] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert [p.returncode for p in procs] == [0, 0], "\n".join(o[-3000:] for o in outs)
    assert _statuses(tmp_path / "mlflow.db", "smoke") == ["RUNNING", "RUNNING"]
