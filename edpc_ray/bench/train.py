"""``python -m edpc_ray.bench train``: end-to-end ``Individual.train`` throughput at N = 3, 6, 12.

One individual (B games + replay + RA-MADDPG learner, one thread) trains for a few rounds after its warm-up;
reported are env-steps/s (joint steps of one game) and updates/s over the timed rounds, with the learner's
settings as given (default: the run config's learner defaults, warm-up shortened to one batch).

``--project CONFIG`` (a path or a name in ``configs/``, e.g. ``paper``) instead measures the config's own settings at
each of its stage sizes and projects the whole run's wall time per stage and in total (``edpc_ray.bench.project``).
"""

from __future__ import annotations

import argparse
import os
import time
from typing import NamedTuple

import torch

from edpc_ray.bench import machine_header
from edpc_ray.config import IndividualConfig, LearnerConfig
from edpc_ray.envs.food_collection import GameConfig
from edpc_ray.individual import Individual
from edpc_ray.learner import UpdateStats
from edpc_ray.replay import Batch

DEFAULT_AGENTS = (3, 6, 12)


class Row(NamedTuple):
    n_agents: int
    episodes: int
    updates: int
    wall_s: float
    env_steps_per_s: float
    updates_per_s: float
    update_share: float  # fraction of the wall time spent in learner updates


def measure(n_agents: int, rounds: int, learner: LearnerConfig, individual: IndividualConfig) -> Row:
    ind = Individual(GameConfig(n_agents=n_agents, noise_rate=1.0), learner, individual, seed=0)
    b = individual.n_envs
    while len(ind.replay) < max(learner.warmup_transitions, 1):  # warm-up rounds are not timed
        ind.train(b)
    update_time = [0.0]
    update = ind.learner.update

    def timed_update(batch: Batch, actor: bool = True) -> UpdateStats:
        start = time.perf_counter()
        try:
            return update(batch, actor=actor)
        finally:
            update_time[0] += time.perf_counter() - start

    ind.learner.update = timed_update  # type: ignore[method-assign]
    report = ind.train(rounds * b)
    return Row(n_agents, report.episodes, report.updates, report.wall_s, report.env_steps_per_s,
               report.updates_per_s, update_time[0] / report.wall_s)  # fmt: skip


def format_table(rows: list[Row]) -> str:
    lines = [f"{'N':>3} {'episodes':>8} {'updates':>7} {'wall s':>7} {'env-steps/s':>11} {'updates/s':>9} "
             f"{'in updates':>10}"]  # fmt: skip
    for r in rows:
        lines.append(f"{r.n_agents:>3} {r.episodes:>8} {r.updates:>7} {r.wall_s:>7.1f} {r.env_steps_per_s:>11,.0f} "
                     f"{r.updates_per_s:>9.2f} {100 * r.update_share:>9.0f}%")  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m edpc_ray.bench train", description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=list(DEFAULT_AGENTS), help="values of N")
    parser.add_argument("--rounds", type=int, default=2, help="timed rounds of n_envs episodes after warm-up")
    parser.add_argument("--variant", default="ra_maddpg")
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--update-every", type=int, default=100)
    parser.add_argument("--n-envs", type=int, default=32)
    parser.add_argument("--quick", action="store_true", help="smoke run: tiny sizes, seconds")
    parser.add_argument("--project", metavar="CONFIG", help="project CONFIG's whole run (path or configs/ name)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override (with --project)")
    parser.add_argument("--cores", type=int, default=os.cpu_count() or 1, help="cores the run gets (--project)")
    args = parser.parse_args(argv)
    if args.project:
        return _project(args)
    if args.quick:
        args.agents, args.rounds, args.hidden, args.batch, args.n_envs = [2, 3], 1, 16, 32, 4
    if min(args.agents) < 1 or args.rounds < 1:
        parser.error("--agents and --rounds must be >= 1")
    learner = LearnerConfig(variant=args.variant, hidden=args.hidden, batch_size=args.batch,
                            update_every=args.update_every, warmup_transitions=args.batch)  # fmt: skip
    individual = IndividualConfig(n_envs=args.n_envs)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        rows = [measure(n, args.rounds, learner, individual) for n in args.agents]
    finally:
        torch.set_num_threads(threads)
    print(machine_header("train", threads=1))
    print(f"{args.variant}, hidden "
          f"{args.hidden}, batch {args.batch}, update every {args.update_every} transitions, {args.n_envs} games, "
          f"noise sigma 1")  # fmt: skip
    print(format_table(rows))
    return 0


def _project(args: argparse.Namespace) -> int:
    from edpc_ray.bench.project import run_projection

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as each individual actor runs
    try:
        text = run_projection(args.project, args.set, args.rounds, args.cores)
    finally:
        torch.set_num_threads(threads)
    print(machine_header("train --project", threads=1))
    print(text)
    return 0
