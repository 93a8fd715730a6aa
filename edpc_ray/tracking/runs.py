"""The run lifecycle: experiment, run (params, config artifact), sweep parent runs, ending, reading runs back."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

from mlflow.entities import Param
from mlflow.exceptions import MlflowException
from mlflow.protos.databricks_pb2 import RESOURCE_ALREADY_EXISTS, ErrorCode
from mlflow.tracking import MlflowClient

from edpc_ray.config import RunConfig
from edpc_ray.tracking.uri import local_store, sqlite_lock

FAILURE_TAG = "failure"  # why a run ended FAILED or KILLED
EXPERIMENT_KIND = ("mlflow.experimentKind", "custom_model_development")  # the UI's model-training view, not GenAI
UNUSED = "unused"  # the value of a param whose setting did not apply to the run (see run_params)


def _client(tracking_uri: str) -> MlflowClient:
    """A client whose store is connected (and, for a fresh sqlite file, migrated) under ``sqlite_lock``."""
    with sqlite_lock(tracking_uri):
        return MlflowClient(tracking_uri)  # the constructor opens (and migrates) the store


def _experiment_id(client: MlflowClient, tracking_uri: str, name: str) -> str:
    """The experiment's id, created on first use with an absolute artifact location and marked as model training;
    safe for concurrent starts."""
    with sqlite_lock(tracking_uri):
        exp = client.get_experiment_by_name(name)
        if exp is not None:
            if exp.tags.get(EXPERIMENT_KIND[0]) != EXPERIMENT_KIND[1]:
                client.set_experiment_tag(exp.experiment_id, *EXPERIMENT_KIND)
            return exp.experiment_id
        store = local_store(tracking_uri)
        location = (store / "mlartifacts" / name).resolve().as_uri() if store else None
        try:
            return client.create_experiment(name, artifact_location=location, tags=dict([EXPERIMENT_KIND]))
        except MlflowException as err:  # a tracking server: another run created it first
            if err.error_code != ErrorCode.Name(RESOURCE_ALREADY_EXISTS):
                raise
            return client.get_experiment_by_name(name).experiment_id


def run_params(config: RunConfig) -> dict[str, str]:
    """The run's params as they applied: the stages that were trained (a baseline: its one stage at the final N),
    ``env.n_agents`` the final N (each stage sets its own), and ``unused`` for settings that did not apply (a
    one-stage run breeds nothing; EPC's top_n only with top_n selection; the nature only in r_/ra_maddpg)."""
    flat = {k: v for k, v in config.flat().items()}
    stages = config.curriculum.stages
    flat["curriculum.stage_agents"] = [n for n, _ in stages]
    flat["curriculum.stage_episodes"] = [e for _, e in stages]
    flat["env.n_agents"] = stages[-1][0]
    ev, unused = config.evolution, []
    if len(stages) == 1:
        unused += ["parent_selection", "selection_alpha", "selection_form", "top_n", "pairing", "mutation",
                   "mutation_prob"]  # fmt: skip
    elif ev.parent_selection == "proportionate":
        unused += ["top_n", "pairing"]
    else:
        unused += ["selection_alpha", "selection_form"]
    if not ev.mutation:
        unused.append("mutation_prob")
    flat.update({f"evolution.{k}": UNUSED for k in unused})
    if not config.learner.nature:
        flat.update({f"learner.{k}": UNUSED for k in ("lr_nature", "nature_lambda", "nature_reward")})
    if not config.learner.attention:  # the repair copies attention agents only (Individual._train_rounds)
        flat["learner.idle_repair_every"] = UNUSED
    return {k: str(v)[:6000] for k, v in flat.items()}


def start_run(config: RunConfig, tracking_uri: str, run_name: str, tags: dict[str, str] | None = None) -> str:
    """Create (or reuse) the experiment and a run with the resolved config as params; returns the run id.

    ``tags``: more tags, e.g. a sweep's ``sweep`` and ``mlflow.parentRunId`` (the run is then its child)."""
    client = _client(tracking_uri)
    exp_id = _experiment_id(client, tracking_uri, config.name)
    n_final = config.curriculum.stages[-1][0]
    stages = " -> ".join(str(n) for n, _ in config.curriculum.stages)
    note = (f"{config.algorithm} at sigma = {config.env.noise_rate:g}, seed {config.seed}: stages N = {stages}, "
            f"K = {config.evolution.population_size}; test/mean_reward: the chosen set, noise-free")  # fmt: skip
    all_tags = {
        "algorithm": config.algorithm, "noise_rate": str(config.env.noise_rate),
        "n_agents_final": str(n_final), "seed": str(config.seed),
        "learner_variant": config.learner.variant, "mlflow.runName": run_name, "mlflow.note.content": note,
        **(tags or {}),
    }  # fmt: skip
    run = client.create_run(exp_id, run_name=run_name, tags=all_tags)
    run_id = run.info.run_id
    try:
        params = [Param(k, v) for k, v in run_params(config).items()]
        for i in range(0, len(params), 90):
            client.log_batch(run_id, params=params[i : i + 90])
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "config.json"
            path.write_text(json.dumps(config.to_dict(), indent=1, default=list))
            client.log_artifact(run_id, str(path))
    except BaseException as err:  # the run exists: it must not stay RUNNING
        client.set_tag(run_id, FAILURE_TAG, f"{type(err).__name__}: {err}"[:5000])
        client.set_terminated(run_id, "KILLED" if isinstance(err, (KeyboardInterrupt, SystemExit)) else "FAILED")
        raise
    return run_id


def ui_link(tracking_uri: str, run_id: str) -> str | None:
    """The run's page in the MLflow UI of an http(s) tracking server, in the model-training view (the 3.18 UI
    opens the GenAI view in a fresh browser whatever the experiment's kind; ``workflowType`` switches it and the
    browser remembers the choice); None for a store without a server (sqlite)."""
    if not tracking_uri.startswith(("http://", "https://")):
        return None
    exp_id = MlflowClient(tracking_uri).get_run(run_id).info.experiment_id
    return f"{tracking_uri.rstrip('/')}/#/experiments/{exp_id}/runs/{run_id}?workflowType=machine_learning"


SWEEP_PARENT_TAG = "sweep_parent"  # "true" on a sweep's parent run (it has no result of its own)


def start_sweep_run(config: RunConfig, tracking_uri: str, sweep_id: str, grid: dict[str, list[Any]], seeds: int) -> str:
    """A sweep's parent run (tags ``sweep`` = ``sweep_id``, ``sweep_parent``; params: the grid and the base
    config); its trials' runs are its children. Returns its run id."""
    client = _client(tracking_uri)
    exp_id = _experiment_id(client, tracking_uri, config.name)
    axes = "; ".join(f"{k} = {', '.join(map(str, v))}" for k, v in grid.items())
    note = f"sweep {sweep_id}: {axes}; seeds 0..{seeds - 1}; one child run per trial"
    tags = {"sweep": sweep_id, SWEEP_PARENT_TAG: "true", "mlflow.runName": sweep_id, "mlflow.note.content": note}
    run_id = client.create_run(exp_id, run_name=sweep_id, tags=tags).info.run_id
    params = {f"grid.{k}": ",".join(map(str, v)) for k, v in grid.items()}
    params["grid.seeds"] = str(seeds)
    params.update({f"base.{k}": str(v)[:6000] for k, v in config.flat().items() if f"grid.{k}" not in params})
    batch = [Param(k, v) for k, v in params.items()]
    for i in range(0, len(batch), 90):
        client.log_batch(run_id, params=batch[i : i + 90])
    return run_id


def find_sweep_run(tracking_uri: str, experiment: str, sweep_id: str) -> str | None:
    """The parent run of sweep ``sweep_id`` in ``experiment``, or None."""
    client = MlflowClient(tracking_uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return None
    runs = client.search_runs(
        [exp.experiment_id], filter_string=f"tags.sweep = '{sweep_id}' and tags.{SWEEP_PARENT_TAG} = 'true'"
    )
    return runs[0].info.run_id if runs else None


def finish_run(tracking_uri: str, run_id: str, status: str, reason: str = "") -> None:
    """End a run: FINISHED, FAILED or KILLED, with the reason as the ``failure`` tag. Never creates a store."""
    db = tracking_uri[len("sqlite:///") :] if tracking_uri.startswith("sqlite:///") else None
    if db and not Path(db).exists():
        raise FileNotFoundError(f"no MLflow store at {tracking_uri}")
    client = MlflowClient(tracking_uri)
    if reason:
        client.set_tag(run_id, FAILURE_TAG, reason[:5000])
    client.set_terminated(run_id, status)


def reopen_run(tracking_uri: str, run_id: str) -> None:
    """Mark a resumed run RUNNING again (its last attempt left it KILLED or FAILED) and drop the old reason."""
    client = MlflowClient(tracking_uri)
    if FAILURE_TAG in client.get_run(run_id).data.tags:
        client.delete_tag(run_id, FAILURE_TAG)
    client.update_run(run_id, status="RUNNING")


AGENT_SET_ARTIFACT = "model/best_agents.safetensors"


def download_agent_set(tracking_uri: str, run_id: str, dst: Path) -> tuple[dict[str, Any], Path]:
    """A run's config (its ``config.json``) and chosen agent set (``model/best_agents.safetensors``), into dst."""
    from mlflow.exceptions import MlflowException

    client = MlflowClient(tracking_uri)
    try:
        client.get_run(run_id)
    except MlflowException as err:
        raise ValueError(f"no MLflow run {run_id!r} at {tracking_uri}") from err
    try:
        weights = Path(client.download_artifacts(run_id, AGENT_SET_ARTIFACT, str(dst)))
    except (MlflowException, OSError) as err:
        raise ValueError(f"MLflow run {run_id} has no {AGENT_SET_ARTIFACT} (did it finish?)") from err
    config = json.loads(Path(client.download_artifacts(run_id, "config.json", str(dst))).read_text())
    return config, weights


def log_file(tracking_uri: str, run_id: str, path: Path, folder: str) -> str:
    """Log one file to a run's artifacts under ``folder``; returns its artifact URI."""
    client = MlflowClient(tracking_uri)
    client.log_artifact(run_id, str(path), folder)
    return f"{client.get_run(run_id).info.artifact_uri}/{folder}/{path.name}"


def finished_runs(tracking_uri: str, experiment: str, sweep: str | None = None) -> list[dict[str, Any]]:
    """Every finished run of an experiment, or of one sweep of it: its tags and test reward (for ``report``).
    Sweep parent runs are not results and are left out."""
    client = MlflowClient(tracking_uri)
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        return []
    where = "attributes.status = 'FINISHED'" + (f" and tags.sweep = '{sweep}'" if sweep else "")
    runs = client.search_runs([exp.experiment_id], filter_string=where, max_results=5000)
    runs = [r for r in runs if r.data.tags.get(SWEEP_PARENT_TAG) != "true"]
    return [
        {
            "run_id": r.info.run_id,
            "algorithm": r.data.tags.get("algorithm", "?"),
            "noise_rate": float(r.data.tags.get("noise_rate", "nan")),
            "n_agents": int(r.data.tags.get("n_agents_final", "0")),
            "seed": r.data.tags.get("seed", "?"),
            "test_reward": r.data.metrics.get("test/mean_reward", float("nan")),
            "best_of": int(r.data.tags.get("best_of", r.data.params.get("evolution.population_size", "0"))),
        }
        for r in runs
    ]
