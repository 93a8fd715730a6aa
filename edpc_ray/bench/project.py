"""``python -m edpc_ray.bench train --project CONFIG``: a run's wall time, projected from rates measured now.

For each stage size N of the config, one ``Individual`` with the config's learner and individual settings (one
thread each, as the actors run) trains a few timed rounds after its warm-up, and plays a batch of noise-free
evaluation episodes; from those rates the projection adds up, per stage, the individuals' training (K of them
sharing the cores given: ``max(1, K * threads / cores)`` times one individual's time), the stage-end validation
(T_m episodes each, and the idle-agent count's ``EVAL_BATCH`` mode episodes each), the idle-agent repair's checks
during training (``EVAL_BATCH`` mode episodes per ``learner.idle_repair_every`` updates) and the final test (T_o
episodes each). Warm-up rounds are counted at the training rate with updates (a slight overestimate); Ray start-up and
checkpoint writes are left out (seconds).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import NamedTuple

import torch

from edpc_ray.config import RunConfig, load_config
from edpc_ray.individual import EVAL_BATCH
from edpc_ray.learner import resolve_dtype

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"


class Rates(NamedTuple):
    """What one individual achieves at one N, measured in this run."""

    n_agents: int
    round_s: float  # one training round: n_envs episodes with their updates
    updates_per_episode: float
    eval_s_per_episode: float  # noise-free evaluation (validation / test) per episode


class StageCost(NamedTuple):
    stage: int  # 1-based, as printed
    n_agents: int
    episodes: int  # per individual
    updates: int  # per individual
    individual_s: float  # one individual's training seconds
    train_s: float  # the stage's training wall time with K individuals on the cores
    validation_s: float  # stage-end validation (T_m + EVAL_BATCH episodes per individual), the idle-repair checks,
    # + the final test at the last


def resolve_config(name: str) -> Path:
    """A config path, or the name of a file in ``configs/`` (``paper`` -> configs/paper.yaml)."""
    path = Path(name)
    if path.is_file():
        return path
    candidate = CONFIG_DIR / f"{name.removesuffix('.yaml')}.yaml"
    if candidate.is_file():
        return candidate
    known = sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
    raise SystemExit(f"--project: no config file {name!r} and no configs/{name}.yaml; known names: {known}")


def share(config: RunConfig, cores: int) -> float:
    """How many individuals' worth of time one core carries: K individuals of ``torch_threads`` on ``cores``."""
    k, threads = config.evolution.population_size, config.individual.torch_threads
    return max(1.0, k * threads / max(cores, 1))


def project(config: RunConfig, rates: dict[int, Rates], cores: int) -> list[StageCost]:
    """Per-stage cost of ``config``'s run from measured ``rates`` (keyed by N), K individuals on ``cores``."""
    c, factor = config, share(config, cores)
    b = c.individual.n_envs
    stages = c.curriculum.stages
    out = []
    for s, (n, episodes) in enumerate(stages):
        r = rates[n]
        rounds = math.ceil(episodes / b)
        individual_s = rounds * r.round_s
        last = s == len(stages) - 1
        updates = round(rounds * b * r.updates_per_episode)
        every = c.learner.idle_repair_every
        # every stage's end: T_m validation episodes and the idle-agent count's mode rollout (one EVAL_BATCH);
        # the last stage's end also chooses on T_m episodes and tests on T_o; during training, one EVAL_BATCH per
        # idle-repair check
        eval_episodes = EVAL_BATCH + c.evolution.validation_episodes + (c.evolution.test_episodes if last else 0)
        eval_episodes += EVAL_BATCH * (updates // every if every else 0)
        out.append(StageCost(
            s + 1, n, rounds * b, updates, individual_s, individual_s * factor,
            eval_episodes * r.eval_s_per_episode * factor,
        ))  # fmt: skip
    return out


def measure_rates(config: RunConfig, n_agents: int, rounds: int) -> Rates:
    """Train ``rounds`` timed rounds (after the warm-up) and time an evaluation batch, one individual at N."""
    from edpc_ray.individual import Individual

    c = config
    ind = Individual(c.env.with_agents(n_agents), c.learner, c.individual, c.seed)
    b = c.individual.n_envs
    while len(ind.replay) < max(c.learner.warmup_transitions, 1):  # not timed: the rate after warm-up counts
        ind.train(b)
    report = ind.train(rounds * b)
    eval_episodes = max(b, 64)
    start = time.perf_counter()
    ind.validate(eval_episodes, rewards="true")
    eval_s = (time.perf_counter() - start) / eval_episodes
    return Rates(n_agents, report.wall_s / (report.episodes / b), report.updates / report.episodes, eval_s)


def _h(seconds: float) -> str:
    """``3h25m`` from an hour on, else ``12m34s``."""
    m, sec = divmod(round(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{sec:02d}s"


def format_projection(config: RunConfig, costs: list[StageCost], rates: dict[int, Rates], cores: int) -> str:
    c = config
    lines = [
        f"projection for {c.name!r} ({c.algorithm}): K = {c.evolution.population_size} individuals x "
        f"{c.individual.torch_threads} thread(s) on {cores} cores (time share x{share(c, cores):.2f}); "
        f"{c.individual.n_envs} games, hidden {c.learner.hidden}, batch {c.learner.batch_size}, update every "
        f"{c.learner.update_every} transitions, learner dtype {c.learner.dtype} "
        f"({resolve_dtype(c.learner.dtype, torch.device(c.individual.device))} here)",
        f"{'stage':>5} {'N':>3} {'episodes':>9} {'updates':>8} {'s/round':>8} {'eval ms/ep':>10} "
        f"{'one individual':>14} {'stage wall':>10} {'validate/test':>13}",
    ]
    for s in costs:
        r = rates[s.n_agents]
        lines.append(f"{s.stage:>5} {s.n_agents:>3} {s.episodes:>9,} {s.updates:>8,} {r.round_s:>8.2f} "
                     f"{1e3 * r.eval_s_per_episode:>10.2f} {_h(s.individual_s):>14} {_h(s.train_s):>10} "
                     f"{_h(s.validation_s):>13}")  # fmt: skip
    total = sum(s.train_s + s.validation_s for s in costs)
    lines.append(f"total projected wall time: {_h(total)} ({total / 3600:.2f} h) on {cores} cores; "
                 f"goal (issue 9) <= 2 h: {'met' if total <= 2 * 3600 else 'NOT met'}")  # fmt: skip
    return "\n".join(lines)


def run_projection(name: str, overrides: list[str], rounds: int, cores: int) -> str:
    """Load the config, measure the rates at each of its stage sizes, and format the projection."""
    config = load_config(resolve_config(name), overrides)
    rates = {n: measure_rates(config, n, rounds) for n in sorted({n for n, _ in config.curriculum.stages})}
    return format_projection(config, project(config, rates, cores), rates, cores)
