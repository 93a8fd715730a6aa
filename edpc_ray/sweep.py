"""Grids of runs (noise rate x algorithm x seed) with Ray Tune; the only module that imports ray.tune.

Grid points whose results record exists already (``results_dir``) are skipped, so a sweep can be run again,
on any machine, to fill a table's missing cells.

Each trial is one whole EDPC run: its trial function starts the controller and K individual actors, which
join the trial's placement group. The group is sized exactly (one bundle for the trial function, K for the
individuals): an actor beyond the reserved bundles would wait forever.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

from ray import tune

from edpc_ray.config import (
    ConfigError,
    RunConfig,
    config_from_dict,
    explicit_paths,
    parse_value,
    preset_overrides,
    without_preset,
)
from edpc_ray.results import check_record_matches, existing_record
from edpc_ray.tracking import resolve_tracking_uri

TRIAL_CPUS = 0.01  # the trial function only waits on the controller


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    """``["env.noise_rate=1,2,3,6", "algorithm=edpc,epc"]`` -> {key: [values]}."""
    grid: dict[str, list[Any]] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key or not text:
            raise ConfigError(f"--grid expects key=v1,v2,..., got {item!r}")
        grid[key.strip()] = [parse_value(v, f"--grid {item} (value {v!r})") for v in text.split(",")]
    return grid


def grid_points(grid: dict[str, list[Any]], seeds: int) -> list[dict[str, Any]]:
    keys = list(grid)
    points = []
    for values in itertools.product(*(grid[k] for k in keys)):
        for seed in range(seeds):
            points.append({**dict(zip(keys, values, strict=True)), "seed": seed})
    return points


def trial_name(overrides: dict[str, Any]) -> str:
    return ",".join(f"{k.split('.')[-1]}={v}" for k, v in overrides.items())


def _trial(params: dict[str, Any]) -> None:
    from edpc_ray.main import run_training

    config = config_from_dict(params["base"], params["overrides"])
    summary = run_training(config)
    tune.report({"test_reward": summary["best_test_reward"], "run_id": summary["run_id"]})


def sweep_points(
    config: RunConfig,
    grid: dict[str, list[Any]],
    seeds: int = 1,
    overrides: list[str] | None = None,
    config_path: str | Path | None = None,
) -> list[tuple[dict[str, Any], dict[str, Any], RunConfig]]:
    """Every grid point (x seeds) as (base tree, point overrides, validated config); no Ray needed.

    ``config`` was loaded from ``config_path`` with the ``--set`` items ``overrides``. When the grid sweeps
    ``algorithm``, each point takes its algorithm's preset, except for the fields the file or ``--set`` set
    explicitly: those win over every swept algorithm's preset, exactly as in ``train --set algorithm=...``
    (``--set evolution.population_size=3`` gives the K = 1 baselines K = 3). A combination the explicit
    setting makes invalid (``--set learner.variant=maddpg`` with ``algorithm=edpc``: MLP nets and a curriculum)
    fails here, naming the point; ``run_sweep`` prints every preset value an explicit setting overrides.
    """
    if seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {seeds}")
    base = config.to_dict()
    # Paths a trial sees must not depend on its working directory (Tune runs trials in their own folders).
    base["tracking_uri"] = resolve_tracking_uri(config.tracking_uri)
    if "://" not in config.storage_path:
        base["storage_path"] = str(Path(config.storage_path).resolve())
    if config.results_dir and "://" not in config.results_dir:
        base["results_dir"] = str(Path(config.results_dir).resolve())
    explicit = explicit_paths(config_path, overrides)
    points = []
    for point in grid_points(grid, seeds):
        tree = base
        if "algorithm" in point:  # each algorithm's own preset applies, under what the user set explicitly
            tree = without_preset(base, keep=explicit)
        try:
            point_config = config_from_dict(tree, point)
        except ConfigError as err:
            raise ConfigError(f"sweep point {trial_name(point)}: {err}") from None
        points.append((tree, point, point_config))
    return points


def run_sweep(
    config: RunConfig,
    grid: dict[str, list[Any]],
    seeds: int = 1,
    overrides: list[str] | None = None,
    config_path: str | Path | None = None,
) -> list[dict[str, Any]]:
    """Run every grid point (x seeds) as a Tune trial; returns per trial its name, test reward and MLflow run.

    The points are those of ``sweep_points`` (all validated before any trial starts). A point whose results
    record exists is not run: it is reported with the record's test reward.
    """
    import ray

    configs = sweep_points(config, grid, seeds, overrides, config_path)
    storage_path = configs[0][0]["storage_path"]  # resolved as every trial sees it
    if "algorithm" in grid:
        explicit = explicit_paths(config_path, overrides)
        notes = {n: None for _, point, c in configs for n in preset_overrides(c, explicit - set(point))}
        for note in notes:
            print(f"[sweep] {note}", flush=True)
    skipped = []
    for tree, point, point_config in list(configs):
        record = existing_record(point_config)
        if record is not None:
            print(f"[edpc] sweep: skip {trial_name(point)}: its record exists at {record}", flush=True)
            configs.remove((tree, point, point_config))
            test = check_record_matches(point_config, record)["test"]["reward"]
            skipped.append({"trial": trial_name(point), "test_reward": test, "run_id": f"(record {record.name})"})
    if not configs:
        return sorted(skipped, key=lambda r: r["trial"])
    k = config.evolution.population_size
    total = ray.cluster_resources().get("CPU", 1.0)
    cpus = config.individual.num_cpus or round(min(1.0, (total - TRIAL_CPUS) / k), 2)
    if TRIAL_CPUS + k * cpus > total + 1e-9:
        raise ConfigError(
            f"a trial needs {TRIAL_CPUS + k * cpus:g} CPUs but the cluster has {total:g}; lower individual.num_cpus"
        )
    factory = tune.PlacementGroupFactory([{"CPU": TRIAL_CPUS}] + [{"CPU": cpus}] * k)
    param_space = {"trial": tune.grid_search([
        {"base": tree, "overrides": {**point, "individual.num_cpus": cpus}, "name": trial_name(point)}
        for tree, point, _ in configs
    ])}  # fmt: skip
    tuner = tune.Tuner(
        tune.with_resources(lambda p: _trial(p["trial"]), factory),
        param_space=param_space,
        run_config=tune.RunConfig(name=f"sweep-{config.name}", storage_path=storage_path, verbose=1),
    )  # fmt: skip
    results = tuner.fit()
    out = []
    for result in results:
        if result.error:
            raise RuntimeError(f"trial {result.config['trial']['name']} failed: {result.error}")
        out.append({"trial": result.config["trial"]["name"], **result.metrics})
    return sorted(out + skipped, key=lambda r: r["trial"])
