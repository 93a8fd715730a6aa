"""The batched engine: B games' state, reset, step and observations (what the learner, replay and the
PettingZoo view drive). Shapes: ``agent_pos``/``agent_vel`` [B, N, 2], ``food_pos`` [B, L, 2], actions [B, N, 5],
rewards [B, N].

Speed: no Python loop over games, agents or foods; a step computes the pairwise geometry once for the rewards,
the observations and the next step's contact forces (the engine remembers the close pairs of the state it
produced, keyed by the identity of that state object).
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from edpc_ray.envs.core.config import GameConfig, check_int
from edpc_ray.envs.core.geometry import Pairs, agent_dist_sq, close_pairs, geometry, lead
from edpc_ray.envs.core.physics import integrate
from edpc_ray.envs.core.rewards import rewards_of, terms_of
from edpc_ray.envs.core.world import AGENT_START, FOOD_START
from edpc_ray.envs.obs import N_ACTIONS, EntityObs
from edpc_ray.envs.uncertainty import RewardNoise
from edpc_ray.seeding import derive_seed, torch_generator


class GameState(NamedTuple):
    """Everything that determines the future of B games; step is shared (games run in lockstep)."""

    agent_pos: Tensor  # [B, N, 2]
    agent_vel: Tensor  # [B, N, 2]
    food_pos: Tensor  # [B, L, 2]
    step: int  # steps taken in the current episode


class StepOutput(NamedTuple):
    obs: EntityObs
    reward: Tensor  # [B, N] what the agents receive: r + sigma * z (equals true_reward when sigma = 0)
    true_reward: Tensor  # [B, N] r, for evaluation only
    truncated: bool  # the episode reached its length; call reset (the game never terminates)


def reset_state(
    batch_size: int,
    n_agents: int,
    n_foods: int,
    generator: torch.Generator,
    device: torch.device | str = "cpu",
) -> GameState:
    """Agents start U(-1, 1)^2 at rest, foods U(-0.9, 0.9)^2.

    One draw of [B, N + L, 2] uniforms in game order, so on CPU game 0 is the same for every batch size.
    """
    u = torch.rand(batch_size, n_agents + n_foods, 2, generator=generator, device=device, dtype=torch.float32)
    agent_pos = (u[:, :n_agents] * 2 - 1) * AGENT_START
    food_pos = (u[:, n_agents:] * 2 - 1) * FOOD_START
    return GameState(agent_pos, torch.zeros_like(agent_pos), food_pos, 0)


def observe(agent_pos: Tensor, agent_vel: Tensor, food_pos: Tensor) -> EntityObs:
    """Entity-structured observation of every agent; works on any leading batch shape."""
    pos, shape = lead(agent_pos, 2)
    obs = geometry(pos, agent_vel.reshape(pos.shape), food_pos.reshape(pos.shape[0], -1, 2)).obs
    return EntityObs(*(x.view(*shape, *x.shape[1:]) for x in obs))


_OTHER_INDEX: dict[tuple[int, str], Tensor] = {}


def other_agent_index(n_agents: int, device: torch.device | str) -> Tensor:
    """[N, N-1]: for agent i, the indices j != i in increasing order (the order of ``EntityObs.others``)."""
    key = (n_agents, str(device))
    if key not in _OTHER_INDEX:
        full = torch.arange(n_agents, device=device).expand(n_agents, n_agents)
        mask = ~torch.eye(n_agents, dtype=torch.bool, device=device)
        _OTHER_INDEX[key] = full[mask].reshape(n_agents, n_agents - 1)
    return _OTHER_INDEX[key]


def check_actions(actions: Tensor, batch_size: int, n_agents: int) -> None:
    """Raise unless ``actions`` is a finite tensor [batch_size, n_agents, 5]."""
    if not isinstance(actions, Tensor):
        raise TypeError(f"actions must be a torch.Tensor of shape [{batch_size}, {n_agents}, 5], got {type(actions)}")
    if tuple(actions.shape) != (batch_size, n_agents, N_ACTIONS):
        raise ValueError(f"actions must have shape [{batch_size}, {n_agents}, 5], got {list(actions.shape)}")
    if not bool(torch.isfinite(actions).all()):
        raise ValueError("actions must be finite (found NaN or inf)")


class FoodCollection:
    """B food-collection games with reward uncertainty: the batched engine the learner drives.

    The step returns both the noisy reward the agents learn from and the true reward used for evaluation.
    ``check=False`` skips the action checks (the trainer's path). ``state`` is never changed in place: assign
    a new GameState to set it (the step remembers the close pairs of the state object it produced).
    """

    def __init__(
        self,
        config: GameConfig,
        batch_size: int = 1,
        *,
        seed: int = 0,
        device: torch.device | str = "cpu",
        check: bool = True,
    ) -> None:
        if not isinstance(config, GameConfig):
            raise TypeError(f"config must be a GameConfig, got {type(config).__name__}")
        check_int("batch_size", batch_size, 1)
        self.config = config
        self.batch_size = batch_size
        self.device = torch.device(device)
        self.check = check
        self.noise = RewardNoise(config.noise_rate, config.truncation)
        self._cache: tuple[GameState, Pairs] | None = None
        self.seed(seed)
        self.state = reset_state(batch_size, config.n_agents, config.foods, self._world_rng, self.device)

    @property
    def n_agents(self) -> int:
        return self.config.n_agents

    def seed(self, seed: int) -> None:
        """Re-seed the world's and the noise's generators (two independent streams)."""
        check_int("seed", seed, 0)
        self._world_rng = torch_generator(derive_seed(seed, "world"), self.device)
        self._noise_rng = torch_generator(derive_seed(seed, "reward_noise"), self.device)

    def reset(self, seed: int | None = None) -> EntityObs:
        if seed is not None:
            self.seed(seed)
        self.state = reset_state(self.batch_size, self.config.n_agents, self.config.foods, self._world_rng, self.device)
        return self.observe()

    def observe(self) -> EntityObs:
        """Observations of the current state (also remembers its close pairs for the next step)."""
        s = self.state
        geo = geometry(s.agent_pos, s.agent_vel, s.food_pos)
        self._cache = (s, close_pairs(geo.agent_dist_sq))
        return geo.obs

    def step(self, actions: Tensor) -> StepOutput:
        """Advance every game one step with actions [B, N, 5]."""
        if self.check:
            check_actions(actions, self.batch_size, self.config.n_agents)
        s = self.state
        if self._cache is None or self._cache[0] is not s:  # state set from outside, or never observed
            self._cache = (s, close_pairs(agent_dist_sq(s.agent_pos)))
        actions = actions.detach().to(device=s.agent_pos.device, dtype=s.agent_pos.dtype)
        pos, vel = integrate(s.agent_pos, s.agent_vel, actions, self._cache[1])
        geo = geometry(pos, vel, s.food_pos)
        pairs = close_pairs(geo.agent_dist_sq)
        true_reward = rewards_of(terms_of(geo, pairs), s.step, self.config)
        reward = self.noise.apply(true_reward, self._noise_rng)
        self.state = GameState(pos, vel, s.food_pos, s.step + 1)
        self._cache = (self.state, pairs)
        return StepOutput(geo.obs, reward, true_reward, self.state.step >= self.config.episode_length)
