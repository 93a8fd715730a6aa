"""Grids of runs (noise rate x algorithm x seed) with Ray Tune; the only module that imports ray.tune.

Each trial (the trainable ``edpc_run``) is one whole EDPC run and one MLflow child run of the sweep's parent run
(tag ``sweep`` = the sweep id). Its ``param_space`` holds only the grid's overrides; the base config travels with
``tune.with_parameters``. A trial reports once per finished stage, with a checkpoint naming its MLflow run, so
``sweep --resume SWEEP_ID`` (``Tuner.restore``) continues a stopped sweep: unfinished and failed trials resume
at their last finished stage, finished ones are kept.

Each trial's placement group is sized exactly by its own population (one bundle for the trial function, K for
the individuals; a K = 1 baseline reserves one): an actor beyond the reserved bundles would wait forever. Grid
points whose results record exists already (``results_dir``) are not trained: their trial reports the record
(when every point has one, no trial starts).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import ray
from ray import tune

from edpc_ray.actors import cpu_share
from edpc_ray.config import (
    ConfigError,
    RunConfig,
    config_from_dict,
    explicit_paths,
    parse_value,
    preset_overrides,
    without_preset,
)
from edpc_ray.controller import RECORD
from edpc_ray.driver import run_training
from edpc_ray.results import check_record_matches, existing_record
from edpc_ray.storage import Storage
from edpc_ray.tracking import (
    find_sweep_run,
    finish_run,
    reopen_run,
    resolve_tracking_uri,
    start_sweep_run,
    ui_link,
)

TRIAL_CPUS = 0.01  # the trial function only waits on the controller
CHECKPOINT_FILE = "edpc_trial.json"  # in a trial's checkpoint: its MLflow run id and finished stages
POLL_S = 1.0  # how often a trial looks for a newly finished stage
STOPPED = "stopped before its end (sweep --resume continues it)"


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    """``["env.noise_rate=1,2,3,6", "algorithm=edpc,epc"]`` -> {key: [values]}."""
    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key or not text:
            raise ConfigError(f"--grid expects key=v1,v2,..., got {item!r}")
        grid[key.strip()] = [parse_value(v) for v in text.split(",")]
    return grid


def grid_points(grid: dict[str, list[Any]], seeds: int) -> list[dict[str, Any]]:
    import itertools

    keys = list(grid)
    points = []
    for values in itertools.product(*(grid[k] for k in keys)):
        for seed in range(seeds):
            points.append({**dict(zip(keys, values, strict=True)), "seed": seed})
    return points


def point_config(base: dict[str, Any], point: dict[str, Any], keep: tuple[str, ...] = (), **extra: Any) -> RunConfig:
    """A grid point's config: the base with the point's overrides. A point that sets ``algorithm`` takes that
    algorithm's preset, except for the dotted paths in ``keep`` (what the file or ``--set`` set explicitly: they
    win over every swept algorithm's preset, where ``train`` would refuse the contradiction)."""
    tree = without_preset(base, keep=keep) if "algorithm" in point else base
    return config_from_dict(tree, {**point, **extra})


def sweep_points(
    config: RunConfig,
    grid: dict[str, list[Any]],
    seeds: int = 1,
    overrides: list[str] | None = None,
    config_path: str | Path | None = None,
) -> list[tuple[dict[str, Any], dict[str, Any], RunConfig]]:
    """Every grid point (x seeds) as (base tree, point overrides, validated config); no Ray needed.

    ``config`` was loaded from ``config_path`` with the ``--set`` items ``overrides``; their explicit settings
    survive an ``algorithm`` axis (``--set evolution.population_size=3`` gives the K = 1 baselines K = 3). A
    combination the explicit setting makes invalid (``--set learner.variant=maddpg`` with ``algorithm=edpc``: MLP
    nets and a curriculum) fails here, naming the point; ``run_sweep`` prints every preset value so overridden.
    """
    if seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {seeds}")
    base, keep = resolved_base(config), tuple(sorted(explicit_paths(config_path, overrides)))
    points = []
    for point in grid_points(grid, seeds):
        try:
            point_cfg = point_config(base, point, keep)
        except ConfigError as err:
            name = "-".join(f"{k.split('.')[-1]}={v}" for k, v in point.items())
            raise ConfigError(f"sweep point {name}: {err}") from None
        points.append((base, point, point_cfg))
    return points


def trial_name(config: RunConfig, point: dict[str, Any]) -> str:
    """``edpc-sigma3-seed0`` (and ``-key=value`` for the grid's other axes): the trial's and its folder's name."""
    name = f"{config.algorithm}-sigma{config.env.noise_rate:g}-seed{config.seed}"
    rest = [f"{k.split('.')[-1]}={v}" for k, v in point.items() if k not in ("algorithm", "env.noise_rate", "seed")]
    return "-".join([name, *rest])


def _bundles(config: RunConfig, total_cpus: float) -> list[dict[str, float]]:
    """A trial's placement group: its own bundle, then one per individual (``actors.cpu_share`` each)."""
    share = cpu_share(config, total_cpus, reserved=TRIAL_CPUS)
    return [{"CPU": TRIAL_CPUS}] + [{"CPU": share}] * config.evolution.population_size


def _trial_share() -> float:
    """The CPUs of an individual's bundle in this trial's placement group (what its actors must ask for)."""
    from ray.util import get_current_placement_group

    group = get_current_placement_group()
    return float(group.bundle_specs[1]["CPU"]) if group is not None and len(group.bundle_specs) > 1 else 0.0


def _save_checkpoint(payload: dict[str, Any], metrics: dict[str, Any]) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / CHECKPOINT_FILE).write_text(json.dumps(payload))
        tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(tmp))


def _metrics(config: RunConfig, run_id: str, finished: int, **more: Any) -> dict[str, Any]:
    stages = config.curriculum.stages
    return {"finished_stages": finished, "n_agents": stages[max(0, finished - 1)][0], "run_id": run_id,
            "test_reward": float("nan"), **more}  # fmt: skip


def edpc_run(point: dict[str, Any], base: dict[str, Any], tags: dict[str, str], keep: tuple[str, ...] = ()) -> None:
    """One trial: the grid point ``point`` of ``base`` as one run (a child of the sweep's MLflow run, ``tags``).

    Reports per finished stage ``finished_stages``, ``n_agents``, ``run_id`` (``test_reward`` nan until the end)
    with a checkpoint; restored from a checkpoint, the run resumes after its last finished stage."""
    share = _trial_share() or base["individual"]["num_cpus"]
    config = point_config(base, point, keep, **{"individual.num_cpus": share})
    record = existing_record(config)
    if record is not None:
        test = check_record_matches(config, record)["test"]["reward"]
        tune.report(_metrics(config, f"(record {record.name})", len(config.curriculum.stages), test_reward=test))
        return
    resume, reported = None, 0
    checkpoint = tune.get_checkpoint()
    if checkpoint is not None:
        with checkpoint.as_directory() as folder:
            saved = json.loads((Path(folder) / CHECKPOINT_FILE).read_text())
        resume, reported = saved["run_id"], saved["finished_stages"]
    started: dict[str, str] = {}
    outcome: dict[str, Any] = {}

    def train() -> None:
        try:
            outcome["summary"] = run_training(
                config, resume=resume, tags=tags, on_start=lambda run_id, uri: started.update(run_id=run_id, uri=uri)
            )
        except BaseException as err:  # re-raised in the trial's thread: Tune records the trial as failed
            outcome["error"] = err

    worker = threading.Thread(target=train, name="edpc-run", daemon=True)
    worker.start()
    n_stages = len(config.curriculum.stages)
    while True:
        worker.join(POLL_S)
        alive = worker.is_alive()
        finished = _finished_stages(started["uri"]) if "uri" in started else 0
        # The last stage is reported with the test result, unless the run failed after it (then resume tests).
        if finished > reported and (finished < n_stages or "error" in outcome):
            reported = finished
            payload = {"run_id": started["run_id"], "finished_stages": finished}
            _save_checkpoint(payload, _metrics(config, started["run_id"], finished))
        if not alive:
            break
    if "error" in outcome:
        raise outcome["error"]
    summary = outcome["summary"]
    payload = {"run_id": summary.run_id, "finished_stages": n_stages}
    _save_checkpoint(payload, _metrics(config, summary.run_id, n_stages, test_reward=summary.best_test_reward))


def _finished_stages(storage_uri: str) -> int:
    """Stages committed in a run's ``controller.json`` (0 before the first; a half-written file reads as 0)."""
    storage = Storage(storage_uri)
    try:
        return len(storage.load_json(RECORD)["finished_stages"]) if storage.exists(RECORD) else 0
    except (OSError, ValueError, KeyError):
        return 0


def run_sweep(
    config: RunConfig,
    grid: dict[str, list[Any]],
    seeds: int = 1,
    overrides: list[str] | None = None,
    config_path: str | Path | None = None,
    resume: str | None = None,
) -> list[dict[str, Any]]:
    """Run every grid point (x seeds) as a Tune trial; returns per trial its name, test reward, MLflow run and
    (a failed trial) its error, sorted by name, and as the first row's ``sweep`` the sweep id.

    ``resume``: a stopped sweep's id; its Tune experiment is restored (the grid is the stored one). A point whose
    results record exists is not trained: it is reported with the record's test reward."""
    triples = sweep_points(config, grid, seeds, overrides, config_path)  # every point validated before any trial
    base, keep = resolved_base(config), tuple(sorted(explicit_paths(config_path, overrides)))
    points, configs = [p for _, p, _ in triples], [c for _, _, c in triples]
    if "algorithm" in grid:
        notes = {n: None for p, c in zip(points, configs, strict=True) for n in preset_overrides(c, set(keep) - set(p))}
        for note in notes:
            print(f"[sweep] {note}", flush=True)
    recorded = []
    for point, point_cfg in zip(points, configs, strict=True):
        record = existing_record(point_cfg)
        if record is not None:
            test = check_record_matches(point_cfg, record)["test"]["reward"]
            name = trial_name(point_cfg, point)
            print(f"[edpc] sweep: skip {name}: its record exists at {record}", flush=True)
            recorded.append({"trial": name, "test_reward": test, "run_id": f"(record {record.name})"})
    if not resume and points and len(recorded) == len(points):  # nothing to run: no Tune, no MLflow run
        return sorted(({**r, "sweep": None, "parent_run_id": None} for r in recorded), key=lambda r: r["trial"])
    total = ray.cluster_resources().get("CPU", 0.0)
    for point, point_cfg in zip(points, configs, strict=True):
        need = sum(b["CPU"] for b in _bundles(point_cfg, total))
        if need > total + 1e-9 and not os.environ.get("RAY_ADDRESS"):  # a local Ray cannot grow
            raise ConfigError(
                f"trial {trial_name(point_cfg, point)} needs {need:g} CPUs but the cluster has {total:g}; lower "
                "individual.num_cpus"
            )
    uri = base["tracking_uri"]
    sweep_id = resume or f"{config.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    path = f"{base['storage_path']}/{sweep_id}"
    if resume:
        check_resumable(base, resume)
    parent = find_sweep_run(uri, config.name, sweep_id) if resume else None
    if parent is None:
        parent = start_sweep_run(config, uri, sweep_id, grid, seeds)
    else:
        reopen_run(uri, parent)
    link = ui_link(uri, parent)
    print(f"[edpc] sweep {sweep_id}: MLflow parent run {parent}{f' ({link})' if link else ''}; Tune experiment "
          f"{base['storage_path']}/{sweep_id}", flush=True)  # fmt: skip
    tags = {"sweep": sweep_id, "mlflow.parentRunId": parent}
    trainable = tune.with_resources(
        tune.with_parameters(edpc_run, base=base, tags=tags, keep=keep),
        lambda point: tune.PlacementGroupFactory(_bundles(point_config(base, point, keep), total)),
    )
    status = "FAILED"
    try:
        if resume:
            tuner = tune.Tuner.restore(path, trainable=trainable, resume_unfinished=True, resume_errored=True)
        else:
            tuner = tune.Tuner(
                trainable,
                param_space={**{k: tune.grid_search(v) for k, v in grid.items()}, "seed": tune.grid_search(
                    list(range(seeds)))},
                tune_config=tune.TuneConfig(
                    trial_name_creator=lambda t: trial_name(point_config(base, t.config, keep), t.config),
                    trial_dirname_creator=lambda t: f"{trial_name(point_config(base, t.config, keep), t.config)}_"
                    f"{t.trial_id}",
                ),
                run_config=tune.RunConfig(name=sweep_id, storage_path=base["storage_path"], verbose=1),
            )  # fmt: skip
        try:
            out = [_row(base, result, keep) for result in tuner.fit()]
        except KeyboardInterrupt:
            status = "KILLED"
            raise
        errors = [r["error"] for r in out if "error" in r]
        status = "KILLED" if STOPPED in errors else "FAILED" if errors else "FINISHED"
    finally:
        finish_run(uri, parent, status)
    out.sort(key=lambda r: r["trial"])
    for r in out:
        r.update(sweep=sweep_id, parent_run_id=parent)
    return out


def check_resumable(base: dict[str, Any], sweep_id: str) -> None:
    """A ``ConfigError`` unless ``<storage_path>/<sweep_id>`` holds a Tune experiment to restore (no Ray needed)."""
    path = f"{base['storage_path']}/{sweep_id}"
    if not tune.Tuner.can_restore(path):
        raise ConfigError(f"--resume {sweep_id}: no Tune experiment at {path} (the sweep's storage_path?)")


def _row(base: dict[str, Any], result: Any, keep: tuple[str, ...] = ()) -> dict[str, Any]:
    """A trial's line of the sweep's table; a failed trial keeps its name, run and first error line."""
    if result.config is not None:
        name = trial_name(point_config(base, result.config, keep), result.config)
    else:  # a trial that never started has no config in its result: its folder is <name>_<trial id>
        name = Path(result.path).name.rsplit("_", 2)[0]
    row = {"trial": name, "test_reward": float("nan"), "run_id": "-"}
    metrics = result.metrics or {}
    row.update({k: metrics[k] for k in ("test_reward", "run_id", "finished_stages") if k in metrics})
    if not isinstance(row["test_reward"], int | float):  # a record's non-finite reward is stored as null
        row["test_reward"] = float("nan")
    if result.error:
        text = str(result.error).strip().splitlines()
        row["error"] = next((line for line in reversed(text) if line.strip()), type(result.error).__name__)
    elif not math.isfinite(row["test_reward"]):  # the sweep was stopped (Ctrl-C) before this trial ended
        row["error"] = STOPPED
    return row


def resolved_base(config: RunConfig) -> dict[str, Any]:
    """The config as a tree whose paths do not depend on the working directory (Tune runs trials elsewhere)."""
    base = config.to_dict()
    base["tracking_uri"] = resolve_tracking_uri(config.tracking_uri)
    if "://" not in config.storage_path:
        base["storage_path"] = str(Path(config.storage_path).resolve())
    if config.results_dir and "://" not in config.results_dir:
        base["results_dir"] = str(Path(config.results_dir).resolve())
    return base
