"""The smoke run against an ``mlflow server`` (tracking + proxied artifacts), read back over its REST API.

``MLFLOW_TRACKING_URI=http://...`` is how a cluster run finds its server. The experiment is created by the
driver without an artifact location (only sqlite stores get a local one), so the server's proxied
``mlflow-artifacts:`` root holds the artifacts, and the controller actor uploads them through the server.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
import requests

from tests.conftest import SMOKE

pytestmark = [pytest.mark.ray, pytest.mark.slow]

BIN = Path(sys.executable).parent
API = "/api/2.0/mlflow"


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def mlflow_server(tmp_path):
    """``mlflow server --workers 1`` on loopback in its own process group; yields its URL."""
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    env["MLFLOW_SERVER_ENABLE_JOB_EXECUTION"] = "false"  # no job runner: ready in seconds
    log = (tmp_path / "mlflow-server.log").open("w")
    proc = subprocess.Popen(
        [str(BIN / "mlflow"), "server", "--workers", "1", "--host", "127.0.0.1", "--port", str(port),
         "--backend-store-uri", f"sqlite:///{tmp_path / 'server.db'}",
         "--artifacts-destination", str(tmp_path / "artifacts")],
        cwd=tmp_path, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while True:
            assert proc.poll() is None, (tmp_path / "mlflow-server.log").read_text()
            try:
                if requests.get(f"{url}/health", timeout=2).status_code == 200:
                    break
            except requests.RequestException:
                pass
            assert time.monotonic() < deadline, (tmp_path / "mlflow-server.log").read_text()
            time.sleep(0.5)
        yield url
    finally:
        # The whole process group (the server and its uvicorn worker): SIGTERM, then SIGKILL what is left.
        for sig in (signal.SIGTERM, signal.SIGKILL):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=20)
            deadline = time.monotonic() + 20
            while _group(proc.pid) and time.monotonic() < deadline:
                time.sleep(0.2)
            if not _group(proc.pid):
                break
        log.close()
        assert not _group(proc.pid), f"mlflow server processes still running: {_group(proc.pid)}"


def _group(pgid: int) -> list[psutil.Process]:
    """The live (non-zombie) processes of a process group."""
    out = []
    for p in psutil.process_iter():
        try:
            if os.getpgid(p.pid) == pgid and p.status() != psutil.STATUS_ZOMBIE:
                out.append(p)
        except (psutil.Error, ProcessLookupError, PermissionError):
            continue
    return out


def _get(url: str, endpoint: str, **params) -> dict:
    r = requests.get(f"{url}{endpoint}", params=params, timeout=30)
    assert r.status_code == 200, (endpoint, r.status_code, r.text)
    return r.json()


def test_smoke_run_against_an_mlflow_server(ray_local, mlflow_server, tmp_path, monkeypatch):
    from safetensors.numpy import load

    from edpc_ray.config import load_config
    from edpc_ray.driver import run_training

    url = mlflow_server
    monkeypatch.setenv("MLFLOW_TRACKING_URI", url)  # config.tracking_uri is "": the variable decides
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)  # nothing may fall back to a local store (./mlflow.db, ./mlruns) in the cwd
    config = load_config(SMOKE, [f"storage_path={tmp_path / 'runs'}", "name=servertest"])
    assert config.tracking_uri == ""
    summary = run_training(config)
    run_id = summary.run_id
    from edpc_ray.tracking import ui_link

    link = ui_link(url, run_id)  # printed by train: the run's page in the model-training view
    assert link.startswith(f"{url}/#/experiments/") and link.endswith(f"/runs/{run_id}?workflowType=machine_learning")
    assert summary.tracking_uri == url
    assert list(cwd.iterdir()) == []

    run = _get(url, f"{API}/runs/get", run_id=run_id)["run"]
    assert run["info"]["status"] == "FINISHED"
    metrics = {m["key"]: m["value"] for m in run["data"]["metrics"]}
    assert metrics["test/mean_reward"] == pytest.approx(summary.best_test_reward)
    params = {p["key"]: p["value"] for p in run["data"]["params"]}
    assert params["env.noise_rate"] == "3.0" and params["algorithm"] == "edpc"
    tags = {t["key"]: t["value"] for t in run["data"]["tags"]}
    assert tags["algorithm"] == "edpc" and tags["n_agents_final"] == "6"

    # The experiment uses the server's proxied artifact root, not a path on the driver's disk.
    exp = _get(url, f"{API}/experiments/get", experiment_id=run["info"]["experiment_id"])["experiment"]
    assert exp["name"] == "servertest"
    assert exp["artifact_location"].startswith("mlflow-artifacts:"), exp
    assert run["info"]["artifact_uri"].startswith("mlflow-artifacts:"), run["info"]
    assert summary.weights_artifact.startswith("mlflow-artifacts:")

    history = _get(url, f"{API}/metrics/get-history", run_id=run_id, metric_key="train/true_reward")["metrics"]
    steps = [m["step"] for m in history]
    assert len(steps) >= 2 and steps == sorted(steps) and steps[-1] == 64 + 32  # episodes of both stages
    stage1 = _get(url, f"{API}/metrics/get-history", run_id=run_id, metric_key="train/N3/ind0/true_reward")
    assert max(m["step"] for m in stage1["metrics"]) == 64

    root = {f["path"] for f in _get(url, f"{API}/artifacts/list", run_id=run_id).get("files", [])}
    assert {"config.json", "summary.json", "model", "evolution", "plots"} <= root, root
    model = _get(url, f"{API}/artifacts/list", run_id=run_id, path="model")["files"]
    assert [f["path"] for f in model] == ["model/best_agents.safetensors"] and int(model[0]["file_size"]) > 0

    # The bytes went through the server to --artifacts-destination, and come back through it.
    on_disk = list((tmp_path / "artifacts").rglob("best_agents.safetensors"))
    assert len(on_disk) == 1 and run_id in str(on_disk[0])
    rel = run["info"]["artifact_uri"][len("mlflow-artifacts:/") :]
    blob = requests.get(f"{url}/api/2.0/mlflow-artifacts/artifacts/{rel}/model/best_agents.safetensors", timeout=30)
    assert blob.status_code == 200
    assert blob.content == on_disk[0].read_bytes()
    tensors = load(blob.content)
    assert {k.split("/")[0] for k in tensors} == {f"agent{i}" for i in range(6)}
