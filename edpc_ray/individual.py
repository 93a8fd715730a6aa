"""An individual of the population: B parallel games + an agent set + replay + learner. No Ray here.

The Ray actor in ``actors.py`` is a thin shell over this class, and a unit test trains one without a cluster.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from edpc_ray.config import IndividualConfig, LearnerConfig
from edpc_ray.envs.food_collection import FoodCollection, GameConfig
from edpc_ray.learner import AgentSetLearner
from edpc_ray.policies import scripted_actions, uniform_actions
from edpc_ray.replay import Replay
from edpc_ray.seeding import derive_seed, torch_generator

AgentWeights = dict[str, Tensor]  # one agent's networks and targets, CPU tensors keyed "role/param"
POLICIES = ("learned", "scripted", "random")
EVAL_BATCH = 256  # games per validation round


@dataclass(frozen=True)
class TrainReport:
    """What one ``train`` call did (crosses the Ray boundary: plain floats and tuples)."""

    episodes: int
    env_steps: int  # joint steps of one game, summed over games
    updates: int
    wall_s: float
    env_steps_per_s: float
    updates_per_s: float
    critic_loss: float  # means over this call's updates (nan before the warm-up ends)
    actor_loss: float
    nature_loss: float
    mean_reward: float  # mean per-agent episode reward the agents received (noisy)
    mean_true_reward: float
    agent_true_rewards: tuple[float, ...]  # per agent, mean true episode reward
    curve: tuple[tuple[int, float, float], ...] = field(default=())  # (episodes so far, noisy, true) per round


class Individual:
    """One agent set training in its own B games."""

    def __init__(self, game: GameConfig, learner: LearnerConfig, individual: IndividualConfig, seed: int) -> None:
        self.game, self.learner_config, self.individual_config, self.seed = game, learner, individual, seed
        self.device = torch.device(individual.device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError("individual.device is 'cuda' but torch sees no CUDA device; use individual.device=cpu")
        self.envs = FoodCollection(game, individual.n_envs, seed=derive_seed(seed, "train_games"),
                                   device=self.device, check=False)  # fmt: skip
        with torch.random.fork_rng(devices=[]):  # weight init from the individual's own seed, not global state
            torch.manual_seed(derive_seed(seed, "init"))
            learner_rng = torch_generator(derive_seed(seed, "learner"), self.device)
            self.learner = AgentSetLearner(learner, game.n_agents, game.foods, learner_rng, self.device)
        self.replay = Replay(
            learner.replay_capacity, game.n_agents, game.foods,
            torch_generator(derive_seed(seed, "replay"), self.device), self.device,
        )  # fmt: skip
        self.episodes_done = 0
        self.transitions = 0
        self.updates = 0
        self._pending = 0  # transitions collected since the last update
        self._validations = 0

    @property
    def n_agents(self) -> int:
        return self.game.n_agents

    @classmethod
    def from_agents(
        cls, agents: list[AgentWeights], game: GameConfig, learner: LearnerConfig, individual: IndividualConfig,
        seed: int,
    ) -> Individual:  # fmt: skip
        """A set of len(agents) agents from agent dicts (any origin); the game is resized to fit."""
        ind = cls(game.with_agents(len(agents)), learner, individual, seed)
        ind.load_agents(agents)
        return ind

    def agent_weights(self, k: int) -> AgentWeights:
        if not 0 <= k < self.n_agents:
            raise IndexError(f"agent index {k} out of range for a set of {self.n_agents}")
        return self.learner.agent_state(k)

    def weights_finite(self) -> bool:
        """Whether every weight of every agent (networks and targets) is finite: False once training diverged."""
        return all(bool(torch.isfinite(v).all()) for k in range(self.n_agents) for v in self.agent_weights(k).values())

    def load_agents(self, agents: list[AgentWeights]) -> None:
        """Replace the set's agents; every value must be a finite floating-point tensor (nothing loads otherwise)."""
        for i, agent in enumerate(agents):
            if not isinstance(agent, dict):
                raise ValueError(f"agent {i} must be a dict of tensors keyed 'role/param', got {type(agent).__name__}")
            for key, value in agent.items():
                _check_weight(i, key, value)
        self.learner.load_agent_states(agents)

    def train(self, episodes: int) -> TrainReport:
        """Run ``episodes`` episodes (rounded up to whole rounds of B games), learning as MADDPG does."""
        if episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {episodes}")
        cfg, envs, b = self.learner_config, self.envs, self.envs.batch_size
        rounds = math.ceil(episodes / b)
        losses: list[tuple[float, float, float]] = []
        noisy_sum = torch.zeros(self.n_agents, device=self.device)
        true_sum = torch.zeros_like(noisy_sum)
        curve = []
        start, updates_before = time.perf_counter(), self.updates
        for _ in range(rounds):
            obs = envs.reset()
            ep_noisy = torch.zeros(b, self.n_agents, device=self.device)
            ep_true = torch.zeros_like(ep_noisy)
            for _ in range(self.game.episode_length):
                state = envs.state
                actions = self.learner.act(obs)
                out = envs.step(actions)
                self.replay.add(state, actions, out.reward, envs.state)
                ep_noisy += out.reward
                ep_true += out.true_reward
                obs = out.obs
                self.transitions += b
                self._pending += b
                if len(self.replay) >= max(cfg.warmup_transitions, 1):
                    while self._pending >= cfg.update_every:
                        s = self.learner.update(self.replay.sample(cfg.batch_size))
                        losses.append((s.critic_loss, s.actor_loss, s.nature_loss))
                        self._pending -= cfg.update_every
                        self.updates += 1
                else:
                    self._pending %= cfg.update_every
            self.episodes_done += b
            noisy_sum += ep_noisy.sum(0)
            true_sum += ep_true.sum(0)
            curve.append((self.episodes_done, ep_noisy.mean().item(), ep_true.mean().item()))
        wall = time.perf_counter() - start
        n_episodes = rounds * b
        mean_losses = np.mean(losses, axis=0) if losses else np.full(3, np.nan)
        agent_true = (true_sum / n_episodes).tolist()
        return TrainReport(
            episodes=n_episodes, env_steps=n_episodes * self.game.episode_length,
            updates=self.updates - updates_before, wall_s=wall,
            env_steps_per_s=n_episodes * self.game.episode_length / wall,
            updates_per_s=(self.updates - updates_before) / wall,
            critic_loss=float(mean_losses[0]), actor_loss=float(mean_losses[1]), nature_loss=float(mean_losses[2]),
            mean_reward=float((noisy_sum / n_episodes).mean()), mean_true_reward=float(np.mean(agent_true)),
            agent_true_rewards=tuple(agent_true), curve=tuple(curve),
        )  # fmt: skip

    def validate(
        self, episodes: int, rewards: str = "noisy", policy: str = "learned", seed: int | None = None
    ) -> np.ndarray:
        """Per-agent mean episode reward over ``episodes`` fresh episodes, shape (N,).

        rewards: "noisy" (what agents receive; deployment's view) or "true". policy: learned | scripted | random.
        Each call draws new games from its own stream (or ``seed``), so training is not perturbed.
        """
        return self.episode_rewards(episodes, rewards, policy, seed).mean(0)

    def episode_rewards(
        self, episodes: int, rewards: str = "noisy", policy: str = "learned", seed: int | None = None
    ) -> np.ndarray:
        """Each agent's reward in each of ``episodes`` fresh episodes, shape (episodes, N) (see ``validate``)."""
        if rewards not in ("noisy", "true"):
            raise ValueError(f"rewards must be 'noisy' or 'true', got {rewards!r}")
        if policy not in POLICIES:
            raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
        if episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {episodes}")
        if seed is None:
            seed = derive_seed(self.seed, "validate", self._validations)
            self._validations += 1
        games = FoodCollection(self.game, min(episodes, EVAL_BATCH), seed=seed, device=self.device, check=False)
        rng = torch_generator(derive_seed(seed, "policy"), self.device)
        out_rows: list[Tensor] = []
        done = 0
        while done < episodes:
            obs = games.reset()
            ep = torch.zeros(games.batch_size, self.n_agents, dtype=torch.float64, device=self.device)
            for _ in range(self.game.episode_length):
                if policy == "learned":
                    actions = self.learner.act(obs, generator=rng)
                elif policy == "scripted":
                    actions = scripted_actions(games.state)
                else:
                    actions = uniform_actions(games.batch_size, self.n_agents, rng, self.device)
                out = games.step(actions)
                ep += out.reward if rewards == "noisy" else out.true_reward
                obs = out.obs
            take = min(games.batch_size, episodes - done)
            out_rows.append(ep[:take])
            done += take
        return torch.cat(out_rows).cpu().numpy()

    def checkpoint(self) -> dict[str, Any]:
        """Agents, optimisers, counters and generator states (replay is not saved: it refills in a few rounds)."""
        return {
            "agents": [self.agent_weights(k) for k in range(self.n_agents)],
            "optimizers": {k: o.state_dict() for k, o in self.learner.optimizers.items()},
            "counters": (self.episodes_done, self.transitions, self.updates, self._pending, self._validations),
            "generators": {
                "learner": self.learner.generator.get_state(), "replay": self.replay.generator.get_state(),
                "world": self.envs._world_rng.get_state(), "noise": self.envs._noise_rng.get_state(),
            },
        }  # fmt: skip

    def restore(self, ckpt: dict[str, Any]) -> None:
        self.load_agents(ckpt["agents"])
        for key, state in ckpt["optimizers"].items():
            self.learner.optimizers[key].load_state_dict(state)
        (self.episodes_done, self.transitions, self.updates, self._pending, self._validations) = ckpt["counters"]
        g = ckpt["generators"]
        self.learner.generator.set_state(g["learner"])
        self.replay.generator.set_state(g["replay"])
        self.envs._world_rng.set_state(g["world"])
        self.envs._noise_rng.set_state(g["noise"])


def _check_weight(agent: int, key: str, value: object) -> None:
    """A weight a set may load: a torch tensor of a real floating dtype with only finite entries."""
    if not isinstance(value, Tensor):
        raise ValueError(f"agent {agent}: {key} must be a torch tensor, got {type(value).__name__}")
    if not value.is_floating_point():  # bool, int and complex dtypes would be cast silently
        raise ValueError(f"agent {agent}: {key} must be a floating-point tensor, got dtype {value.dtype}")
    bad = int((~torch.isfinite(value)).sum())
    if bad:
        raise ValueError(f"agent {agent}: {key} has {bad} non-finite entries (NaN or inf) of {value.numel()}")
