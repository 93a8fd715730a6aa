"""``python -m edpc_ray.bench env``: agent-steps/s of the batched game core against mpe2, on one thread.

The core steps B games of N agents with random Box(0, 1) actions and reward noise on (sigma = 1), returning
the structured observations every step (the trainer's path: ``check=False``, no autograd). The reference is
mpe2's ``simple_spread`` (``simple_spread_v4`` from mpe2 1.2, ``simple_spread_v3`` before; continuous actions,
random actions, N agents, N landmarks, 25-step episodes) through its PettingZoo parallel API, measured in the same
run. Both include their resets. Each rate is the best of a few timed repeats (the least disturbed by other work on
the machine). A run whose reference cannot be measured says so and exits 1: a ratio target is never judged on
half the data.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Any, NamedTuple

import numpy as np
import torch

from edpc_ray.bench import best_rate, machine_header
from edpc_ray.envs.food_collection import EPISODE_LENGTH, N_ACTIONS, FoodCollection, GameConfig

DEFAULT_AGENTS = (3, 6, 12, 24)
DEFAULT_BATCHES = (1, 64, 256, 1024)
TARGET_AGENTS, TARGET_MIN_BATCH = 12, 256  # targets: N = 12, B >= 256, one thread
TARGET_RATE, TARGET_RATIO = 1_000_000, 200.0


class Row(NamedTuple):
    n_agents: int
    batch_size: int
    core_agent_steps_per_s: float
    reference_agent_steps_per_s: float | None  # mpe2, per agent step; None when mpe2 is not installed

    @property
    def ratio(self) -> float | None:
        ref = self.reference_agent_steps_per_s
        return None if ref is None else self.core_agent_steps_per_s / ref


def core_rate(n_agents: int, batch_size: int, seconds: float, repeats: int, noise_rate: float = 1.0) -> float:
    """Agent-steps/s of ``FoodCollection`` (step + observations + noisy and true rewards, resets included)."""
    games = FoodCollection(GameConfig(n_agents=n_agents, noise_rate=noise_rate), batch_size, seed=0, check=False)
    generator = torch.Generator().manual_seed(0)
    actions = torch.rand(EPISODE_LENGTH, batch_size, n_agents, N_ACTIONS, generator=generator)

    def episode() -> None:
        games.reset()
        for t in range(EPISODE_LENGTH):
            games.step(actions[t])

    with torch.inference_mode():
        return EPISODE_LENGTH * batch_size * n_agents * best_rate(episode, seconds, repeats)


REFERENCE_NAMES = ("simple_spread_v4", "simple_spread_v3")  # mpe2 >= 1.2 renamed v3 to v4


def simple_spread() -> tuple[str, Any] | None:
    """(name, module) of mpe2's simple_spread under its current name, or None without mpe2 or without either."""
    for name in REFERENCE_NAMES:
        try:
            return name, importlib.import_module(f"mpe2.{name}")
        except ImportError:
            continue
    return None


def mpe2_rate(n_agents: int, seconds: float, repeats: int) -> float | None:
    """Agent-steps/s of mpe2 ``simple_spread`` with random continuous actions; None when it cannot be loaded."""
    found = simple_spread()
    if found is None:
        return None
    env = found[1].parallel_env(N=n_agents, max_cycles=EPISODE_LENGTH, continuous_actions=True)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.random((EPISODE_LENGTH, n_agents, N_ACTIONS), dtype=np.float32)
    agents = list(env.possible_agents)

    def episode() -> None:
        env.reset()
        for t in range(EPISODE_LENGTH):
            env.step({a: actions[t, i] for i, a in enumerate(agents)})

    return EPISODE_LENGTH * n_agents * best_rate(episode, seconds, repeats)


def run(
    agents: tuple[int, ...], batches: tuple[int, ...], seconds: float, repeats: int, noise_rate: float = 1.0
) -> list[Row]:
    rows = []
    for n in agents:
        reference = mpe2_rate(n, seconds, repeats)
        rows += [Row(n, b, core_rate(n, b, seconds, repeats, noise_rate), reference) for b in batches]
    return rows


def format_table(rows: list[Row]) -> str:
    lines = [f"{'N':>3} {'B':>5} {'core agent-steps/s':>19} {'core env-steps/s':>17} "
             f"{'mpe2 agent-steps/s':>19} {'core / mpe2':>12}"]  # fmt: skip
    for r in rows:
        ref = "n/a" if r.reference_agent_steps_per_s is None else f"{r.reference_agent_steps_per_s:,.0f}"
        ratio = "n/a" if r.ratio is None else f"{r.ratio:,.1f}x"
        env_steps = r.core_agent_steps_per_s / r.n_agents
        core = f"{r.core_agent_steps_per_s:>19,.0f} {env_steps:>17,.0f}"
        lines.append(f"{r.n_agents:>3} {r.batch_size:>5} {core} {ref:>19} {ratio:>12}")
    return "\n".join(lines)


def target_summary(rows: list[Row]) -> str | None:
    """One line on the targets (N = 12, B >= 256: >= 1M agent-steps/s and >= 200x mpe2), when measured."""
    hits = [r for r in rows if r.n_agents == TARGET_AGENTS and r.batch_size >= TARGET_MIN_BATCH]
    if not hits:
        return None
    rate = min(r.core_agent_steps_per_s for r in hits)
    ratios = [r.ratio for r in hits if r.ratio is not None]
    text = f"targets at N={TARGET_AGENTS}, B>={TARGET_MIN_BATCH}: min {rate:,.0f} agent-steps/s (target "
    text += f"{TARGET_RATE:,}: {'met' if rate >= TARGET_RATE else 'MISSED'})"
    if len(ratios) == len(hits):
        text += f", min ratio {min(ratios):,.0f}x (target {TARGET_RATIO:.0f}x: "
        text += f"{'met' if min(ratios) >= TARGET_RATIO else 'MISSED'})"
    else:
        text += f", ratio target {TARGET_RATIO:.0f}x NOT JUDGED (mpe2 reference not measured)"
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m edpc_ray.bench env", description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=list(DEFAULT_AGENTS), help="values of N")
    parser.add_argument("--batch", type=int, nargs="+", default=list(DEFAULT_BATCHES), help="values of B")
    parser.add_argument("--seconds", type=float, default=0.5, help="minimum timed seconds per repeat")
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats; the best is reported")
    parser.add_argument("--noise-rate", type=float, default=1.0, help="sigma of the reward noise in the core")
    parser.add_argument("--quick", action="store_true", help="smoke run: one short repeat per size")
    args = parser.parse_args(argv)
    if min(args.agents) < 1 or min(args.batch) < 1:
        parser.error("--agents and --batch values must be >= 1")
    seconds, repeats = (0.02, 1) if args.quick else (args.seconds, args.repeats)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the targets are per thread
    try:
        rows = run(tuple(args.agents), tuple(args.batch), seconds, repeats, args.noise_rate)
    finally:
        torch.set_num_threads(threads)
    found = simple_spread()
    reference = f"mpe2 {found[0]} (continuous)" if found else "mpe2 simple_spread: NOT AVAILABLE"
    print(machine_header("env", threads=1))
    print(f"core: noise sigma={args.noise_rate}, check=False, inference_mode; reference: {reference}; "
          f"best of {repeats} x >= {seconds} s")  # fmt: skip
    print(format_table(rows))
    summary = target_summary(rows)
    if summary:
        print(summary)
    if any(r.reference_agent_steps_per_s is None for r in rows):
        names = " or ".join(REFERENCE_NAMES)
        print(f"error: the reference could not be measured (install mpe2 with {names}: "
              "pip install -e '.[bench]'); no ratio is reported", file=sys.stderr)  # fmt: skip
        return 1
    return 0
