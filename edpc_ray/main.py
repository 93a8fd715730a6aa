"""Command line: ``python -m edpc_ray.main train|sweep|report|check``.

- ``train --config F [--set key=value ...] [--resume RUN_ID]``: one EDPC (or baseline) run. Attaches to the
  cluster in RAY_ADDRESS when set (as under ``ray job submit``), otherwise starts a local Ray.
- ``sweep --config F --grid key=v1,v2 [--grid ...] --seeds S``: a grid of runs with Ray Tune.
- ``report --config F``: the robustness table (noise rate x algorithm, as Table I / II) from the MLflow runs.
- ``check --config F [--set ...]``: validate the config and run one tiny training step without Ray.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from edpc_ray.config import ConfigError, RunConfig, load_config

if TYPE_CHECKING:
    from edpc_ray.storage import Storage


def _init_ray(num_cpus: int | None = None) -> bool:
    """Connect or start Ray; returns whether this call started it (and so must shut it down)."""
    import ray

    if ray.is_initialized():
        return False
    if os.environ.get("RAY_ADDRESS"):
        ray.init()  # under `ray job submit`: connect, no resource arguments
    else:
        ray.init(address="local", num_cpus=num_cpus, include_dashboard=False)
    return True


def check_resources(config: RunConfig) -> None:
    """Fail before any actor starts when the population cannot be placed."""
    import ray

    from edpc_ray.controller import individual_cpus

    total = ray.cluster_resources().get("CPU", 0.0)
    need = individual_cpus(config) * config.evolution.population_size
    if need > total + 1e-9:
        raise ConfigError(
            f"individual.num_cpus x evolution.population_size = {need:g} CPUs, but the cluster has {total:g}; "
            "lower individual.num_cpus (0 = auto split) or the population size"
        )
    if config.individual.device.startswith("cuda") and ray.cluster_resources().get("GPU", 0.0) < 1:
        raise ConfigError("individual.device is cuda but the Ray cluster has no GPU")


def _check_writable(storage: Storage) -> None:
    try:
        storage.check_writable()
    except OSError as err:
        raise ConfigError(f"storage_path: {storage.uri} is not writable ({err})") from err


def _resume_record(storage: Storage, resume: str) -> dict[str, Any]:
    try:
        record = storage.load_json("controller.json")
    except (OSError, ValueError) as err:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise ConfigError(f"--resume {resume}: {storage.uri}/controller.json is unreadable ({err})") from err
    if not (isinstance(record, dict) and isinstance(record.get("finished_stages"), list) and record.get("run_id")):
        raise ConfigError(f"--resume {resume}: {storage.uri}/controller.json is not a run record "
                          "(it needs finished_stages and run_id)")  # fmt: skip
    return record


def check_storage(
    config: RunConfig, resume: str | None = None, tracking_uri: str = ""
) -> tuple[Storage, dict[str, Any] | None]:
    """Fail (ConfigError) before Ray starts and before an MLflow run is made when the checkpoints cannot be
    written or, for ``--resume``, read: the run's ``controller.json`` and each individual's last stage checkpoint.

    Returns the folder the run's checkpoints go under (the experiment's for a new run, the run's own for a resume)
    and, for a resume, the run's record. A resume refused here marks its MLflow run FAILED: it exists, and its
    driver is gone (else it would not be resumed).
    """
    from edpc_ray.storage import Storage

    root = Storage(config.storage_path).child(config.name)
    if not resume:
        _check_writable(root)
        return root, None
    storage = root.child(resume)
    if not storage.exists("controller.json"):
        raise ConfigError(f"--resume {resume}: no checkpoint at {storage.uri}/controller.json")
    try:
        record = _resume_record(storage, resume)
        done = len(record["finished_stages"])
        for k in range(config.evolution.population_size) if done else ():
            name = f"individual_{k}/stage_{done - 1}.pt"
            try:
                storage.load_torch(name)
            except Exception as err:  # torch.load raises RuntimeError, EOFError, pickle errors, ...
                raise ConfigError(f"--resume {resume}: {storage.uri}/{name} is unreadable ({err})") from err
        _check_writable(storage)
    except ConfigError as err:
        if tracking_uri:
            _end_run(tracking_uri, resume, "FAILED", err)
        raise
    return storage, record


def _end_run(tracking_uri: str, run_id: str, status: str, err: BaseException | None = None) -> None:
    """Mark the MLflow run ended; a failure to do so is printed, never raised over the run's own error."""
    from edpc_ray.tracking import finish_run

    try:
        finish_run(tracking_uri, run_id, status, reason=f"{type(err).__name__}: {err}" if err else "")
    except Exception as mark_err:
        print(f"[edpc] warning: could not mark MLflow run {run_id} {status}: {mark_err}", file=sys.stderr, flush=True)


def _exit_on_sigterm() -> None:
    """SIGTERM (``kill``, ``ray job stop``, a pod deletion) exits through the ``finally`` blocks: the MLflow run is
    marked KILLED and a local Ray is shut down (Python's default would end the process on the spot)."""

    def handler(signum: int, frame: Any) -> None:
        raise SystemExit(128 + signum)

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, handler)


def run_training(
    config: RunConfig, *, resume: str | None = None, run_dir: str | None = None
) -> dict[str, Any]:
    """One run on the current Ray cluster (initialise Ray first). Returns the controller's summary.

    Once the MLflow run exists every way out marks it: FINISHED, KILLED (Ctrl-C, SIGTERM) or FAILED.
    """
    import ray

    from edpc_ray.actors import EDPCController
    from edpc_ray.tracking import reopen_run, resolve_tracking_uri, start_run

    tracking_uri = resolve_tracking_uri(config.tracking_uri)
    storage, record = check_storage(config, resume, tracking_uri)
    check_resources(config)
    if record is not None:
        run_id = record["run_id"]
        reopen_run(tracking_uri, run_id)
    else:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        run_name = f"{config.algorithm}-sigma{config.env.noise_rate:g}-seed{config.seed}-{stamp}"
        run_id = start_run(config, tracking_uri, run_name)
        storage = storage.child(run_id)
    try:
        if record is None:
            storage.save_json("config.json", config.to_dict())
        print(f"[edpc] run {run_id}: checkpoints in {storage.uri}; MLflow at {tracking_uri}", flush=True)
        controller = EDPCController.remote(config.to_dict(), storage.uri, run_id, tracking_uri)
        try:
            summary = ray.get(controller.run.remote(resume=bool(resume)))
        finally:
            ray.kill(controller)
    except (KeyboardInterrupt, SystemExit) as err:
        _end_run(tracking_uri, run_id, "KILLED", err)
        raise
    except BaseException as err:
        _end_run(tracking_uri, run_id, "FAILED", err)
        raise
    _end_run(tracking_uri, run_id, "FINISHED")
    summary.update(run_id=run_id, tracking_uri=tracking_uri, run_dir=storage.uri)
    return summary


def print_summary(summary: dict[str, Any]) -> None:
    last_val = summary["validation"][-1] if summary["validation"] else None
    print("\nindividual  last validation fitness  test reward (noise-free)")
    for k, test in enumerate(summary["test_rewards"]):
        val = f"{sum(last_val[k]) / len(last_val[k]):10.2f}" if last_val else "         -"
        mark = "  <- chosen" if k == summary["best_individual"] else ""
        print(f"{k:>10}  {val:>23}  {test:24.2f}{mark}")
    print(f"chosen agent set: individual {summary['best_individual']} ({summary['n_agents']} agents)")
    print(f"weights: {summary.get('weights_artifact', summary['run_dir'])}")
    print(f"MLflow run: {summary['run_id']} at {summary['tracking_uri']}")
    print(f"checkpoints: {summary['run_dir']}", flush=True)


def cmd_train(args: argparse.Namespace) -> int:
    config = _config_of_run(args) if args.resume and not args.config else load_config(args.config, args.set)
    from edpc_ray.tracking import resolve_tracking_uri

    check_storage(config, args.resume, resolve_tracking_uri(config.tracking_uri))  # before Ray starts
    started = _init_ray()
    _exit_on_sigterm()
    try:
        print_summary(run_training(config, resume=args.resume))
    finally:
        if started:
            import ray

            ray.shutdown()
    return 0


def _config_of_run(args: argparse.Namespace) -> RunConfig:
    """The config a run was started with (found by ``name`` and ``storage_path``), with --set on top."""
    from edpc_ray.config import RunConfig, config_from_dict, parse_value
    from edpc_ray.storage import Storage

    sets = dict(item.partition("=")[::2] for item in args.set)
    name, root = sets.get("name", RunConfig.name), sets.get("storage_path", RunConfig.storage_path)
    storage = Storage(str(parse_value(root))).child(str(parse_value(name)), args.resume)
    if not storage.exists("config.json"):
        raise ConfigError(f"--resume {args.resume}: no run at {storage.uri} (set name= and storage_path= of the run)")
    return config_from_dict(storage.load_json("config.json"), {k: parse_value(v) for k, v in sets.items()})


def cmd_sweep(args: argparse.Namespace) -> int:
    from edpc_ray.sweep import parse_grid, run_sweep

    config = load_config(args.config, args.set)
    grid = parse_grid(args.grid)
    started = _init_ray()
    try:
        results = run_sweep(config, grid, seeds=args.seeds, overrides=args.set)
        print("\ntrial                                     test reward  MLflow run")
        for r in results:
            print(f"{r['trial']:<40}  {r['test_reward']:11.2f}  {r['run_id']}")
    finally:
        if started:
            import ray

            ray.shutdown()
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    """Config validation plus one tiny training step of one individual, without Ray (the image healthcheck)."""
    import torch

    from edpc_ray.individual import Individual

    config = load_config(args.config, args.set)
    torch.set_num_threads(1)
    n0 = config.curriculum.stages[0][0]
    ind = Individual(config.env.with_agents(n0), config.learner, config.individual, config.seed)
    report = ind.train(1)
    print(f"ok: {config.algorithm} N={n0} one round of {report.episodes} episodes, "
          f"{report.env_steps_per_s:.0f} env-steps/s")  # fmt: skip
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    """Table I / II from the MLflow store: test reward per noise rate and algorithm, and a plot."""
    from edpc_ray.evaluate import format_table, plot_noise_curves
    from edpc_ray.tracking import finished_runs, resolve_tracking_uri

    config = load_config(args.config, args.set)
    uri = resolve_tracking_uri(config.tracking_uri)
    runs = finished_runs(uri, config.name)
    print(f"experiment {config.name!r} at {uri}: {len(runs)} finished runs")
    print(format_table(runs))
    if runs and args.plot:
        print(f"plot: {plot_noise_curves(runs, Path(args.plot).resolve())}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m edpc_ray.main", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p: argparse.ArgumentParser, config_required: bool = True) -> None:
        p.add_argument("--config", required=config_required, help="YAML file (configs/*.yaml)")
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a field")

    train = sub.add_parser("train", help="one run")
    common(train, config_required=False)
    train.add_argument("--resume", metavar="RUN_ID", help="continue a run at its last finished stage")
    train.set_defaults(func=cmd_train)
    sweep = sub.add_parser("sweep", help="a grid of runs with Ray Tune")
    common(sweep)
    sweep.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2", help="a grid axis")
    sweep.add_argument("--seeds", type=int, default=1, help="seeds 0..S-1 per grid point")
    sweep.set_defaults(func=cmd_sweep)
    report = sub.add_parser("report", help="Table I / II from the MLflow runs of the config's experiment")
    common(report, config_required=False)
    report.add_argument("--plot", default="robustness.png", help="where to write the reward-vs-noise plot")
    report.set_defaults(func=cmd_report)
    check = sub.add_parser("check", help="validate a config and take one tiny step (no Ray)")
    common(check)
    check.set_defaults(func=cmd_check)
    return parser


def cli(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "train" and not args.config and not args.resume:
        args.config = str(Path(__file__).resolve().parent.parent / "configs" / "quickstart.yaml")
        if not Path(args.config).exists():
            args.config = None
    try:
        return args.func(args)
    except ConfigError as err:
        print(f"config error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(cli())
