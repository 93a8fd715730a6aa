"""``python -m edpc_ray.bench learn``: learning curves from scratch against the random and scripted policies.

One ``Individual`` alone (B games + replay + learner, one thread) trains from scratch at each N and sigma; after
every chunk of episodes its policy is validated on the same fixed noise-free games (true reward), and the random
and scripted policies are scored on those games in the same run. A score is read as the fraction of the way from
random to scripted: 0 = random, 1 = scripted. Reported per cell: updates and training seconds (validation
excluded) to first reach 50 % and 80 %, the best fraction and where, and the final fraction (mean of the last
``FINAL_CHECKS`` validations) after the budget of updates. Two heuristics scored on the same games place the learned
fraction: every agent to its nearest food ("nearest", no coordination: what the per-agent distance term alone asks for)
and every agent to the food it is the closest agent to ("claimed", decentralised coordination that a policy with
``food_relations`` can express); see ``edpc_ray.policies``. Each check also prints the policy's mean action entropy on
the validation games' first states and its dead actions there ((agent, action) pairs of mean probability below 1 %): an
action the actor drove to ~0 early gets no gradient back (``results/learn/README.md``), and the fraction of the policy
played deterministically ("mode": each agent's most probable action, one-hot; the scores above sample the policy, as
MADDPG trains and evaluates), whose best the tables add, and its idle agents: agents that end fewer than 10 % of those
games (played by the mode) on a food. An idle agent is the failure of the seeds that stall (``results/learn/README.md``,
"What a stalled seed does"): one agent that never learned while the others hold their foods. The learner's idle-agent
repair (``idle_repair_every``, on by default) copies the set's best agent over such an agent; each copy is printed and
the table counts them.

The seed moves a run by more than most settings do, so ``--seeds 0 1 2 3`` trains every cell once per seed
(``--jobs`` processes at a time, one thread each) and ends with a summary per cell: the mean and standard error
over seeds of the best and the final fraction, and how many seeds met the target.
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from typing import NamedTuple

import numpy as np
import torch

from edpc_ray.bench import machine_header
from edpc_ray.config import IndividualConfig, LearnerConfig
from edpc_ray.envs.food_collection import FoodCollection, GameConfig
from edpc_ray.individual import Individual, idle_agents
from edpc_ray.learner import resolve_dtype

DEFAULT_AGENTS, DEFAULT_SIGMAS = (3, 6), (0.0, 3.0)
# per N, about the paper's stage lengths (25,000 / 12,500 updates): with a replay that holds them (the default
# since 2026-12-24) the runs of today's defaults are at their best at 11,500-18,700 (N = 3) and 6,540-9,740 (N = 6)
# updates and hold it to the end (runs G2, E3, E5); 8,000 / 6,000 before, where N = 6 was still rising
DEFAULT_UPDATES = {3: 20000, 6: 12000}
THRESHOLDS = (0.5, 0.8)
FINAL_CHECKS = 3  # the final fraction is the mean of the last this many validations
VALIDATION_SEED = 12345  # the fixed noise-free games every validation plays
DEAD_ACTION_P = 0.01  # an (agent, action) pair below this mean probability counts as dead
TARGETS = {3: 0.8, 6: 0.7}  # issue 9: best fraction, with final >= 95 % of best


def mode_validation(ind: Individual, episodes: int) -> tuple[float, np.ndarray]:
    """The policy played by its mode on the fixed validation games: its score (mean per-agent true episode reward,
    as ``ind.validate(episodes, "true", "mode", VALIDATION_SEED)`` computes it) and each agent's share of the games
    that it ends on a food, (N,) (``Individual.ends_on_food``): one rollout for both."""
    played = ind.play(episodes, "mode", VALIDATION_SEED)
    return float(played.true_reward.mean(0).mean()), played.on_food.mean(0)


def fraction_of(score: float, random: float, scripted: float) -> float:
    """How far ``score`` is from the random policy's towards the scripted one's: 0 = random, 1 = scripted."""
    return (score - random) / (scripted - random)


class Check(NamedTuple):
    updates: int
    train_s: float  # training seconds so far (validation excluded)
    score: float  # mean per-agent true episode reward
    fraction: float  # (score - random) / (scripted - random)
    entropy: float = float("nan")  # the policy's mean action entropy (nats) on the validation games' first states
    dead_actions: int = 0  # (agent, action) pairs of mean probability < DEAD_ACTION_P there
    mode: float = float("nan")  # the fraction of the policy played by its most probable action (no sampling)
    idle_agents: int = -1  # agents ending < IDLE_ON_FOOD of the mode policy's validation games on a food (-1: n/a)
    repairs: int = 0  # idle agents copied over so far (``learner.idle_repair_every``)


class Cell(NamedTuple):
    n_agents: int
    sigma: float
    random: float
    scripted: float
    checks: tuple[Check, ...]
    nearest: float = float("nan")  # the heuristics' scores on the same games
    claimed: float = float("nan")

    def fraction(self, score: float) -> float:
        return fraction_of(score, self.random, self.scripted)

    def first(self, fraction: float) -> Check | None:
        return next((c for c in self.checks if c.fraction >= fraction), None)

    @property
    def best(self) -> Check:
        return max(self.checks, key=lambda c: c.fraction)

    @property
    def best_mode(self) -> float:
        """The best fraction of the policy played deterministically (``Check.mode``) over the checks."""
        return max((c.mode for c in self.checks), default=float("nan"))

    @property
    def final(self) -> float:
        tail = self.checks[-FINAL_CHECKS:]
        return sum(c.fraction for c in tail) / len(tail)


def learning_curve(
    n_agents: int, sigma: float, learner: LearnerConfig, updates: int, *, n_envs: int = 32,
    chunk_episodes: int = 640, validation_episodes: int = 256, seed: int = 0, log: bool = True, prefix: str = "",
) -> Cell:  # fmt: skip
    """Train one individual from scratch for ``updates`` updates, validating after every chunk."""
    ind = Individual(GameConfig(n_agents=n_agents, noise_rate=sigma), learner, IndividualConfig(n_envs=n_envs),
                     seed=seed)  # fmt: skip

    def score(policy: str) -> float:
        return float(ind.validate(validation_episodes, rewards="true", policy=policy, seed=VALIDATION_SEED).mean())

    random, scripted = score("random"), score("scripted")
    nearest, claimed = score("nearest"), score("claimed")
    if log:
        near, claim = (fraction_of(x, random, scripted) for x in (nearest, claimed))
        print(f"    {prefix}N={n_agents} sigma={sigma:g}: random {random:.1f}, scripted {scripted:.1f}; heuristics "
              f"(fraction of the way): nearest food {near:.2f}, claimed food {claim:.2f}", flush=True)  # fmt: skip
    first_obs = FoodCollection(ind.game, validation_episodes, seed=VALIDATION_SEED, device=ind.device,
                               check=False).reset()  # fmt: skip
    checks: list[Check] = []
    train_s = 0.0
    repairs = 0
    while ind.updates < updates:
        start = time.perf_counter()
        report = ind.train(chunk_episodes)
        train_s += time.perf_counter() - start
        repairs += len(report.repairs)
        if log:
            for at, dst, src in report.repairs:
                print(f"    {prefix}N={n_agents} sigma={sigma:g}: {at:>6} updates  idle agent {dst} <- copy of "
                      f"agent {src}", flush=True)  # fmt: skip
        s = score("learned")
        mode, on_food = mode_validation(ind, validation_episodes)
        entropy, probs = ind.learner.action_distribution(first_obs)
        idle = len(idle_agents(on_food))
        check = Check(ind.updates, train_s, s, fraction_of(s, random, scripted), entropy.mean().item(),
                      int((probs < DEAD_ACTION_P).sum()), fraction_of(mode, random, scripted), idle,
                      repairs)  # fmt: skip
        checks.append(check)
        if log:
            print(f"    {prefix}N={n_agents} sigma={sigma:g}: {ind.updates:>6} updates {train_s:>7.1f} s  "
                  f"score {s:>6.1f}  fraction {check.fraction:>5.2f}  entropy {check.entropy:.2f}  dead actions "
                  f"{check.dead_actions}/{probs.numel()}  mode {check.mode:>5.2f}  idle agents {idle}/{n_agents}"
                  f"{_beta(ind)}", flush=True)  # fmt: skip
    return Cell(n_agents, sigma, random, scripted, tuple(checks), nearest, claimed)


def _beta(ind: Individual) -> str:
    """The agents' mean entropy weight, where the learner has one (``entropy_bonus``)."""
    return f"  beta {ind.learner.entropy_beta.mean().item():.3g}" if ind.learner.config.entropy_bonus else ""


def _reach(check: Check | None) -> str:
    return f"{check.updates:>6} {check.train_s:>7.0f}" if check else f"{'-':>6} {'-':>7}"


def format_table(cells: list[Cell]) -> str:
    lines = [f"{'N':>3} {'sigma':>5} {'random':>6} {'script':>6} {'upd@50%':>7} {'s@50%':>6} {'upd@80%':>7} "
             f"{'s@80%':>6} {'best':>5} {'at upd':>6} {'final':>5} {'fin/best':>8} {'updates':>7} "
             f"{'target':>6} {'nearest':>7} {'claimed':>7} {'mode':>5} {'idle':>4} {'repairs':>7}"]  # fmt: skip
    for c in cells:
        best, hit = c.best, meets_target(c)
        met = "-" if hit is None else ("met" if hit else "MISSED")
        lines.append(
            f"{c.n_agents:>3} {c.sigma:>5g} {c.random:>6.1f} {c.scripted:>6.1f} {_reach(c.first(0.5))} "
            f"{_reach(c.first(0.8))} {best.fraction:>5.2f} {best.updates:>6} {c.final:>5.2f} "
            f"{c.final / best.fraction if best.fraction > 0 else float('nan'):>8.2f} {c.checks[-1].updates:>7} "
            f"{met:>6} {c.fraction(c.nearest):>7.2f} {c.fraction(c.claimed):>7.2f} {c.best_mode:>5.2f} "
            f"{c.checks[-1].idle_agents:>4} {c.checks[-1].repairs:>7}"
        )
    return "\n".join(lines)


def meets_target(cell: Cell) -> bool | None:
    """Issue 9's target for the cell's N (None where there is none): best >= TARGETS[N], final >= 95 % of it."""
    target = TARGETS.get(cell.n_agents)
    if target is None:
        return None
    best = cell.best.fraction
    return best >= target and cell.final >= 0.95 * best


def mean_and_error(values: list[float]) -> tuple[float, float]:
    """Mean and standard error of the mean (nan error for a single value)."""
    mean = sum(values) / len(values)
    if len(values) < 2:
        return mean, float("nan")
    var = sum((v - mean) ** 2 for v in values) / (len(values) - 1)
    return mean, math.sqrt(var / len(values))


def format_summary(runs: dict[int, list[Cell]]) -> str:
    """Per (N, sigma) over the seeds of ``runs`` (seed -> its cells): best and final fraction, mean +- s.e., each
    seed's best / final, the seeds that met the target, and the best of the policy played by its mode."""
    lines = [f"{'N':>3} {'sigma':>5} {'seeds':>5} {'best':>11} {'final':>11} {'met':>5} {'mode best':>11}  "
             "per seed (best / final)"]  # fmt: skip
    keys = sorted({(c.n_agents, c.sigma) for cells in runs.values() for c in cells})
    for n, sigma in keys:
        cells = {seed: c for seed, cs in sorted(runs.items()) for c in cs if (c.n_agents, c.sigma) == (n, sigma)}
        best = mean_and_error([c.best.fraction for c in cells.values()])
        final = mean_and_error([c.final for c in cells.values()])
        met = [meets_target(c) for c in cells.values()]
        mode = mean_and_error([c.best_mode for c in cells.values()])
        per_seed = ", ".join(f"s{seed} {c.best.fraction:.2f} / {c.final:.2f}" for seed, c in cells.items())
        lines.append(f"{n:>3} {sigma:>5g} {len(cells):>5} {best[0]:>5.2f} ± {best[1]:<4.2f} {final[0]:>5.2f} ± "
                     f"{final[1]:<4.2f} {sum(bool(m) for m in met):>2}/{len(met):<2} {mode[0]:>5.2f} ± "
                     f"{mode[1]:<4.2f}  {per_seed}")  # fmt: skip
    return "\n".join(lines)


def with_decay(learner: LearnerConfig, budget: int, overrides: dict[str, object]) -> LearnerConfig:
    """The learner a cell trains with: unless ``--set`` chose a schedule, the learning rates decay over the second
    half of the cell's ``budget`` of updates (as a stage's schedule does over the stage)."""
    if "lr_decay_updates" in overrides:
        return learner
    start = budget // 2
    return learner.model_copy(update={"lr_decay_start": start, "lr_decay_updates": budget - start})


def parse_overrides(items: list[str]) -> dict[str, object]:
    """``name=value`` pairs for LearnerConfig fields, each value cast to the field's default's type."""
    defaults = LearnerConfig()
    names = set(LearnerConfig.model_fields)
    out: dict[str, object] = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or name not in names:
            raise ValueError(f"--set wants learner field=value with a field of {sorted(names)}, got {item!r}")
        kind = type(getattr(defaults, name))
        out[name] = (text.lower() in ("1", "true", "yes")) if kind is bool else kind(text)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m edpc_ray.bench learn", description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=list(DEFAULT_AGENTS), help="values of N")
    parser.add_argument("--sigmas", type=float, nargs="+", default=list(DEFAULT_SIGMAS), help="reward noise")
    budgets = ", ".join(f"{u:,} at N = {n}" for n, u in DEFAULT_UPDATES.items())
    parser.add_argument("--updates", type=int, default=0,
                        help=f"update budget per cell (0: {budgets}, 6,000 at other N)")  # fmt: skip
    parser.add_argument("--chunk", type=int, default=640, help="training episodes between validations")
    parser.add_argument("--validation", type=int, default=256, help="episodes per validation")
    parser.add_argument("--envs", type=int, default=32, help="parallel games")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--seeds", type=int, nargs="+", help="train every cell once per seed; ends with a summary")
    parser.add_argument("--jobs", type=int, default=1, help="with --seeds: seeds trained at a time (processes)")
    parser.add_argument("--set", nargs="+", action="extend", default=[], metavar="FIELD=VALUE",
                        help="learner overrides (several after one --set, or --set repeated)")  # fmt: skip
    parser.add_argument("--quick", action="store_true", help="smoke run: N = 2, tiny networks, seconds")
    args = parser.parse_args(argv)
    overrides = parse_overrides(args.set)
    if args.quick:
        args.agents, args.sigmas, args.chunk, args.validation, args.envs = [2], [0.0], 32, 16, 8
        args.updates = args.updates or 20
        overrides = {"hidden": 8, "batch_size": 32, "warmup_transitions": 64, "update_every": 20, **overrides}
    if args.jobs < 1:
        parser.error("--jobs must be >= 1")
    learner = LearnerConfig(**overrides)  # type: ignore[arg-type]
    seeds = args.seeds or [args.seed]
    print(machine_header("learn"), flush=True)
    print(f"learner: {learner}", flush=True)
    print(f"learner dtype here: {resolve_dtype(learner.dtype, torch.device('cpu'))}", flush=True)
    if "lr_decay_updates" not in overrides:
        print("learning rates: constant for the first half of each cell's update budget, then linear down to "
              f"{learner.lr_final:g}x at its end (the stage schedule; --set lr_decay_updates=0: constant)",
              flush=True)  # fmt: skip
    print(f"{args.envs} games, validation on {args.validation} fixed noise-free games every {args.chunk} "
          f"episodes, seed{'s' if len(seeds) > 1 else ''} {' '.join(map(str, seeds))}", flush=True)  # fmt: skip
    work = [(seed, args.agents, args.sigmas, args.updates, overrides, args.envs, args.chunk, args.validation,
             len(seeds) > 1) for seed in seeds]  # fmt: skip
    if args.jobs == 1 or len(seeds) == 1:
        results = [run_seed(*w) for w in work]
    else:  # spawn: no forked torch or thread state
        with ProcessPoolExecutor(min(args.jobs, len(seeds)), multiprocessing.get_context("spawn")) as pool:
            results = list(pool.map(run_seed, *zip(*work, strict=True)))
    runs = dict(zip(seeds, results, strict=True))
    for seed, cells in runs.items():
        if len(seeds) > 1:
            print(f"seed {seed}:")
        print(format_table(cells))
    if len(seeds) > 1:
        print(f"over {len(seeds)} seeds (fractions of the way from random to scripted, mean ± standard error):")
        print(format_summary(runs))
    return 0


def run_seed(
    seed: int, agents: list[int], sigmas: list[float], updates: int, overrides: dict[str, object], envs: int,
    chunk: int, validation: int, tag: bool = False,
) -> list[Cell]:  # fmt: skip
    """Every (N, sigma) cell of one seed, on one torch thread (a process of ``--jobs`` runs one of these)."""
    learner = LearnerConfig(**overrides)  # type: ignore[arg-type]
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the figures are per thread
    try:
        cells = []
        for n in agents:
            for sigma in sigmas:
                budget = updates or DEFAULT_UPDATES.get(n, 6000)
                cells.append(learning_curve(n, sigma, with_decay(learner, budget, overrides), budget, n_envs=envs,
                                            chunk_episodes=chunk, validation_episodes=validation, seed=seed,
                                            prefix=f"seed {seed} " if tag else ""))  # fmt: skip
        return cells
    finally:
        torch.set_num_threads(threads)
