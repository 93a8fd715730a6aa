"""Command line: ``python -m edpc_ray.main train|sweep|report|check``.

- ``train --config F [--set key=value ...] [--resume RUN_ID]``: one EDPC (or baseline) run. Attaches to the
  cluster in RAY_ADDRESS when set (as under ``ray job submit``), otherwise starts a local Ray.
- ``sweep --config F --grid key=v1,v2 [--grid ...] --seeds S``: a grid of runs with Ray Tune.
- ``report --config F``: the robustness table (noise rate x algorithm, as Table I / II) from the MLflow runs.
- ``report --results results/<name> [--out DIR]``: Table I, Table II and Fig. 3 from the committed run records
  alone (``results.py``, ``report.py``).
- ``check --config F [--set ...]``: validate the config and run one tiny training step without Ray.
- ``evaluate (--weights F.safetensors | --run RUN_ID) [--agents 3,6,12] [--noise-rate S] [--video F.gif]``: score
  a trained agent set at any N (zero-shot scale-up) against random and scripted agents on the same games.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from edpc_ray.config import ConfigError, RunConfig, load_config
from edpc_ray.storage import Storage, StorageError

RUN_ID = re.compile(r"[A-Za-z0-9_\-][A-Za-z0-9_.\-]*")  # one folder name below storage_path/name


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


def check_replay_memory(config: RunConfig) -> None:
    """Fail before Ray starts when the individuals' replays cannot fit this machine's free memory.

    Checked for a local Ray on the CPU, where all K individuals share this machine; on a cluster or a GPU each
    individual's ``Replay`` checks its own node's memory before it allocates.
    """
    from edpc_ray.replay import check_memory, replay_nbytes

    if os.environ.get("RAY_ADDRESS") or config.individual.device != "cpu":
        return
    cap, k = config.learner.replay_capacity, config.evolution.population_size
    n = max(n for n, _ in config.curriculum.stages)
    per = max(replay_nbytes(cap, m, config.env.with_agents(m).foods) for m, _ in config.curriculum.stages)
    what = f"learner.replay_capacity={cap:,} for {k} individuals (evolution.population_size) of up to {n} agents"
    check_memory(k * per, what)


def check_run_id(resume: str) -> None:
    """``--resume`` names one run folder: not empty, no path separators, not '.' or '..'."""
    if not RUN_ID.fullmatch(resume) or resume.strip(".") == "":
        raise ConfigError(
            f"--resume needs the id of a run (its folder under storage_path/name: letters, digits, '_', '-', '.'), "
            f"got {resume!r}"
        )


def resume_point(config: RunConfig, resume: str) -> tuple[Storage, dict[str, Any]]:
    """The folder and the checked ``controller.json`` record of the run ``--resume`` names."""
    check_run_id(resume)
    storage = Storage(config.storage_path).child(config.name, resume)
    where = storage.uri_of("controller.json")
    if not storage.exists("controller.json"):
        raise ConfigError(f"--resume {resume}: no checkpoint at {where} (set name= and storage_path= of the run)")
    record = storage.load_json("controller.json")
    problem = _record_problem(record, len(config.curriculum.stages))
    if problem:
        raise StorageError(f"{where}: not a controller record: {problem}")
    return storage, record


def _record_problem(record: Any, n_stages: int) -> str | None:
    """What is wrong with a ``controller.json`` record (None if it is one a run can resume from)."""
    if not isinstance(record, dict):
        return f"expected a JSON object, got {type(record).__name__}"
    if not isinstance(record.get("run_id"), str) or not RUN_ID.fullmatch(record["run_id"]):
        return f"run_id must be the run's id, got {record.get('run_id')!r}"
    for key in ("lineage", "validation"):
        if not isinstance(record.get(key), list):
            return f"{key} must be a list, got {record.get(key)!r}"
    done = record.get("finished_stages")
    if not isinstance(done, list) or done != list(range(len(done))) or len(done) > n_stages:
        return f"finished_stages must be [0, 1, ...] for at most {n_stages} stages, got {done!r}"
    return None


def _check_writable(storage: Storage) -> None:
    try:
        storage.check_writable()
    except OSError as err:
        raise ConfigError(f"storage_path: {storage.uri} is not writable ({err})") from err


def check_storage(
    config: RunConfig, resume: str | None = None, tracking_uri: str = ""
) -> tuple[Storage, dict[str, Any] | None]:
    """Fail before Ray starts and before an MLflow run is made when the checkpoints cannot be written or, for
    ``--resume``, read: the run id, the run's ``controller.json`` and each individual's last stage checkpoint.

    Returns the folder the run's checkpoints go under (the experiment's for a new run, the run's own for a resume)
    and, for a resume, the run's record. A resume refused once its run folder is found marks its MLflow run
    FAILED: it exists, and its driver is gone (else it would not be resumed).
    """
    root = Storage(config.storage_path).child(config.name)
    if resume is None:  # "" is refused below, not taken for "no resume"
        _check_writable(root)
        return root, None
    check_run_id(resume)
    storage = root.child(resume)
    if not storage.exists("controller.json"):  # no run folder: nothing to mark
        raise ConfigError(f"--resume {resume}: no checkpoint at {storage.uri_of('controller.json')} "
                          "(set name= and storage_path= of the run)")  # fmt: skip
    try:
        storage, record = resume_point(config, resume)  # read once, its fields checked
        done = len(record["finished_stages"])
        for k in range(config.evolution.population_size) if done else ():
            name = f"individual_{k}/stage_{done - 1}.pt"
            try:
                storage.load_torch(name)
            except Exception as err:  # CheckpointError, and whatever else torch.load raises
                raise ConfigError(f"--resume {resume}: {storage.uri}/{name} is unreadable ({err})") from err
        _check_writable(storage)
    except (ConfigError, StorageError) as err:
        if tracking_uri:  # the folder's name is the MLflow run id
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


RESOURCE_TIMEOUT_S = 600.0  # how long an attached cluster's autoscaler gets to add the CPUs a run needs


def check_before_ray(config: RunConfig) -> None:
    """Mistakes found before Ray starts: CUDA asked for where a local Ray would have none, an unreachable tracking
    server (a short connect timeout instead of MLflow's minutes of retries)."""
    from edpc_ray.tracking import check_tracking_server, resolve_tracking_uri

    if config.individual.device.startswith("cuda") and not os.environ.get("RAY_ADDRESS"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(
                f"individual.device={config.individual.device} but torch sees no CUDA device here (torch "
                f"{torch.__version__}, CUDA build: {torch.version.cuda or 'no'}); use individual.device=cpu, or "
                "submit to a cluster with GPU nodes (RAY_ADDRESS)"
            )
    check_tracking_server(resolve_tracking_uri(config.tracking_uri))


def needed_cpus(config: RunConfig, total: float) -> float:
    """CPUs the population needs on a cluster of ``total`` CPUs: K x individual.num_cpus, or with the auto split
    (0) K x 1 on a cluster that has no CPU yet (a 0-CPU head waiting for its autoscaler), else what fits."""
    k = config.evolution.population_size
    if config.individual.num_cpus > 0:
        return k * config.individual.num_cpus
    return float(k) if total <= 0 else 0.0


def wait_for_resources(config: RunConfig, timeout_s: float, poll_s: float = 5.0) -> bool:
    """On a cluster that can grow (an autoscaler: KubeRay with ``minReplicas: 0``, a 0-CPU head), ask for the
    population's CPUs (``ray.autoscaler.sdk.request_resources``) and wait up to ``timeout_s`` for them to join.

    The request stays until ``release_resources`` (the autoscaler keeps those nodes while it stands). A cluster
    without an autoscaler ends in a ``ConfigError`` after ``timeout_s``; ``timeout_s = 0`` leaves the refusal to
    ``check_resources``. Returns whether a request was made.
    """
    import ray

    total = ray.cluster_resources().get("CPU", 0.0)
    need = needed_cpus(config, total)
    if need <= total + 1e-9 or timeout_s <= 0:
        return False
    from ray.autoscaler.sdk import request_resources

    k = config.evolution.population_size
    share = need / k
    request_resources(bundles=[{"CPU": share}] * k)
    print(f"[edpc] the cluster has {total:g} CPUs, the run needs {need:g} ({k} individuals x {share:g}): asked the "
          f"autoscaler for them, waiting up to {timeout_s:.0f} s", flush=True)  # fmt: skip
    deadline = time.monotonic() + timeout_s
    while True:
        time.sleep(poll_s)
        total = ray.cluster_resources().get("CPU", 0.0)
        if need <= total + 1e-9:
            print(f"[edpc] the cluster has {total:g} CPUs now: starting", flush=True)
            return True
        if time.monotonic() >= deadline:
            raise ConfigError(
                f"the cluster still has {total:g} of the {need:g} CPUs the run needs after {timeout_s:.0f} s of "
                "waiting for an autoscaler; add worker nodes, lower individual.num_cpus or the population size, "
                "or wait longer (--resource-timeout)"
            )
        print(f"[edpc] waiting for CPUs: {total:g} of {need:g}, "
              f"{max(0.0, deadline - time.monotonic()):.0f} s left", flush=True)  # fmt: skip


def release_resources() -> None:
    """Withdraw this driver's standing autoscaler request (a no-op where none was made)."""
    import ray
    from ray.autoscaler.sdk import request_resources

    if ray.is_initialized():
        request_resources(bundles=[])


def run_training(
    config: RunConfig,
    *,
    resume: str | None = None,
    run_dir: str | None = None,
    tags: dict[str, str] | None = None,
    on_start: Callable[[str, str], None] | None = None,
) -> dict[str, Any]:
    """One run on the current Ray cluster (initialise Ray first). Returns the controller's summary.

    Once the MLflow run exists every way out marks it: FINISHED, KILLED (Ctrl-C, SIGTERM) or FAILED. ``tags``: more
    MLflow tags of a new run (a sweep's child run); ``on_start(run_id, storage_uri)`` is called once the run exists,
    before training (a Tune trial watches the checkpoints there).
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
        run_id = start_run(config, tracking_uri, run_name, tags)
        storage = storage.child(run_id)
    try:
        if record is None:
            storage.save_json("config.json", config.to_dict())
        print(f"[edpc] run {run_id}: checkpoints in {storage.uri}; MLflow at {tracking_uri}", flush=True)
        if on_start is not None:
            on_start(run_id, storage.uri)
        controller = EDPCController.remote(config.to_dict(), storage.uri, run_id, tracking_uri)
        try:
            summary = ray.get(controller.run.remote(resume=record is not None))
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
    record_result(config, summary)
    return summary


def record_result(config: RunConfig, summary: dict[str, Any]) -> None:
    """After a successful run: its results record (``results_dir``; off when empty), named in the summary."""
    from edpc_ray.results import write_record

    path = write_record(config, summary)
    if path is not None:
        summary["record"] = str(path)
        print(f"[edpc] results record: {path}", flush=True)


def skip_recorded(config: RunConfig) -> bool:
    """Whether this run's results record exists already (then the run is skipped, and this says so); a record
    made with other settings is a ``ConfigError``."""
    from edpc_ray.results import check_record_matches, existing_record

    path = existing_record(config)
    if path is not None:
        check_record_matches(config, path)
        print(f"[edpc] skip {config.algorithm} sigma={config.env.noise_rate:g} seed={config.seed}: its record "
              f"exists at {path} (delete it to run again)", flush=True)  # fmt: skip
    return path is not None


def print_summary(summary: dict[str, Any]) -> None:
    """The run's result beside the random and scripted references measured on the same test games."""
    ref, n = summary["reference"], summary["n_agents"]
    print(f"\nindividual  chosen on: validation fitness  test reward (noise-free, N={n})")
    for k, test in enumerate(summary["test_rewards"]):
        fit = summary["selection_fitness"][k]
        mark = "  <- chosen" if k == summary["best_individual"] else ""
        note = "  (excluded: non-finite)" if k in summary["excluded"] else ""
        print(f"{k:>10}  {fit:>23.2f}  {test:>30.2f}{mark}{note}")
    print(f"{'random':>10}  {'':>23}  {ref['random']:>30.2f}")
    print(f"{'scripted':>10}  {'':>23}  {ref['scripted']:>30.2f}")
    print(
        f"chosen agent set: individual {summary['best_individual']} of {summary['best_of']} ({n} agents): test "
        f"{summary['best_test_reward']:.2f} ± {summary['test_stderr']:.2f} (s.e.) per agent and episode, "
        f"{100 * summary['fraction_of_scripted']:.0f}% of the way from random to scripted"
    )
    print(f"weights: {summary.get('weights_artifact', summary['run_dir'])}")
    print(f"MLflow run: {summary['run_id']} at {summary['tracking_uri']}")
    from edpc_ray.tracking import ui_link

    link = ui_link(summary["tracking_uri"], summary["run_id"])
    if link:
        print(f"MLflow UI: {link}")
    print(f"checkpoints: {summary['run_dir']}", flush=True)


def cmd_train(args: argparse.Namespace) -> int:
    if args.resume is not None:
        check_run_id(args.resume)
    config = _config_of_run(args) if args.resume and not args.config else load_config(args.config, args.set)
    from edpc_ray.tracking import resolve_tracking_uri

    # before Ray starts: the run id, a missing or corrupt controller.json or stage checkpoint, unwritable storage
    check_storage(config, args.resume, resolve_tracking_uri(config.tracking_uri))
    check_replay_memory(config)
    if skip_recorded(config):
        return 0
    check_before_ray(config)
    started, requested = _init_ray(), False
    _exit_on_sigterm()
    try:
        requested = wait_for_resources(config, _resource_timeout(args))
        print_summary(run_training(config, resume=args.resume))
    finally:
        if requested:
            release_resources()
        if started:
            import ray

            ray.shutdown()
    return 0


def _resource_timeout(args: argparse.Namespace) -> float:
    """--resource-timeout, else RESOURCE_TIMEOUT_S on a cluster attached through RAY_ADDRESS (it may have an
    autoscaler) and 0 on a local Ray (it cannot grow: refused at once)."""
    if args.resource_timeout is not None:
        return args.resource_timeout
    return RESOURCE_TIMEOUT_S if os.environ.get("RAY_ADDRESS") else 0.0


def _config_of_run(args: argparse.Namespace) -> RunConfig:
    """The config a run was started with (found by ``name`` and ``storage_path``), with --set on top."""
    from edpc_ray.config import config_from_dict, parse_overrides

    sets = parse_overrides(args.set)
    defaults = RunConfig()
    name, root = sets.get("name", defaults.name), sets.get("storage_path", defaults.storage_path)
    if not isinstance(name, str) or name.strip(".") == "" or not isinstance(root, str):
        raise ConfigError(f"--resume {args.resume}: name= and storage_path= must be strings, got {name!r}, {root!r}")
    storage = Storage(root).child(name, args.resume)
    if not storage.exists("config.json"):
        raise ConfigError(f"--resume {args.resume}: no run at {storage.uri} (set name= and storage_path= of the run)")
    tree = storage.load_json("config.json")
    where = storage.uri_of("config.json")
    if not isinstance(tree, dict):
        raise StorageError(f"{where}: expected the run's config (a JSON object), got {type(tree).__name__}")
    try:
        config_from_dict(tree)
    except ConfigError as err:
        raise ConfigError(f"{where}: {err}") from None
    return config_from_dict(tree, sets)


def cmd_sweep(args: argparse.Namespace) -> int:
    """The grid's trials and their results; exit status 1 when a trial failed (every trial is still listed)."""
    from edpc_ray.sweep import check_resumable, parse_grid, resolved_base, run_sweep, sweep_points

    grid = parse_grid(args.grid)  # over algorithm, the base's explicit settings win over each preset (sweep.py)
    config = load_config(args.config, args.set, check_preset="algorithm" not in grid and not args.resume)
    if not grid and not args.resume:
        raise ConfigError("sweep needs at least one --grid KEY=V1,V2 (or --resume SWEEP_ID)")
    if args.seeds < 1:
        raise ConfigError(f"--seeds must be >= 1, got {args.seeds}")
    if args.resume:
        check_resumable(resolved_base(config), args.resume)
    for _, _, point_config in sweep_points(config, grid, args.seeds, args.set, args.config):
        check_replay_memory(point_config)  # every point validated before Ray starts (a grid typo too)
        check_before_ray(point_config)
    check_before_ray(config)
    started = _init_ray()
    try:
        results = run_sweep(
            config, grid, seeds=args.seeds, overrides=args.set, config_path=args.config, resume=args.resume
        )
    finally:
        if started:
            import ray

            ray.shutdown()
    print(f"\n{'trial':<40}  {'test reward':>11}  {'stages':>6}  MLflow run")
    for r in results:
        stages = r.get("finished_stages", "-")
        print(f"{r['trial']:<40}  {r['test_reward']:11.2f}  {stages:>6}  {r['run_id']}")
    failed = [r for r in results if "error" in r]
    for r in failed:
        print(f"FAILED {r['trial']}: {r['error']}")
    if results and results[0]["sweep"]:
        sweep = results[0]["sweep"]
        print(f"sweep {sweep}: MLflow parent run {results[0]['parent_run_id']}; table and plot: report --config "
              f"{args.config} --sweep {sweep}" + (f"; continue: sweep --config {args.config} --resume {sweep}"
                                                 if failed else ""))  # fmt: skip
    return 1 if failed else 0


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


def check_store_exists(uri: str, configured: str = "") -> None:
    """Refuse a sqlite store whose file does not exist: reading it would create an empty database."""
    if not uri.startswith("sqlite:///"):
        return
    path = Path(uri[len("sqlite:///") :].split("?", 1)[0])
    if not path.is_file():
        source = (
            f"tracking_uri={configured}" if configured
            else f"MLFLOW_TRACKING_URI={os.environ['MLFLOW_TRACKING_URI']}" if os.environ.get("MLFLOW_TRACKING_URI")
            else f"the default for the working directory {Path.cwd()}"
        )  # fmt: skip
        raise ConfigError(
            f"tracking_uri: the MLflow database {path} does not exist ({source}); "
            "set tracking_uri (or MLFLOW_TRACKING_URI) to the store the runs wrote"
        )


def cmd_report(args: argparse.Namespace) -> int:
    """Table I / II from the MLflow store (``--config``) or from the run records (``--results``), and plots."""
    if args.results:
        from edpc_ray.report import render_report

        out = Path(args.out) if args.out else Path(args.results) / "report"
        try:
            written = render_report(args.results, out, window=args.window)
        except FileNotFoundError as err:
            print(f"report: {err}", file=sys.stderr)
            return 2
        print(written["markdown"].read_text(), end="")
        print("\nwrote: " + ", ".join(str(p) for p in written.values()))
        return 0
    from edpc_ray.evaluate import format_table, plot_noise_curves
    from edpc_ray.tracking import finished_runs, resolve_tracking_uri

    config = load_config(args.config, args.set)
    uri = resolve_tracking_uri(config.tracking_uri)
    check_store_exists(uri, config.tracking_uri)
    parent = None
    if args.sweep:
        from edpc_ray.tracking import find_sweep_run

        parent = find_sweep_run(uri, config.name, args.sweep)
        if parent is None:
            raise ConfigError(f"--sweep {args.sweep}: no such sweep in experiment {config.name!r} at {uri}")
    runs = finished_runs(uri, config.name, sweep=args.sweep)
    scope = f"sweep {args.sweep} of experiment {config.name!r}" if args.sweep else f"experiment {config.name!r}"
    print(f"{scope} at {uri}: {len(runs)} finished runs")
    print(format_table(runs))
    if runs and args.plot:
        plot = plot_noise_curves(runs, Path(args.plot).resolve())
        print(f"plot: {plot}")
        if parent is not None:
            from edpc_ray.tracking import log_file

            print(f"logged to the sweep's run: {log_file(uri, parent, plot, 'report')}")
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    """A saved agent set (file or MLflow run) at each N of --agents, with random and scripted on the same games."""
    import tempfile

    import torch

    from edpc_ray.config import config_from_dict, parse_overrides
    from edpc_ray.policy import load_agent_set, network_of
    from edpc_ray.zero_shot import format_rows, game_for, record_episode, score_agent_set

    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        if args.run:
            from edpc_ray.tracking import download_agent_set, resolve_tracking_uri

            uri = resolve_tracking_uri(load_config(args.config, args.set).tracking_uri)
            try:
                tree, weights = download_agent_set(uri, args.run, Path(tmp))
            except ValueError as err:
                raise ConfigError(f"--run {args.run}: {err}") from err
            config, source = config_from_dict(tree, parse_overrides(args.set)), f"MLflow run {args.run}"
        else:
            config, weights, source = load_config(args.config, args.set), Path(args.weights), args.weights
        try:
            agents = load_agent_set(weights)
        except (OSError, ValueError) as err:
            raise ConfigError(f"--weights {args.weights}: {err}") from err
    k = len(agents)
    variant, hidden = network_of(agents)
    try:
        sizes = [int(n) for n in args.agents.split(",")] if args.agents else [k, 2 * k, 4 * k]
    except ValueError as err:
        raise ConfigError(f"--agents must be comma-separated integers, got {args.agents!r}") from err
    game = game_for(config.env, args.noise_rate)
    print(f"{k}-agent set ({variant}, hidden {hidden}) from {source}; game agent i is played by set agent i mod {k}")
    foods = "L = N" if game.n_foods is None else f"L = {game.n_foods}"
    print(f"game: {foods} foods, {game.episode_length} steps, collision penalty {game.collision_penalty!r}, "
          f"occupancy bonus {game.occupancy_bonus}")  # fmt: skip
    print(f"{args.episodes} episodes per N, {args.rewards} rewards, sigma={game.noise_rate:g}, the same games for "
          "the set, random and scripted (mean reward per agent and episode)")  # fmt: skip
    try:
        rows = score_agent_set(agents, game, sizes, args.episodes, seed=args.seed, rewards=args.rewards)
    except ValueError as err:
        raise ConfigError(str(err)) from err
    print(format_rows(rows))
    if args.video:
        path, reward = record_episode(agents, game.with_agents(sizes[0]), args.video, seed=args.seed)
        print(f"video: {path} (one episode at N={sizes[0]}, mean true reward {reward:.2f} per agent)")
        if args.run:
            from edpc_ray.tracking import log_file

            print(f"logged to the run: {log_file(uri, args.run, path.resolve(), 'evaluate')}")
    return 0


TRAIN_EXAMPLES = """examples:
  python -m edpc_ray.main train                                    # configs/quickstart.yaml, a few minutes
  python -m edpc_ray.main train --config configs/smoke.yaml        # seconds per stage
  python -m edpc_ray.main train --config configs/paper.yaml --set env.noise_rate=3 --set seed=1
  python -m edpc_ray.main train --config configs/maddpg.yaml --set individual.device=cuda
  python -m edpc_ray.main train --resume RUN_ID --set name=paper   # continue after the last finished stage"""
SWEEP_EXAMPLES = """examples:
  python -m edpc_ray.main sweep --config configs/smoke.yaml --grid env.noise_rate=0,3 --grid algorithm=edpc,maddpg
  python -m edpc_ray.main sweep --config configs/paper.yaml --grid env.noise_rate=0,1,3,6 --seeds 3
  python -m edpc_ray.main report --config configs/smoke.yaml --sweep SWEEP_ID    # that sweep's table and plot"""


def _fields_epilog(examples: str) -> str:
    from edpc_ray.config import describe_fields

    return (
        f"{examples}\n\nconfig fields (--set KEY=VALUE; a YAML file holds only what differs from these defaults; "
        "algorithm's preset sets learner.variant, evolution.* and curriculum.enabled: restate, do not contradict):\n"
        + "\n".join(describe_fields())
    )


def resource_timeout(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--resource-timeout", type=float, metavar="S", help="seconds to wait for an autoscaler to add the CPUs a "
        f"run needs (default: {RESOURCE_TIMEOUT_S:g} on a cluster in RAY_ADDRESS, 0 = refuse at once on a local Ray)",
    )  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m edpc_ray.main", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p: argparse.ArgumentParser, config_required: bool = True) -> None:
        p.add_argument("--config", required=config_required, help="YAML file (configs/*.yaml)")
        p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a field")

    train = sub.add_parser(
        "train", help="one run", description="One EDPC (or baseline) run on a local Ray or the cluster in "
        "RAY_ADDRESS. Without --config: configs/quickstart.yaml.", epilog=_fields_epilog(TRAIN_EXAMPLES),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    common(train, config_required=False)
    train.add_argument("--resume", metavar="RUN_ID", help="continue a run at its last finished stage")
    resource_timeout(train)
    train.set_defaults(func=cmd_train)
    sweep = sub.add_parser(
        "sweep", help="a grid of runs with Ray Tune", description="A grid of runs (each a Tune trial and an MLflow "
        "child run of the sweep's parent run); points with a results record are skipped.",
        epilog=_fields_epilog(SWEEP_EXAMPLES), formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    common(sweep)
    sweep.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2", help="a grid axis")
    sweep.add_argument("--seeds", type=int, default=1, help="seeds 0..S-1 per grid point")
    sweep.add_argument("--resume", metavar="SWEEP_ID", help="continue a stopped sweep (Tuner.restore)")
    resource_timeout(sweep)
    sweep.set_defaults(func=cmd_sweep)
    report = sub.add_parser("report", help="Table I / II (and Fig. 3) from MLflow runs or from run records")
    common(report, config_required=False)
    report.add_argument("--plot", default="robustness.png", help="where to write the reward-vs-noise plot")
    report.add_argument("--sweep", metavar="SWEEP_ID", help="only that sweep's runs; the plot goes to its MLflow run")
    report.add_argument("--results", metavar="DIR", help="render from the run records in DIR (results/<name>)")
    report.add_argument("--out", metavar="DIR", help="with --results: output folder (default DIR/report)")
    report.add_argument("--window", type=int, default=1000, help="Fig. 3 moving average, episodes (paper: 1e3)")
    report.set_defaults(func=cmd_report)
    evaluate = sub.add_parser(
        "evaluate",
        help="score a trained agent set at any N against random and scripted (no Ray)",
        description="Score a saved agent set at each N against random and scripted agents on the same games.\n"
        "Zero-shot scale-up: the set is tiled, game agent i is played by set agent i mod K.\n"
        "The game's other options: the run's config with --set on top (--run), or --config / --set (--weights).",
        epilog="examples:\n  python -m edpc_ray.main evaluate --weights best_agents.safetensors --agents 3,6,12\n"
        "  python -m edpc_ray.main evaluate --run RUN_ID --agents 12,24,48 --noise-rate 3 --video episode.gif",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    common(evaluate, config_required=False)
    source = evaluate.add_mutually_exclusive_group(required=True)
    source.add_argument("--weights", help="a safetensors agent set (model/best_agents.safetensors of a run)")
    source.add_argument("--run", metavar="RUN_ID", help="an MLflow run: its agent set and config")
    evaluate.add_argument("--agents", metavar="N1,N2", help="game sizes (default: K, 2K, 4K for a K-agent set)")
    evaluate.add_argument("--noise-rate", type=float, help="sigma of the games (default: the config's)")
    evaluate.add_argument("--episodes", type=int, default=1000, help="episodes per N and policy")
    evaluate.add_argument("--rewards", choices=("true", "noisy"), default="true", help="score true r or received")
    evaluate.add_argument("--seed", type=int, default=0, help="seed of the games and the agents' sampling")
    evaluate.add_argument("--threads", type=int, default=1, help="torch threads")
    evaluate.add_argument("--video", metavar="PATH.gif", help="write an animated GIF of one episode at the first N")
    evaluate.set_defaults(func=cmd_evaluate)
    check = sub.add_parser("check", help="validate a config and take one tiny step (no Ray)")
    common(check)
    check.set_defaults(func=cmd_check)
    return parser


def cli(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command == "train" and not args.config and args.resume is None:
        args.config = str(Path(__file__).resolve().parent.parent / "configs" / "quickstart.yaml")
        if not Path(args.config).exists():
            args.config = None
    try:
        return args.func(args)
    except ConfigError as err:
        print(f"config error: {err}", file=sys.stderr)
        return 2
    except StorageError as err:
        print(f"storage error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(cli())
