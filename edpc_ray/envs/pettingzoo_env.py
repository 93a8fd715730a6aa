"""PettingZoo view ``food_collection_v0``: one game of the batched core as a ``ParallelEnv``.

The public entry point is the versioned module ``edpc_ray.envs.food_collection_v0`` (``env``, ``parallel_env``,
``raw_env``, as PettingZoo's and mpe2's envs); this module holds the one implementation.

Not a second implementation: every step is ``FoodCollection(config, batch_size=1).step``. Observations are
the core's ``flatten_obs`` rows (self, foods, other agents), rewards the noisy reward r~ the agents learn
from, and ``infos[agent]["true_reward"]`` the true r. Episodes end by truncation after ``episode_length``
steps (``max_cycles``, as mpe2 calls it); there is no termination. After the last step ``agents`` is empty and
``step({})`` returns five empty dicts (what SuperSuit's ``black_death_v3`` sends then), as mpe2's envs do.
``state()`` is the global state for centralised critics: every agent's position and velocity and every food's
position, ``[agent_pos (N x 2), agent_vel (N x 2), food_pos (L x 2)]`` flattened, float32.

Seeding: ``reset(seed=s)`` re-seeds the core's world and noise generators exactly as ``FoodCollection(...,
seed=s)`` does, so on CPU this view reproduces game 0 of a batch built with the same seed (first episode),
given game 0's actions.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec_wrapper
from pettingzoo.utils.wrappers import OrderEnforcingWrapper

from edpc_ray.envs.food_collection import (
    MAX_SPEED,
    N_ACTIONS,
    WORLD_BOUND,
    FoodCollection,
    GameConfig,
    flatten_obs,
    reward_terms,
)
from edpc_ray.envs.render import HumanWindow, draw_frame

ACTION_TYPES = ("continuous", "discrete")
RENDER_MODES = (None, "human", "rgb_array")
GAME_OPTIONS = tuple(f.name for f in dataclasses.fields(GameConfig))


def observation_bounds(n_agents: int, n_foods: int) -> np.ndarray:
    """Per-feature bound b of the flat observation, |obs| <= b elementwise, shape (obs_dim,)."""
    self_ = [MAX_SPEED] * 2 + [WORLD_BOUND] * 2  # own velocity, own position
    foods = [2 * WORLD_BOUND] * (2 * n_foods)  # relative positions inside the world
    others = [2 * WORLD_BOUND, 2 * WORLD_BOUND, MAX_SPEED, MAX_SPEED] * (n_agents - 1)
    return np.asarray(self_ + foods + others, np.float32)


def state_bounds(n_agents: int, n_foods: int) -> np.ndarray:
    """Per-feature bound b of ``state()``, |state| <= b elementwise, shape (4 N + 2 L,)."""
    return np.asarray(
        [WORLD_BOUND] * (2 * n_agents) + [MAX_SPEED] * (2 * n_agents) + [WORLD_BOUND] * (2 * n_foods), np.float32
    )


class FoodCollectionParallelEnv(ParallelEnv):
    """The food-collection game for PettingZoo; game options are GameConfig's fields (or ``config``)."""

    metadata: ClassVar[dict[str, Any]] = {
        "name": "food_collection_v0",
        "render_modes": ["human", "rgb_array"],
        "is_parallelizable": True,
        "render_fps": 10,
    }

    def __init__(
        self,
        *,
        config: GameConfig | None = None,
        action_type: str = "continuous",
        render_mode: str | None = None,
        seed: int | None = None,
        max_cycles: int | None = None,
        **game: Any,
    ) -> None:
        unknown = sorted(set(game) - set(GAME_OPTIONS))
        if unknown:
            raise TypeError(
                f"food_collection_v0 got unknown option(s) {unknown}; game options are {list(GAME_OPTIONS)}, "
                "plus config, action_type, render_mode, seed, max_cycles"
            )
        if config is not None and game:
            raise TypeError(f"pass either config or game options {sorted(game)}, not both")
        if max_cycles is not None:  # mpe2's name for the episode length
            if game.get("episode_length", max_cycles) != max_cycles:
                raise TypeError(f"max_cycles={max_cycles} and episode_length={game['episode_length']} disagree")
            if config is not None:
                config = dataclasses.replace(config, episode_length=max_cycles)
            else:
                game["episode_length"] = max_cycles
        if action_type not in ACTION_TYPES:
            raise ValueError(f"action_type must be one of {ACTION_TYPES}, got {action_type!r}")
        if render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {RENDER_MODES}, got {render_mode!r}")
        self.config = config if config is not None else GameConfig(**game)
        self.action_type = action_type
        self.render_mode = render_mode
        if seed is None:  # unseeded: fresh entropy, as in Gymnasium
            seed = int(np.random.SeedSequence().generate_state(1, np.uint64)[0] >> np.uint64(1))
        self.core = FoodCollection(self.config, batch_size=1, seed=seed)
        n, n_foods = self.config.n_agents, self.config.foods
        self.possible_agents = [f"agent_{i}" for i in range(n)]
        self.agents: list[str] = []
        bound = observation_bounds(n, n_foods)
        self._observation_spaces = {a: spaces.Box(-bound, bound, dtype=np.float32) for a in self.possible_agents}
        self._action_spaces = {a: self._make_action_space() for a in self.possible_agents}
        state_bound = state_bounds(n, n_foods)
        self.state_space = spaces.Box(-state_bound, state_bound, dtype=np.float32)
        self._window: HumanWindow | None = None
        self._started = False

    def _make_action_space(self) -> spaces.Space:
        if self.action_type == "discrete":
            return spaces.Discrete(N_ACTIONS)  # one-hot of (no-op, +x, -x, +y, -y)
        return spaces.Box(0.0, 1.0, (N_ACTIONS,), dtype=np.float32)

    def observation_space(self, agent: str) -> spaces.Space:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start an episode; ``seed`` re-seeds the world and noise generators. ``options`` are ignored."""
        obs = self.core.reset(seed=seed)
        self.agents = list(self.possible_agents)
        self._started = True
        if self.render_mode == "human":
            self.render()
        return self._split_obs(obs), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """One step of the game with an action for every live agent.

        After the episode's last step no agent is live: ``step({})`` returns five empty dicts (PettingZoo's
        parallel API, as mpe2; SuperSuit's ``black_death_v3`` sends it), any other action dict is refused.
        """
        if not self._started:
            raise RuntimeError("food_collection_v0: call reset() before step()")
        if not self.agents and not actions:
            return {}, {}, {}, {}, {}
        if not self.agents:
            raise ValueError(
                f"food_collection_v0: the episode is over (no live agents), got actions for {sorted(actions)}; "
                "call reset()"
            )
        missing, extra = set(self.agents) - set(actions), set(actions) - set(self.agents)
        if missing or extra:
            raise ValueError(
                f"actions must have one entry per agent {self.agents}; missing {sorted(missing)}, "
                f"unknown {sorted(extra)}"
            )
        joint = np.stack([self._action_vector(a, actions[a]) for a in self.agents])
        out = self.core.step(torch.from_numpy(joint).unsqueeze(0))
        obs = self._split_obs(out.obs)
        noisy, true = out.reward[0].tolist(), out.true_reward[0].tolist()
        rewards = dict(zip(self.agents, noisy, strict=True))
        infos = {a: {"true_reward": r} for a, r in zip(self.agents, true, strict=True)}
        terminations = dict.fromkeys(self.agents, False)
        truncations = dict.fromkeys(self.agents, bool(out.truncated))
        if out.truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    def _action_vector(self, agent: str, action: Any) -> np.ndarray:
        if self.action_type == "discrete":
            if isinstance(action, bool) or not isinstance(action, int | np.integer) or not 0 <= action < N_ACTIONS:
                raise ValueError(f"action of {agent} must be an integer in [0, {N_ACTIONS}), got {action!r}")
            return np.eye(N_ACTIONS, dtype=np.float32)[int(action)]
        vector = np.asarray(action, dtype=np.float32)
        if vector.shape != (N_ACTIONS,):
            raise ValueError(f"action of {agent} must have shape ({N_ACTIONS},), got {vector.shape}")
        if not np.isfinite(vector).all():
            raise ValueError(f"action of {agent} must be finite, got {vector}")
        space = self.action_space(agent)
        if not space.contains(vector):  # the core would take any force; the API promises Box(0, 1)
            raise ValueError(f"action of {agent} must lie in its action space {space}, got {vector}")
        return vector

    def _split_obs(self, obs: Any) -> dict[str, np.ndarray]:
        flat = flatten_obs(obs)[0].numpy()  # [N, obs_dim] float32
        return {a: flat[i] for i, a in enumerate(self.possible_agents) if a in self.agents}

    def state(self) -> np.ndarray:
        """The global state (4 N + 2 L,) float32: agent positions, agent velocities, food positions."""
        s = self.core.state
        return torch.cat([s.agent_pos[0].flatten(), s.agent_vel[0].flatten(), s.food_pos[0].flatten()]).numpy()

    def render(self) -> np.ndarray | None:
        """rgb_array: an image [400, 400, 3] uint8 of the current state. human: shows it in a pygame window
        (also after every reset and step) and returns None. None without a render mode."""
        if self.render_mode is None:
            return None
        s = self.core.state
        terms = reward_terms(s.agent_pos[0], s.food_pos[0])
        frame = draw_frame(
            s.agent_pos[0].numpy(),
            s.food_pos[0].numpy(),
            terms.occupied.numpy(),
            (terms.contacts > 0).numpy(),
        )
        if self.render_mode == "rgb_array":
            return frame
        if self._window is None:
            self._window = HumanWindow(frame.shape[1], frame.shape[0], "food_collection_v0")
        self._window.show(frame, self.metadata["render_fps"])
        return None

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None


def parallel_env(**kwargs: Any) -> FoodCollectionParallelEnv:
    """``food_collection_v0.parallel_env(n_agents=3, noise_rate=1.0, max_cycles=25, render_mode="human", ...)``."""
    return FoodCollectionParallelEnv(**kwargs)


def raw_env(**kwargs: Any) -> AECEnv:
    """The AEC view without PettingZoo's order-enforcing wrapper (the game itself is simultaneous-move)."""
    return parallel_to_aec_wrapper(parallel_env(**kwargs))


def env(**kwargs: Any) -> AECEnv:
    """The AEC view (PettingZoo's ``env()`` convention): ``raw_env`` in PettingZoo's ``OrderEnforcingWrapper``."""
    return OrderEnforcingWrapper(raw_env(**kwargs))
