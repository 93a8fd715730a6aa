"""MLflow runs that read at a glance: the experiment kind, params as they applied, sweeps as parent and child
runs, a report scoped to one sweep, fixed plot colours; where the store is (tracking-URI resolution, the sqlite
lock, the server health check). A sqlite store, no Ray."""

from __future__ import annotations

import http.server
import threading

import pytest
from mlflow.tracking import MlflowClient

from edpc_ray.config import ConfigError
from edpc_ray.evaluate import algorithm_colour
from edpc_ray.tracking import (
    EXPERIMENT_KIND,
    UNUSED,
    check_tracking_server,
    find_sweep_run,
    finish_run,
    finished_runs,
    resolve_tracking_uri,
    run_params,
    start_run,
    start_sweep_run,
    ui_link,
)
from edpc_ray.tracking.uri import local_store, sqlite_lock
from tests.conftest import SMOKE, smoke_config


def test_baseline_params_describe_the_run_it_was(tmp_path):
    p = run_params(smoke_config(tmp_path, "algorithm=maddpg"))
    assert p["curriculum.stage_agents"] == "[6]" and p["curriculum.stage_episodes"] == "[96]"  # one stage, 64 + 32
    assert p["env.n_agents"] == "6" and p["evolution.population_size"] == "1"
    for key in ("mutation", "mutation_prob", "parent_selection", "selection_alpha", "top_n", "pairing"):
        assert p[f"evolution.{key}"] == UNUSED, key
    assert p["learner.lr_nature"] == UNUSED and p["learner.variant"] == "maddpg"
    assert p["learner.idle_repair_every"] == UNUSED  # MLP agents are never copied within a set
    assert p["evolution.test_episodes"] == "32"  # the final test applies to every run


def test_edpc_params_mark_only_what_did_not_apply(tmp_path):
    p = run_params(smoke_config(tmp_path))
    assert p["curriculum.stage_agents"] == "[3, 6]" and p["env.n_agents"] == "6"
    assert p["evolution.mutation"] == "True" and p["evolution.mutation_prob"] == "0.25"
    assert p["evolution.selection_alpha"] == "3.0" and p["evolution.top_n"] == UNUSED
    assert p["learner.lr_nature"] == "0.01"  # applies (ra_maddpg has a nature actor): its value, the default
    epc = run_params(smoke_config(tmp_path, "algorithm=epc"))
    assert epc["evolution.top_n"] == "2" and epc["evolution.selection_alpha"] == UNUSED
    assert epc["evolution.mutation_prob"] == UNUSED and epc["learner.nature_lambda"] == UNUSED


def _finished_child(config, uri, tags, reward):
    run_id = start_run(config, uri, f"{config.algorithm}-{reward}", tags)
    MlflowClient(uri).log_metric(run_id, "test/mean_reward", reward)
    finish_run(uri, run_id, "FINISHED")
    return run_id


def test_sweeps_are_parent_runs_and_report_scopes_to_one(tmp_path):
    config = smoke_config(tmp_path)
    uri = config.tracking_uri
    client = MlflowClient(uri)
    parents = {}
    for sweep in ("a", "b"):
        parents[sweep] = start_sweep_run(config, uri, sweep, {"env.noise_rate": [0, 3]}, seeds=2)
        finish_run(uri, parents[sweep], "FINISHED")
    _finished_child(config, uri, {"sweep": "a", "mlflow.parentRunId": parents["a"]}, -3.0)
    _finished_child(config, uri, {"sweep": "b", "mlflow.parentRunId": parents["b"]}, -4.0)
    _finished_child(config, uri, {}, -5.0)  # a plain `train` run
    exp = client.get_experiment_by_name("smoke")
    assert exp.tags[EXPERIMENT_KIND[0]] == "custom_model_development"  # the UI's model-training view
    assert find_sweep_run(uri, "smoke", "a") == parents["a"] and find_sweep_run(uri, "smoke", "c") is None
    assert sorted(r["test_reward"] for r in finished_runs(uri, "smoke")) == [-5.0, -4.0, -3.0]  # no parents
    assert [r["test_reward"] for r in finished_runs(uri, "smoke", sweep="a")] == [-3.0]
    parent = client.get_run(parents["a"])
    assert parent.data.params["grid.env.noise_rate"] == "0,3" and parent.data.params["grid.seeds"] == "2"
    assert parent.data.params["base.algorithm"] == "edpc"


def test_report_of_one_sweep_logs_its_plot_to_the_parent(tmp_path, capsys):
    from edpc_ray.main import cli

    config = smoke_config(tmp_path)
    uri = config.tracking_uri
    parent = start_sweep_run(config, uri, "s1", {"env.noise_rate": [0]}, seeds=1)
    _finished_child(config, uri, {"sweep": "s1", "mlflow.parentRunId": parent}, -3.5)
    _finished_child(config, uri, {}, -9.0)
    plot = tmp_path / "robustness.png"
    argv = ["report", "--config", str(SMOKE), "--set", f"tracking_uri={uri}", "--plot", str(plot)]
    assert cli([*argv, "--sweep", "s1"]) == 0
    out = capsys.readouterr().out
    assert "sweep s1 of experiment 'smoke'" in out and "1 finished runs" in out
    assert "-3.500" in out and "-9.000" not in out
    assert [a.path for a in MlflowClient(uri).list_artifacts(parent, "report")] == ["report/robustness.png"]
    assert cli([*argv, "--sweep", "nope"]) == 2


def test_experiment_made_before_is_marked_as_model_training(tmp_path):
    config = smoke_config(tmp_path)
    client = MlflowClient(config.tracking_uri)
    client.create_experiment("smoke")
    start_run(config, config.tracking_uri, "x")
    assert client.get_experiment_by_name("smoke").tags[EXPERIMENT_KIND[0]] == "custom_model_development"


@pytest.mark.parametrize("others", [[], ["maddpg"], ["epc", "r_maddpg", "newalgo"]])
def test_an_algorithm_keeps_its_colour_whatever_else_is_plotted(others):
    assert algorithm_colour("edpc (best of 3)") == algorithm_colour("edpc") == "C5"
    colours = [algorithm_colour(a) for a in ["edpc", *others]]
    assert len(set(colours)) == len(colours)


def test_no_ui_link_without_a_server(tmp_path):
    config = smoke_config(tmp_path)
    assert ui_link(config.tracking_uri, start_run(config, config.tracking_uri, "x")) is None


@pytest.mark.parametrize(
    ("config_uri", "env_uri", "expected"),
    [
        ("", None, "sqlite:///{cwd}/mlflow.db"),  # neither: a store in the working directory
        ("", "sqlite:///env/m.db", "sqlite:///{cwd}/env/m.db"),  # the variable, made absolute
        ("sqlite:///cfg.db", "sqlite:///env/m.db", "sqlite:///{cwd}/cfg.db"),  # the config wins
        ("sqlite:////abs/m.db", None, "sqlite:////abs/m.db"),  # absolute: as given
        ("store/dir", None, "sqlite:///{cwd}/store/dir/mlflow.db"),  # a folder: the db inside it
        ("http://host:5000", "sqlite:///env/m.db", "http://host:5000"),  # a server: as given
        ("", "https://mlflow.example:443/", "https://mlflow.example:443/"),
    ],
    ids=["default", "env", "config_over_env", "absolute", "folder", "http", "env_https"],
)
def test_resolve_tracking_uri(config_uri, env_uri, expected, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    if env_uri is None:
        monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    else:
        monkeypatch.setenv("MLFLOW_TRACKING_URI", env_uri)
    assert resolve_tracking_uri(config_uri) == expected.format(cwd=tmp_path.resolve())


def test_a_resolved_uri_resolves_to_itself(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    monkeypatch.chdir(tmp_path)
    uri = resolve_tracking_uri("sqlite:///a/../b.db")
    assert uri == f"sqlite:///{tmp_path.resolve() / 'b.db'}" and uri.startswith("sqlite:////")
    monkeypatch.chdir(tmp_path.parent)  # the driver resolves once; actors elsewhere get the same store
    assert resolve_tracking_uri(uri) == uri


def test_local_store_and_its_lock(tmp_path):
    db = tmp_path / "new" / "mlflow.db"
    assert local_store(f"sqlite:///{db}") == db.parent and local_store("http://host:5000") is None
    with sqlite_lock(f"sqlite:///{db}"):
        assert (db.parent / "mlflow.db.lock").exists() and not db.exists()
    with sqlite_lock("http://host:5000"):  # no file for a server
        pass
    assert sorted(p.name for p in db.parent.iterdir()) == ["mlflow.db.lock"]


def test_finishing_a_run_never_creates_a_store(tmp_path):
    with pytest.raises(FileNotFoundError, match="no MLflow store"):
        finish_run(f"sqlite:///{tmp_path / 'none.db'}", "abc", "FAILED")
    assert list(tmp_path.iterdir()) == []


class _Health(http.server.BaseHTTPRequestHandler):
    status = 200

    def do_GET(self) -> None:  # http.server calls it by this name
        self.send_response(self.status if self.path == "/health" else 404)
        self.end_headers()
        self.wfile.write(b"OK")

    def log_message(self, *args: object) -> None:
        pass


@pytest.mark.parametrize(("status", "passes"), [(200, True), (401, True), (403, True), (500, False), (404, False)])
def test_tracking_server_health_check(status, passes):
    handler = type("Handler", (_Health,), {"status": status})
    with http.server.HTTPServer(("127.0.0.1", 0), handler) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        uri = f"http://127.0.0.1:{server.server_address[1]}/"
        try:
            if passes:
                check_tracking_server(uri)  # 401/403: an authenticating proxy answered, the server is there
            else:
                with pytest.raises(ConfigError, match=rf"{uri} answered /health with HTTP {status}"):
                    check_tracking_server(uri)
        finally:
            server.shutdown()
            thread.join()


def test_stores_without_a_server_are_not_checked():
    for uri in ("sqlite:////nowhere/mlflow.db", "databricks", "file:///tmp/x"):
        check_tracking_server(uri, timeout_s=0.01)


def _train_report(**fields: object):
    """A TrainReport of one round of 32 games at N = 3, with ``fields`` set."""
    from edpc_ray.individual import TrainReport

    nan = float("nan")
    return TrainReport(**{
        "episodes": 32, "env_steps": 800, "updates": 8, "wall_s": 1.0, "env_steps_per_s": 800.0,
        "updates_per_s": 8.0, "critic_loss": 1.0, "actor_loss": nan, "nature_loss": nan, "mean_reward": 0.0,
        "mean_true_reward": 0.0, "agent_true_rewards": (0.0, 0.0, 0.0), "curve": ((32, 0.0, 0.0),), **fields,
    })  # fmt: skip


def test_stage_logger_logs_idle_repairs_where_a_train_call_made_them(tmp_path):
    from edpc_ray.tracking.stage import StageLogger

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri)
    run_id = client.create_run(client.create_experiment("repairs")).info.run_id
    reports = [_train_report(repairs=()), _train_report(repairs=((1000, 2, 0), (1000, 1, 0)))]
    StageLogger(uri, run_id, [3]).train(0, 3, reports)
    metrics = client.get_run(run_id).data.metrics
    assert metrics["train/N3/ind1/idle_repairs"] == 2 and "train/N3/ind0/idle_repairs" not in metrics


def test_stage_logger_tags_the_dtype_the_learners_ran_in(tmp_path):
    from edpc_ray.tracking.stage import StageLogger

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    client = MlflowClient(uri)
    experiment = client.create_experiment("dtypes")
    same, mixed = (client.create_run(experiment).info.run_id for _ in range(2))
    bf16, fp32 = _train_report(dtype="bfloat16"), _train_report(dtype="float32")
    StageLogger(uri, same, [3]).train(0, 3, [bf16, bf16])
    StageLogger(uri, mixed, [3]).train(0, 3, [fp32, bf16])
    assert client.get_run(same).data.tags["learner_dtype"] == "bfloat16"
    assert client.get_run(mixed).data.tags["learner_dtype"] == "ind0=float32 ind1=bfloat16"
