"""The command line: --help generated from the config schema; mistakes refused before Ray starts; waiting for an
autoscaler instead of refusing a 0-CPU head. No Ray cluster is started here."""

from __future__ import annotations

import socket
import time

import pytest

from edpc_ray import driver, main
from edpc_ray.config import ConfigError, RunConfig, load_config
from tests.conftest import SMOKE


@pytest.mark.parametrize("command", ["train", "sweep"])
def test_help_lists_every_config_field_with_its_default_and_examples(command, capsys):
    with pytest.raises(SystemExit):
        main.cli([command, "--help"])
    text = capsys.readouterr().out
    for path in RunConfig().flat():
        assert f"{path}=" in text, path
    assert "curriculum.stage_agents=[3, 6, 12]" in text and "evolution.mutation=true" in text
    assert "tracking_uri=''" in text and "env.n_foods=null" in text
    assert "evolution.mutation_prob=0.25" in text and "  mu" in text  # the field's comment
    assert "examples:" in text and f"python -m edpc_ray.main {command} --config configs/" in text


def _ray_is_up() -> bool:
    import ray

    return ray.is_initialized()


def test_cuda_without_cuda_is_refused_before_ray(monkeypatch, tmp_path, capsys):
    import torch

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    sets = ["--set", "individual.device=cuda", "--set", f"tracking_uri=sqlite:///{tmp_path / 'm.db'}"]
    assert main.cli(["train", "--config", str(SMOKE), *sets]) == 2
    assert "individual.device=cuda but torch sees no CUDA device" in capsys.readouterr().err
    assert main.cli(["sweep", "--config", str(SMOKE), "--grid", "individual.device=cpu,cuda", *sets[2:]]) == 2
    assert "no CUDA device" in capsys.readouterr().err
    assert not _ray_is_up()


def test_grid_and_resume_typos_are_refused_before_ray(tmp_path, capsys):
    argv = ["sweep", "--config", str(SMOKE), "--grid", "env.noise_rat=0,3", "--set", f"storage_path={tmp_path}"]
    assert main.cli(argv) == 2
    assert "unknown key env.noise_rat" in capsys.readouterr().err
    assert main.cli(["sweep", "--config", str(SMOKE)]) == 2
    assert "at least one --grid" in capsys.readouterr().err
    assert main.cli(["sweep", "--config", str(SMOKE), "--set", f"storage_path={tmp_path}", "--resume", "smoke-x"]) == 2
    assert f"--resume smoke-x: no Tune experiment at {tmp_path}/smoke-x" in capsys.readouterr().err
    assert main.cli(["train", "--config", str(SMOKE), "--set", f"storage_path={tmp_path}", "--resume", "abc"]) == 2
    assert f"--resume abc: no checkpoint at {tmp_path}/smoke/abc/controller.json" in capsys.readouterr().err
    assert not _ray_is_up()


def test_unreachable_tracking_server_fails_fast(capsys):
    from edpc_ray.tracking import check_tracking_server

    with socket.socket() as s:  # a free port with nobody listening: connection refused
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    start = time.monotonic()
    assert main.cli(["train", "--config", str(SMOKE), "--set", f"tracking_uri=http://127.0.0.1:{port}"]) == 2
    assert f"MLflow tracking server http://127.0.0.1:{port} is unreachable" in capsys.readouterr().err
    assert time.monotonic() - start < 10 and not _ray_is_up()

    silent = socket.socket()  # accepts connections, never answers: the timeout
    silent.bind(("127.0.0.1", 0))
    silent.listen()
    try:
        start = time.monotonic()
        with pytest.raises(ConfigError, match=r"unreachable .*timed out"):
            check_tracking_server(f"http://127.0.0.1:{silent.getsockname()[1]}", timeout_s=0.5)
        assert time.monotonic() - start < 5
    finally:
        silent.close()
    check_tracking_server("sqlite:////tmp/x.db")  # not a server: nothing to check


class _FakeCluster:
    """ray.cluster_resources and the autoscaler request of a cluster whose CPUs come up after some polls."""

    def __init__(self, cpus: list[float]) -> None:
        self.cpus, self.requests = list(cpus), []

    def cluster_resources(self) -> dict[str, float]:
        return {"CPU": self.cpus.pop(0) if len(self.cpus) > 1 else self.cpus[0]}

    def request_resources(self, num_cpus=None, bundles=None):
        self.requests.append(bundles)


@pytest.fixture
def fake_cluster(monkeypatch):
    import ray
    import ray.autoscaler.sdk

    def make(cpus):
        fake = _FakeCluster(cpus)
        monkeypatch.setattr(ray, "cluster_resources", fake.cluster_resources)
        monkeypatch.setattr(ray.autoscaler.sdk, "request_resources", fake.request_resources)
        return fake

    return make


def test_zero_cpu_head_asks_the_autoscaler_and_waits(fake_cluster, capsys):
    config = load_config(SMOKE)  # K = 3, individual.num_cpus = 0 (auto)
    fake = fake_cluster([0.0, 0.0, 1.0, 3.0])
    assert driver.wait_for_resources(config, timeout_s=30, poll_s=0.01)
    assert fake.requests == [[{"CPU": 1.0}] * 3]  # one CPU per individual
    out = capsys.readouterr().out
    assert "the cluster has 0 CPUs, the run needs 3 (3 individuals x 1): asked the autoscaler" in out
    assert "the cluster has 3 CPUs now: starting" in out

    fake = fake_cluster([2.0])  # a cluster with CPUs and the auto split: nothing to wait for
    assert not driver.wait_for_resources(config, timeout_s=30, poll_s=0.01)
    assert fake.requests == []


def test_waiting_for_resources_ends_with_a_clear_error(fake_cluster):
    config = load_config(SMOKE, ["individual.num_cpus=1", "algorithm=maddpg"])  # K = 1
    fake = fake_cluster([0.0])
    with pytest.raises(ConfigError, match="still has 0 of the 1 CPUs the run needs after 0 s"):
        driver.wait_for_resources(config, timeout_s=0.05, poll_s=0.01)
    assert fake.requests == [[{"CPU": 1.0}]]
    driver.wait_for_resources(config, timeout_s=0)  # 0 = no waiting: check_resources refuses as before


def test_attached_cluster_waits_by_default_local_does_not(monkeypatch):
    args = main.build_parser().parse_args(["train"])
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert main._resource_timeout(args) == 0
    monkeypatch.setenv("RAY_ADDRESS", "ray://head:10001")
    assert main._resource_timeout(args) == main.RESOURCE_TIMEOUT_S
    assert main._resource_timeout(main.build_parser().parse_args(["train", "--resource-timeout", "5"])) == 5


def test_each_trial_reserves_its_own_population():
    from edpc_ray.sweep import _bundles, point_config, resolved_base, trial_name

    base = resolved_base(load_config(SMOKE))
    edpc, maddpg = point_config(base, {"seed": 1}), point_config(base, {"algorithm": "maddpg", "seed": 0})
    assert _bundles(edpc, 2.0) == [{"CPU": 0.01}] + [{"CPU": 0.66}] * 3  # K = 3
    assert _bundles(maddpg, 2.0) == [{"CPU": 0.01}, {"CPU": 0.99}]  # K = 1, not the base's 3: two fit on 2 CPUs
    assert _bundles(maddpg, 0.0) == [{"CPU": 0.01}, {"CPU": 1.0}]  # a 0-CPU head: the autoscaler adds a node
    assert trial_name(maddpg, {"algorithm": "maddpg", "seed": 0}) == "maddpg-sigma3-seed0"
    assert trial_name(edpc, {"evolution.population_size": 5, "seed": 1}) == "edpc-sigma3-seed1-population_size=5"


def test_one_cpu_share_formula_for_runs_and_sweep_trials():
    from edpc_ray.actors import cpu_share

    k3 = load_config(SMOKE)  # K = 3, individual.num_cpus = 0 (auto)
    assert cpu_share(k3, 2.0) == 0.66 and cpu_share(k3, 8.0) == 1.0  # an equal split, at most 1
    assert cpu_share(k3, 1.0, reserved=0.01) == 0.33  # a sweep trial's own bundle comes off first
    assert cpu_share(k3, 0.0) == 1.0  # a 0-CPU head: one CPU each, for the autoscaler to add
    assert cpu_share(load_config(SMOKE, ["individual.num_cpus=0.25"]), 2.0) == 0.25  # as configured
