"""An individual of the population: B parallel games + an agent set + replay + learner. No Ray here.

The Ray actor in ``actors.py`` is a thin shell over this class, and a unit test trains one without a cluster.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import Tensor

from edpc_ray.config import IndividualConfig, LearnerConfig
from edpc_ray.envs.food_collection import OCCUPANCY_DIST, EntityObs, FoodCollection, GameConfig, GameState, reward_terms
from edpc_ray.learner import AgentSetLearner, actor_due, lr_scale
from edpc_ray.nets import epsilon_actions
from edpc_ray.policies import claimed_food_actions, nearest_food_actions, scripted_actions, uniform_actions
from edpc_ray.replay import Replay
from edpc_ray.rollout import Episode, Policy
from edpc_ray.seeding import derive_seed, torch_generator

AgentWeights = dict[str, Tensor]  # one agent's networks and targets, CPU tensors keyed "role/param"
POLICIES = ("learned", "mode", "scripted", "random", "nearest", "claimed")  # mode: learned, argmax; edpc_ray.policies
EVAL_BATCH = 256  # games per validation round
IDLE_ON_FOOD = 0.1  # an agent that ends fewer than this share of games on a food is idle (``ends_on_food``)
REPAIR_SOURCE_ON_FOOD = 0.5  # an idle agent is repaired from an agent that ends at least this share on a food


class Played(NamedTuple):
    """Episodes of one policy (``Individual.play``), each agent's, shape (episodes, N)."""

    reward: np.ndarray  # summed received (noisy) reward
    true_reward: np.ndarray  # summed noise-free reward
    on_food: np.ndarray  # bool: within the occupancy distance of a food at the episode's end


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
    actor_loss: float  # over the updates that stepped the policy (nan while actor_warmup holds it)
    nature_loss: float
    mean_reward: float  # mean per-agent episode reward the agents received (noisy)
    mean_true_reward: float
    agent_true_rewards: tuple[float, ...]  # per agent, mean true episode reward
    curve: tuple[tuple[int, float, float], ...] = field(default=())  # (episodes so far, noisy, true) per round
    repairs: tuple[tuple[int, int, int], ...] = field(default=())  # (updates so far, idle agent, its source)
    dtype: str = ""  # what the updates ran in: learner.dtype resolved ("float32" or "bfloat16"; resolve_dtype)


class Individual:
    """One agent set training in its own B games."""

    def __init__(self, game: GameConfig, learner: LearnerConfig, individual: IndividualConfig, seed: int) -> None:
        self.game, self.learner_config, self.individual_config, self.seed = game, learner, individual, seed
        self.device = torch.device(individual.device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError("individual.device is 'cuda' but torch sees no CUDA device; use individual.device=cpu")
        self.envs = FoodCollection(game, individual.n_envs, seed=derive_seed(seed, "train_games"),
                                   device=self.device, check=False)  # fmt: skip
        self.learner = AgentSetLearner(
            learner, game.n_agents, game.foods, torch_generator(derive_seed(seed, "learner"), self.device),
            self.device, init_generator=torch_generator(derive_seed(seed, "init")),
        )  # fmt: skip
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
        return self._train_rounds(math.ceil(episodes / self.envs.batch_size))

    def train_until(self, episodes_done: int) -> TrainReport:
        """Train until this set has played ``episodes_done`` episodes in all (whole rounds); nothing when it has.

        Idempotent, unlike ``train``: a call repeated after a crash (its reply lost after the checkpoint), or made
        after a restart from an older checkpoint, trains exactly what is missing. A call that trains nothing
        reports 0 episodes and NaN rewards.
        """
        return self._train_rounds(max(0, math.ceil((episodes_done - self.episodes_done) / self.envs.batch_size)))

    def _train_rounds(self, rounds: int) -> TrainReport:
        tally = _Tally(self.n_agents, self.device, time.perf_counter(), self.updates)
        # attention variants only: an MLP agent's networks read the agents in index order, so a copy would not fit
        every = self.learner_config.idle_repair_every if self.learner_config.attention else 0
        for _ in range(rounds):
            updates_before = self.updates
            episode = Episode(self.envs, self._exploring_policy())
            for step in episode:  # collect B transitions, then learn from the replay when an update is due
                self.replay.add(step.state, step.actions, step.out.reward, step.next_state)
                tally.losses += self._update_when_due(self.envs.batch_size)
            self.episodes_done += self.envs.batch_size
            tally.add(episode, self.episodes_done)  # a point of the learning curve per round
            if every and self.updates // every > updates_before // every:  # at a round's end: a checkpoint sees none
                tally.repairs += self.repair_idle(derive_seed(self.seed, "idle_repair", self.updates // every))
        return tally.report(self.game.episode_length, self.updates, self.learner.dtype)

    def repair_idle(self, seed: int) -> list[tuple[int, int, int]]:
        """Reward-guided mutation inside the set: every idle agent becomes a copy of the agent that ends most often
        on a food (``idle_repairs``), judged on ``EVAL_BATCH`` noise-free games of ``seed`` played by the mode.

        The failure it repairs is the lazy agent of the runs that stall (``results/learn/README.md``, "What a
        stalled seed does"): one agent that never learned while the others hold their foods. No reward is read, so
        it is the same under any noise rate. Returns (updates so far, idle agent, source) per copy made.
        """
        made = []
        for dst, src in idle_repairs(self.ends_on_food(EVAL_BATCH, "mode", seed=seed)):
            self.learner.copy_agent(src, dst)
            made.append((self.updates, dst, src))
        return made

    def _exploring_policy(self) -> Policy:
        """The training games' actions: Gumbel-softmax samples, with noise fresh each step (MADDPG) or held for
        ``exploration_hold`` steps, so an agent's random preference lasts long enough to reach somewhere new; then,
        with probability ``exploration_epsilon`` per agent and step, a uniform one-hot action instead, so every
        agent's critic keeps seeing every action even where its policy has collapsed onto one."""
        hold, epsilon = self.learner_config.exploration_hold, self.learner_config.exploration_epsilon
        learner = self.learner
        if hold == 1:
            return lambda obs, state: epsilon_actions(learner.act(obs), epsilon, learner.generator)
        held: list[Tensor] = []

        def act(obs: EntityObs, state: GameState) -> Tensor:
            if state.step % hold == 0 or not held:
                held[:] = [learner.exploration_noise(self.envs.batch_size)]
            return epsilon_actions(learner.act(obs, noise=held[0]), epsilon, learner.generator)

        return act

    def _update_when_due(self, new_transitions: int) -> list[tuple[float, float, float]]:
        """Count transitions just stored; once past warm-up, one update per ``update_every`` of them.

        Returns the (critic, actor, nature) losses of the updates made.
        """
        cfg = self.learner_config
        self.transitions += new_transitions
        self._pending += new_transitions
        if len(self.replay) < max(cfg.warmup_transitions, 1):
            self._pending %= cfg.update_every
            return []
        losses = []
        while self._pending >= cfg.update_every:
            if cfg.lr_decay_updates:  # a function of the stage's update count, so a restored run continues it
                self.learner.set_lr_scale(lr_scale(self.updates, cfg.lr_decay_start, cfg.lr_decay_updates,
                                                   cfg.lr_final))  # fmt: skip
            actor = actor_due(self.updates, cfg.actor_warmup, cfg.actor_delay)
            s = self.learner.update(self.replay.sample(cfg.batch_size, cfg.n_step), actor=actor)
            losses.append((s.critic_loss, s.actor_loss, s.nature_loss))
            self._pending -= cfg.update_every
            self.updates += 1
        return losses

    def validate(
        self, episodes: int, rewards: str = "noisy", policy: str = "learned", seed: int | None = None
    ) -> np.ndarray:
        """Per-agent mean episode reward over ``episodes`` fresh episodes, shape (N,).

        rewards: "noisy" (what agents receive; deployment's view) or "true". policy: one of ``POLICIES``.
        Each call draws new games from its own stream (or ``seed``), so training is not perturbed.
        """
        return self.episode_rewards(episodes, rewards, policy, seed).mean(0)

    def episode_rewards(
        self, episodes: int, rewards: str = "noisy", policy: str = "learned", seed: int | None = None
    ) -> np.ndarray:
        """Each agent's reward in each of ``episodes`` fresh episodes, shape (episodes, N) (see ``validate``)."""
        if rewards not in ("noisy", "true"):
            raise ValueError(f"rewards must be 'noisy' or 'true', got {rewards!r}")
        played = self.play(episodes, policy, seed)
        return played.reward if rewards == "noisy" else played.true_reward

    def ends_on_food(self, episodes: int = EVAL_BATCH, policy: str = "mode", seed: int | None = None) -> np.ndarray:
        """Each agent's share of ``episodes`` fresh games that it ends on a food, shape (N,). Played by the policy's
        mode (default), an agent below ``IDLE_ON_FOOD`` is idle: the failure of the runs that stall
        (``results/learn/README.md``, "What a stalled seed does")."""
        return self.play(episodes, policy, seed).on_food.mean(0)

    def play(self, episodes: int, policy: str = "learned", seed: int | None = None) -> Played:
        """``episodes`` fresh episodes of ``policy`` (one of ``POLICIES``) in rounds of up to ``EVAL_BATCH`` games on
        seed ``seed`` (None: the next of this individual's own validation seeds, so training is not perturbed)."""
        if policy not in POLICIES:
            raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
        if episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {episodes}")
        if seed is None:
            seed = derive_seed(self.seed, "validate", self._validations)
            self._validations += 1
        games = FoodCollection(self.game, min(episodes, EVAL_BATCH), seed=seed, device=self.device, check=False)
        act = self._policy(policy, torch_generator(derive_seed(seed, "policy"), self.device))
        rows: list[tuple[Tensor, Tensor, Tensor]] = []
        done = 0
        while done < episodes:
            episode = Episode(games, act, dtype=torch.float64).play()
            take = min(games.batch_size, episodes - done)
            on_food = reward_terms(games.state.agent_pos, games.state.food_pos).nearest_food < OCCUPANCY_DIST
            rows.append((episode.reward[:take], episode.true_reward[:take], on_food[:take]))
            done += take
        return Played(*(torch.cat(column).cpu().numpy() for column in zip(*rows, strict=True)))

    def _policy(self, policy: str, rng: torch.Generator) -> Policy:
        """The actions of ``policy`` (one of ``POLICIES``), drawing from ``rng``."""
        if policy == "learned":
            return lambda obs, state: self.learner.act(obs, generator=rng)
        if policy == "mode":
            return lambda obs, state: self.learner.mode_actions(obs)
        if policy == "scripted":
            return lambda obs, state: scripted_actions(state)
        if policy == "nearest":
            return lambda obs, state: nearest_food_actions(state)
        if policy == "claimed":
            return lambda obs, state: claimed_food_actions(state)
        return lambda obs, state: uniform_actions(state.agent_pos.shape[0], self.n_agents, rng, self.device)

    def checkpoint(self) -> dict[str, Any]:
        """Agents, optimisers, counters and generator states (replay is not saved: it refills in a few rounds)."""
        return {
            "agents": [self.agent_weights(k) for k in range(self.n_agents)],
            "optimizers": {k: o.state_dict() for k, o in self.learner.optimizers.items()},
            "counters": (self.episodes_done, self.transitions, self.updates, self._pending, self._validations),
            "entropy_beta": self.learner.entropy_beta.cpu().clone(),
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
        if "entropy_beta" in ckpt:  # absent from checkpoints written before entropy_target existed
            self.learner.entropy_beta = ckpt["entropy_beta"].to(self.device)
        g = ckpt["generators"]
        self.learner.generator.set_state(g["learner"])
        self.replay.generator.set_state(g["replay"])
        self.envs._world_rng.set_state(g["world"])
        self.envs._noise_rng.set_state(g["noise"])


def idle_agents(on_food: np.ndarray) -> list[int]:
    """The idle agents of a set, from each agent's share of games it ends on a food (``Individual.ends_on_food``):
    those below ``IDLE_ON_FOOD``."""
    return np.flatnonzero(np.asarray(on_food) < IDLE_ON_FOOD).tolist()


def idle_repairs(on_food: np.ndarray) -> list[tuple[int, int]]:
    """(idle agent, source) pairs: each agent ending fewer than ``IDLE_ON_FOOD`` of the games on a food, paired
    with the agent ending on one most often (the lowest index among equals), if that share is at least
    ``REPAIR_SOURCE_ON_FOOD``; none otherwise (early in training no agent has learned yet, so none is copied)."""
    src = int(np.argmax(on_food))
    if on_food[src] < REPAIR_SOURCE_ON_FOOD:
        return []
    return [(k, src) for k in idle_agents(on_food)]


def mean_of_made(losses: list[tuple[float, ...]], width: int = 3) -> np.ndarray:
    """Each column's mean over the updates that made that step (nan entries: a step not made, e.g. the policy's
    during ``actor_warmup``); nan where none did."""
    table = np.asarray(losses, dtype=float).reshape(-1, width)
    made = ~np.isnan(table)
    total = np.where(made, table, 0.0).sum(0)
    count = made.sum(0)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


class _Tally:
    """What a ``train`` call reports, summed as its rounds finish."""

    def __init__(self, n_agents: int, device: torch.device, start: float, updates_before: int) -> None:
        self.start, self.updates_before = start, updates_before
        self.losses: list[tuple[float, float, float]] = []  # (critic, actor, nature) per update
        self.reward = torch.zeros(n_agents, device=device)  # per agent, summed over episodes
        self.true_reward = torch.zeros_like(self.reward)
        self.episodes = 0
        self.curve: list[tuple[int, float, float]] = []
        self.repairs: list[tuple[int, int, int]] = []

    def add(self, episode: Episode, episodes_done: int) -> None:
        """One round of B games: its rewards [B, N] and a point on the curve."""
        self.reward += episode.reward.sum(0)
        self.true_reward += episode.true_reward.sum(0)
        self.episodes += episode.reward.shape[0]
        self.curve.append((episodes_done, episode.reward.mean().item(), episode.true_reward.mean().item()))

    def report(self, episode_length: int, updates: int, dtype: str) -> TrainReport:
        wall = max(time.perf_counter() - self.start, 1e-9)
        n, steps, n_updates = self.episodes, self.episodes * episode_length, updates - self.updates_before
        mean_losses = mean_of_made(self.losses)
        agent_true = (self.true_reward / n).tolist() if n else [math.nan] * len(self.true_reward)
        return TrainReport(
            episodes=n, env_steps=steps, updates=n_updates, wall_s=wall, env_steps_per_s=steps / wall,
            updates_per_s=n_updates / wall,
            critic_loss=float(mean_losses[0]), actor_loss=float(mean_losses[1]), nature_loss=float(mean_losses[2]),
            mean_reward=float((self.reward / n).mean()) if n else math.nan, mean_true_reward=float(np.mean(agent_true)),
            agent_true_rewards=tuple(agent_true), curve=tuple(self.curve), repairs=tuple(self.repairs), dtype=dtype,
        )  # fmt: skip


def _check_weight(agent: int, key: str, value: object) -> None:
    """A weight a set may load: a torch tensor of a real floating dtype with only finite entries."""
    if not isinstance(value, Tensor):
        raise ValueError(f"agent {agent}: {key} must be a torch tensor, got {type(value).__name__}")
    if not value.is_floating_point():  # bool, int and complex dtypes would be cast silently
        raise ValueError(f"agent {agent}: {key} must be a floating-point tensor, got dtype {value.dtype}")
    bad = int((~torch.isfinite(value)).sum())
    if bad:
        raise ValueError(f"agent {agent}: {key} has {bad} non-finite entries (NaN or inf) of {value.numel()}")
