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
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from edpc_ray.config import ConfigError, RunConfig, load_config
from edpc_ray.storage import Storage, StorageError

if TYPE_CHECKING:
    from edpc_ray.controller import RunSummary

RESOURCE_TIMEOUT_S = 600.0  # how long an attached cluster's autoscaler gets to add the CPUs a run needs


def print_summary(summary: RunSummary) -> None:
    """The run's result beside the random and scripted references measured on the same test games."""
    ref, n, best = summary.reference, summary.n_agents, summary.best_individual
    print(f"\nindividual  chosen on: validation fitness  test reward (noise-free, N={n})")
    for k, test in enumerate(summary.test_rewards):
        fit = summary.selection_fitness[k]
        mark = "  <- chosen" if k == best else ""
        note = "  (excluded: non-finite)" if k in summary.excluded else ""
        print(f"{k:>10}  {fit:>23.2f}  {test:>30.2f}{mark}{note}")
    print(f"{'random':>10}  {'':>23}  {ref['random']:>30.2f}")
    print(f"{'scripted':>10}  {'':>23}  {ref['scripted']:>30.2f}")
    print(
        f"chosen agent set: individual {best} of {summary.best_of} ({n} agents): test "
        f"{summary.best_test_reward:.2f} ± {summary.test_stderr:.2f} (s.e.) per agent and episode, "
        f"{100 * summary.fraction_of_scripted:.0f}% of the way from random to scripted"
    )
    print(f"weights: {summary.weights_artifact or summary.run_dir}")
    print(f"MLflow run: {summary.run_id} at {summary.tracking_uri}")
    from edpc_ray.tracking import ui_link

    link = ui_link(summary.tracking_uri, summary.run_id)
    if link:
        print(f"MLflow UI: {link}")
    print(f"checkpoints: {summary.run_dir}", flush=True)


def cmd_train(args: argparse.Namespace) -> int:
    from edpc_ray import driver
    from edpc_ray.tracking import resolve_tracking_uri

    if args.resume is not None:
        driver.check_run_id(args.resume)
    config = _config_of_run(args) if args.resume and not args.config else load_config(args.config, args.set)
    # before Ray starts: the run id, a missing or corrupt controller.json or stage checkpoint, unwritable storage
    driver.check_storage(config, args.resume, resolve_tracking_uri(config.tracking_uri))
    driver.check_replay_memory(config)
    if driver.skip_recorded(config):
        return 0
    driver.check_before_ray(config)
    started, requested = driver.init_ray(), False
    driver.exit_on_sigterm()
    try:
        requested = driver.wait_for_resources(config, _resource_timeout(args))
        print_summary(driver.run_training(config, resume=args.resume))
    finally:
        if requested:
            driver.release_resources()
        if started:
            driver.shutdown_ray()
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
    from edpc_ray import driver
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
        driver.check_replay_memory(point_config)  # every point validated before Ray starts (a grid typo too)
        driver.check_before_ray(point_config)
    driver.check_before_ray(config)
    started = driver.init_ray()
    try:
        results = run_sweep(
            config, grid, seeds=args.seeds, overrides=args.set, config_path=args.config, resume=args.resume
        )
    finally:
        if started:
            driver.shutdown_ray()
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
        if args.readme:
            from edpc_ray.report import update_readme

            readme = Path(args.readme)
            figures = [os.path.relpath(p, readme.parent) for k, p in written.items() if k != "markdown"]
            try:
                changed = update_readme(readme, args.results, figures)
            except (OSError, ValueError) as err:
                print(f"report: --readme: {err}", file=sys.stderr)
                return 2
            print(f"{readme}: results block {'rewritten' if changed else 'already up to date'}")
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
    from edpc_ray.zero_shot import format_rows, game_for, record_episode, score_agent_set, write_zero_shot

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
    print(f"{args.episodes} episodes per N, {args.rewards} rewards, sigma={game.noise_rate:g}, actions "
          f"{args.actions}, the same games for "
          "the set, random and scripted (mean reward per agent and episode)")  # fmt: skip
    try:
        rows = score_agent_set(
            agents, game, sizes, args.episodes, seed=args.seed, rewards=args.rewards, actions=args.actions
        )
    except ValueError as err:
        raise ConfigError(str(err)) from err
    print(format_rows(rows))
    if args.record:
        print(f"record: {write_zero_shot(args.record, rows, source, k, game.noise_rate, args.rewards, args.actions)}")
    if args.video:
        path, reward = record_episode(agents, game.with_agents(sizes[0]), args.video, seed=args.seed)
        print(f"video: {path} (one episode at N={sizes[0]}, mean true reward {reward:.2f} per agent)")
        if args.run:
            from edpc_ray.tracking import log_file

            print(f"logged to the run: {log_file(uri, args.run, path.resolve(), 'evaluate')}")
    return 0


TRAIN_EXAMPLES = """examples:
  python -m edpc_ray.main train                                    # configs/quickstart.yaml, ~15 min on 2 cores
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
    report.add_argument(
        "--readme",
        nargs="?",
        const="README.md",
        metavar="FILE",
        help="with --results: rewrite FILE's generated results block (default README.md)",
    )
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
    evaluate.add_argument(
        "--actions",
        choices=("sample", "mode"),
        default="sample",
        help="the set's actions: a sample of each policy (as trained) or its most probable one",
    )
    evaluate.add_argument("--seed", type=int, default=0, help="seed of the games and the agents' sampling")
    evaluate.add_argument("--threads", type=int, default=1, help="torch threads")
    evaluate.add_argument("--record", metavar="PATH.json", help="write the rows (report: results/<name>/zero_shot/)")
    evaluate.add_argument("--video", metavar="PATH.gif", help="write an animated GIF of one episode at the first N")
    evaluate.set_defaults(func=cmd_evaluate)
    check = sub.add_parser("check", help="validate a config and take one tiny step (no Ray)")
    common(check)
    check.set_defaults(func=cmd_check)
    return parser


def cli(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not sys.stdout.isatty():  # a file or `ray job logs`: Ray prints its workers' line prefixes without colours
        os.environ.setdefault("RAY_COLOR_PREFIX", "0")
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
