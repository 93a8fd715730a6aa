"""MLflow tracking; the only module that imports mlflow.

The driver resolves the tracking URI once (absolute), creates the experiment (absolute artifact location, marked
as model training for the UI) and the run, and logs the resolved config; the controller actor alone writes the
stage metrics and artifacts to that run. A sweep has a parent run (tag ``sweep``) with one child run per trial.
Metric keys carry the stage's game size N: ``train/N<n>/ind<k>/{true_reward,reward,critic_loss,...}`` (step =
episodes in the stage), ``train/true_reward`` (step = episodes in the run, mean over individuals),
``validate/N<n>/ind<k>/...`` (the N-agent population at its stage's end), ``evolution/N<n>/...`` (the breeding of
the N-agent stage), ``test/mean_reward`` (the chosen set, plottable against the ``env.noise_rate`` param).

After ``--resume`` the run-level step continues: stage s starts at the episodes of the finished stages (kept in
``controller.json``). The stage a crash interrupted is re-trained from the last stage checkpoint, and a (key, step)
is logged once: a point at or below the highest step a key already has in the run is dropped (the first write
wins). The crashed attempt's partial curve stays and the re-trained stage adds the steps beyond it; with the same
seeds and checkpoint the re-trained points repeat the dropped ones.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

try:
    import fcntl
except ImportError:  # Windows: no lock; start runs on a fresh sqlite store one at a time there
    fcntl = None

os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")

from mlflow.entities import Metric, Param
from mlflow.exceptions import MlflowException
from mlflow.protos.databricks_pb2 import RESOURCE_ALREADY_EXISTS, ErrorCode
from mlflow.tracking import MlflowClient

from edpc_ray.config import RunConfig

MAX_BATCH = 900  # MLflow accepts at most 1000 metrics per log_batch
FAILURE_TAG = "failure"  # why a run ended FAILED or KILLED


def resolve_tracking_uri(config_uri: str = "") -> str:
    """The config's URI, else MLFLOW_TRACKING_URI, else sqlite:///<absolute cwd>/mlflow.db."""
    uri = config_uri or os.environ.get("MLFLOW_TRACKING_URI", "")
    if not uri:
        return f"sqlite:///{Path.cwd().resolve() / 'mlflow.db'}"
    if uri.startswith("sqlite:///") and not uri.startswith("sqlite:////"):
        return f"sqlite:///{Path(uri[len('sqlite:///') :]).resolve()}"  # relative sqlite path -> absolute
    if "://" not in uri:  # a plain directory would be the refused file store; take it as a folder for the db
        return f"sqlite:///{Path(uri).resolve() / 'mlflow.db'}"
    return uri


def check_tracking_server(uri: str, timeout_s: float = 5.0) -> None:
    """An http(s) tracking URI must answer ``/health`` within ``timeout_s``; else a ``ConfigError`` naming it
    (MLflow itself retries for minutes without a word). Other URIs (sqlite, databricks, ...) pass unchecked."""
    import urllib.error
    import urllib.request

    from edpc_ray.config import ConfigError

    if not uri.startswith(("http://", "https://")):
        return
    try:
        with urllib.request.urlopen(f"{uri.rstrip('/')}/health", timeout=timeout_s) as response:
            response.read(64)
    except urllib.error.HTTPError as err:
        if err.code in (401, 403):  # an authenticating proxy answered: the server is there
            return
        raise ConfigError(f"MLflow tracking server {uri} answered /health with HTTP {err.code}") from err
    except (OSError, ValueError) as err:  # refused, DNS, timeout (socket.timeout is an OSError)
        reason = getattr(err, "reason", err)
        raise ConfigError(
            f"MLflow tracking server {uri} is unreachable ({reason}; waited at most {timeout_s:g} s): start it, "
            "fix MLFLOW_TRACKING_URI / tracking_uri, or unset both for a local sqlite store"
        ) from err


def _local_store(uri: str) -> Path | None:
    return Path(uri[len("sqlite:///") :]).parent if uri.startswith("sqlite:///") else None


EXPERIMENT_KIND = ("mlflow.experimentKind", "custom_model_development")  # the UI's model-training view, not GenAI
UNUSED = "unused"  # the value of a param whose setting did not apply to the run (see run_params)


@contextlib.contextmanager
def _sqlite_lock(tracking_uri: str) -> Iterator[None]:
    """Holds an exclusive lock file beside a local sqlite store (``<db>.lock``); a no-op for other stores.

    MLflow migrates a fresh sqlite file on first connect, and two processes migrating at once collide
    ("duplicate column name", "No such index"): the second run of two started together died. Under this
    lock the first process migrates and the others find the schema current.
    """
    if not tracking_uri.startswith("sqlite:///") or fcntl is None:
        yield
        return
    db = Path(tracking_uri[len("sqlite:///") :])
    db.parent.mkdir(parents=True, exist_ok=True)
    with open(db.with_name(db.name + ".lock"), "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _client(tracking_uri: str) -> MlflowClient:
    """A client whose store is connected (and, for a fresh sqlite file, migrated) under ``_sqlite_lock``."""
    with _sqlite_lock(tracking_uri):
        return MlflowClient(tracking_uri)  # the constructor opens (and migrates) the store


def _experiment_id(client: MlflowClient, tracking_uri: str, name: str) -> str:
    """The experiment's id, created on first use with an absolute artifact location and marked as model training;
    safe for concurrent starts."""
    with _sqlite_lock(tracking_uri):
        exp = client.get_experiment_by_name(name)
        if exp is not None:
            if exp.tags.get(EXPERIMENT_KIND[0]) != EXPERIMENT_KIND[1]:
                client.set_experiment_tag(exp.experiment_id, *EXPERIMENT_KIND)
            return exp.experiment_id
        store = _local_store(tracking_uri)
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


class StageLogger:
    """What the controller logs, per stage and individual."""

    def __init__(self, tracking_uri: str, run_id: str, stage_agents: tuple[int, ...] | list[int]) -> None:
        """``stage_agents``: N of each stage (the ``N<n>`` of the metric keys)."""
        self.client = MlflowClient(tracking_uri)
        self.run_id = run_id
        self.stage_agents = list(stage_agents)
        self.curves: dict[int, dict[int, list[tuple[int, float, float]]]] = {}
        self.run_episodes = 0
        self.stage_offset: dict[int, int] = {}
        self.last_step: dict[str, int] = {}  # highest step logged per key: each (key, step) is logged once

    def resume(self, run_episodes: int) -> None:
        """Continue a run: its step from ``run_episodes`` (the finished stages'), after the points it already has."""
        self.run_episodes = run_episodes
        for key in self.client.get_run(self.run_id).data.metrics:
            history = self.client.get_metric_history(self.run_id, key)
            self.last_step[key] = max((m.step for m in history), default=-1)

    def _log(self, metrics: list[tuple[str, float, int]]) -> None:
        now = int(time.time() * 1000)
        batch = []
        for k, v, step in metrics:
            if np.isfinite(v) and int(step) > self.last_step.get(k, -1):
                self.last_step[k] = int(step)
                batch.append(Metric(k, float(v), now, int(step)))
        for i in range(0, len(batch), MAX_BATCH):
            self.client.log_batch(self.run_id, metrics=batch[i : i + MAX_BATCH])

    def train(self, stage: int, n_agents: int, reports: list[Any]) -> None:
        offset = self.stage_offset.setdefault(stage, self.run_episodes)
        metrics: list[tuple[str, float, int]] = []
        curves = self.curves.setdefault(stage, {})
        for k, r in enumerate(reports):
            prefix = f"train/N{n_agents}/ind{k}"
            curves.setdefault(k, []).extend(r.curve)
            for episodes, noisy, true in r.curve:
                metrics += [(f"{prefix}/reward", noisy, episodes), (f"{prefix}/true_reward", true, episodes)]
            last = r.curve[-1][0]
            metrics += [
                (f"{prefix}/critic_loss", r.critic_loss, last), (f"{prefix}/actor_loss", r.actor_loss, last),
                (f"{prefix}/nature_loss", r.nature_loss, last),
                (f"perf/N{n_agents}/ind{k}/env_steps_per_s", r.env_steps_per_s, last),
                (f"perf/N{n_agents}/ind{k}/updates_per_s", r.updates_per_s, last),
            ]  # fmt: skip
        episodes_in_stage = max(r.curve[-1][0] for r in reports)
        self.run_episodes = offset + episodes_in_stage
        mean_true = float(np.mean([r.mean_true_reward for r in reports]))
        metrics += [
            ("train/true_reward", mean_true, self.run_episodes),
            ("train/n_agents", n_agents, self.run_episodes),
        ]
        self._log(metrics)

    def stage_end(self, stage: int) -> None:
        """A learning-curve plot of the stage (true and noisy reward per individual)."""
        curves = self.curves.get(stage)
        if not curves:
            return
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        n = self.stage_agents[stage]
        fig, ax = plt.subplots(figsize=(7, 4))
        for k, points in sorted(curves.items()):  # individual k: colour C<k>, true solid, received faint
            ep, noisy, true = (np.array(x) for x in zip(*points, strict=True))
            ax.plot(ep, true, color=f"C{k % 10}", label=f"ind {k} true")
            ax.plot(ep, noisy, color=f"C{k % 10}", alpha=0.3, linewidth=0.8, label=f"ind {k} received")
        ax.set(xlabel="episodes in stage", ylabel="mean episode reward per agent", title=f"stage {stage + 1}: N = {n}")
        ax.legend(fontsize=7)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / f"learning_curve_N{n}.png"
            fig.savefig(path, dpi=90, bbox_inches="tight")
            self.client.log_artifact(self.run_id, str(path), "plots")
        plt.close(fig)

    def breed(self, stage: int, rewards: list[np.ndarray], fits: np.ndarray, record: Any) -> None:
        """Validation of stage ``stage - 1``'s individuals and the breeding decisions for stage ``stage``."""
        metrics: list[tuple[str, float, int]] = []
        parents, children = self.stage_agents[stage - 1], self.stage_agents[stage]
        for k, r in enumerate(rewards):
            metrics.append((f"validate/N{parents}/ind{k}/fitness", fits[k], 0))
            metrics += [(f"validate/N{parents}/ind{k}/agent{i}", v, 0) for i, v in enumerate(r)]
        d = record.to_dict()
        for k, p in enumerate(d["selection"].get("probabilities") or []):
            metrics.append((f"evolution/N{children}/selection_prob/ind{k}", p, 0))
        n_mut = sum(len(slot) for child in record.replacements for slot in child)
        metrics.append((f"evolution/N{children}/mutations", n_mut, 0))
        metrics.append(("validate/mean_fitness", float(np.mean(fits)), stage))
        self._log(metrics)
        self._json(d, f"lineage_N{children}.json", "evolution")

    def _json(self, obj: Any, name: str, folder: str) -> None:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / name
            path.write_text(json.dumps(obj, indent=1))
            self.client.log_artifact(self.run_id, str(path), folder)

    def final(self, summary: dict[str, Any], best_agents: list[dict[str, np.ndarray]]) -> str:
        """Test metrics, the summary, the lineage and the best set's weights (safetensors)."""
        from safetensors.numpy import save_file

        ref = summary["reference"]
        metrics = [("test/mean_reward", summary["best_test_reward"], 0), ("test/stderr", summary["test_stderr"], 0),
                   ("test/random_reward", ref["random"], 0), ("test/scripted_reward", ref["scripted"], 0),
                   ("test/fraction_of_scripted", summary["fraction_of_scripted"], 0)]  # fmt: skip
        metrics += [(f"test/ind{k}/mean_reward", m, 0) for k, m in enumerate(summary["test_rewards"])]
        metrics += [
            (f"select/ind{k}/mean_reward", f, 0) for k, f in enumerate(summary["selection_fitness"]) if np.isfinite(f)
        ]
        self._log(metrics)
        self.client.set_tag(self.run_id, "best_individual", str(summary["best_individual"]))
        self.client.set_tag(self.run_id, "best_of", str(summary["best_of"]))
        if summary["excluded"]:
            self.client.set_tag(self.run_id, "excluded_individuals", ",".join(map(str, summary["excluded"])))
        self._json(summary, "summary.json", "")
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "best_agents.safetensors"
            tensors = {
                f"agent{i}/{k}": np.ascontiguousarray(v) for i, a in enumerate(best_agents) for k, v in a.items()
            }
            save_file(tensors, str(path), metadata={"n_agents": str(len(best_agents))})
            self.client.log_artifact(self.run_id, str(path), "model")
        return f"{self.client.get_run(self.run_id).info.artifact_uri}/model/best_agents.safetensors"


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
