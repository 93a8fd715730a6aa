"""Scoring a saved agent set at any N and sigma (``python -m edpc_ray.main evaluate``), with references.

At each N the set is tiled to the game (``edpc_ray.policy.assignment``: game agent i is set agent i mod K) and
plays ``episodes`` games; uniformly random and scripted agents (``edpc_ray.policies``) play the *same* games (one
seed per N: the same initial states and reward noise). No Ray, no training.

The agents do not observe rewards, so sigma changes only what ``rewards="noisy"`` scores (the rewards the agents
would receive, r + sigma z); the default ``"true"`` scores the noise-free r, as a run's test does.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edpc_ray.config import IndividualConfig, LearnerConfig
from edpc_ray.envs.food_collection import GameConfig
from edpc_ray.individual import Individual
from edpc_ray.policy import AgentSetPolicy, AgentWeights, architecture_of, fit_to_game
from edpc_ray.results import ZERO_SHOT_SCHEMA
from edpc_ray.seeding import derive_seed

ACTIONS = ("sample", "mode")  # how the set's agents act (score_agent_set)


@dataclass(frozen=True)
class ZeroShotRow:
    """Mean per-agent episode reward of the set and of the references at one N."""

    n_agents: int
    learned: float
    learned_stderr: float  # over episodes (per-episode mean over agents)
    random: float
    scripted: float
    episodes: int

    @property
    def fraction_of_scripted(self) -> float:
        """(learned - random) / (scripted - random): 0 at random, 1 at scripted."""
        gap = self.scripted - self.random
        return (self.learned - self.random) / gap if gap != 0 else math.nan


def evaluation_learner(agents: list[AgentWeights]) -> LearnerConfig:
    """A learner config that fits the saved networks (``architecture_of``) and allocates almost no replay."""
    return LearnerConfig(**architecture_of(agents), replay_capacity=1, batch_size=1, warmup_transitions=0)


def score_agent_set(
    agents: list[AgentWeights],
    game: GameConfig,
    n_agents: list[int],
    episodes: int,
    seed: int = 0,
    rewards: str = "true",
    actions: str = "sample",
) -> list[ZeroShotRow]:
    """The set, random and scripted at each N of ``n_agents`` on the same ``episodes`` games (see module doc). The
    set's ``actions``: "sample" (a Gumbel-softmax sample of each policy, as in training and validation) or "mode"
    (each agent's most probable action, one-hot: deterministic, what the PettingZoo view's discrete actions get)."""
    if actions not in ACTIONS:
        raise ValueError(f"actions must be one of {', '.join(ACTIONS)}, got {actions!r}")
    policy = "learned" if actions == "sample" else "mode"
    learner = evaluation_learner(agents)
    individual = IndividualConfig(n_envs=1, device="cpu", torch_threads=1)
    rows = []
    for n in n_agents:
        size = game.with_agents(n)
        players = fit_to_game(agents, n, size.n_foods)
        ind = Individual.from_agents(players, size, learner, individual, derive_seed(seed, "evaluate_init", n))
        games = derive_seed(seed, "evaluate", n)
        score = {p: ind.episode_rewards(episodes, rewards, p, seed=games) for p in (policy, "random", "scripted")}
        per_episode = score[policy].mean(1)
        stderr = float(per_episode.std(ddof=1) / math.sqrt(episodes)) if episodes > 1 else math.nan
        rows.append(ZeroShotRow(n, float(per_episode.mean()), stderr, float(score["random"].mean()),
                                float(score["scripted"].mean()), episodes))  # fmt: skip
    return rows


def format_rows(rows: list[ZeroShotRow]) -> str:
    head = f"{'N':>4}  {'learned ± s.e.':>18}  {'random':>9}  {'scripted':>9}  {'random->scripted':>16}"
    lines = [head, "-" * len(head)]
    for r in rows:
        learned = f"{r.learned:9.2f} ± {r.learned_stderr:6.2f}"
        lines.append(f"{r.n_agents:>4}  {learned:>18}  {r.random:9.2f}  {r.scripted:9.2f}  "
                     f"{100 * r.fraction_of_scripted:15.0f}%")  # fmt: skip
    return "\n".join(lines)


def write_zero_shot(
    path: str | Path, rows: list[ZeroShotRow], source: str, k: int, sigma: float, rewards: str, actions: str = "sample"
) -> Path:
    """Write ``evaluate``'s rows as a JSON record (``report --results`` reads ``<results>/zero_shot/*.json``);
    ``actions`` is how the set played (``score_agent_set``; a record without it is from "sample")."""
    import json

    record = {
        "schema": ZERO_SHOT_SCHEMA, "source": source, "set_size": k, "noise_rate": sigma, "rewards": rewards,
        "actions": actions,
        "rows": [{**dataclasses.asdict(r), "fraction_of_scripted": r.fraction_of_scripted} for r in rows],
    }  # fmt: skip
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=1) + "\n")
    return path


def record_episode(
    agents: list[AgentWeights], game: GameConfig, path: str | Path, seed: int = 0, fps: int = 10
) -> tuple[Path, float]:
    """An animated GIF of one episode of the tiled set in food_collection_v0; returns (path, mean true reward)."""
    from PIL import Image

    from edpc_ray.envs import food_collection_v0

    env = food_collection_v0.parallel_env(config=game, render_mode="rgb_array", seed=seed)
    policy = AgentSetPolicy.for_env(agents, env, seed=seed)
    obs, _ = env.reset(seed=seed)
    frames, total = [env.render()], 0.0
    while env.agents:
        obs, _, _, _, infos = env.step(policy(obs))
        total += float(np.mean([info["true_reward"] for info in infos.values()]))
        frames.append(env.render())
    env.close()
    path = Path(path)
    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path, total


def game_for(game: GameConfig, noise_rate: float | None) -> GameConfig:
    """The game with another sigma (None: unchanged)."""
    return game if noise_rate is None else dataclasses.replace(game, noise_rate=noise_rate)
