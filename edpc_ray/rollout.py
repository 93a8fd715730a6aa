"""One episode of B parallel games under a policy: the loop training, validation and the demo share.

An ``Episode`` is iterated for its steps (the trainer stores each transition and updates between steps) and sums
both rewards as it goes (what validation and the demo read afterwards). A policy maps the observation and the
state it was made from to actions; it draws from its own generator, if any, before the step draws the world's.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import NamedTuple

import torch
from torch import Tensor

from edpc_ray.envs.food_collection import EntityObs, FoodCollection, GameState, StepOutput

Policy = Callable[[EntityObs, GameState], Tensor]  # (obs with leading [B, N], state) -> actions [B, N, 5]


class Step(NamedTuple):
    """One joint step of every game: the transition (state, actions, reward, next_state) and what the step said."""

    state: GameState  # before the step
    actions: Tensor  # [B, N, 5]
    out: StepOutput  # next obs, reward [B, N] (received) and true_reward [B, N]
    next_state: GameState


class Episode:
    """``episode_length`` steps of ``games`` under ``policy``; iterate it once for the steps.

    ``reset=False`` plays on from the games' current state (a freshly built ``FoodCollection`` is already reset)
    instead of drawing new initial states. After (or during) the iteration, ``reward`` and ``true_reward`` [B, N]
    hold each agent's summed received and true reward of the episode so far, in ``dtype``.
    """

    def __init__(
        self, games: FoodCollection, policy: Policy, dtype: torch.dtype = torch.float32, reset: bool = True
    ) -> None:
        self.games, self.policy, self.reset = games, policy, reset
        self.reward = torch.zeros(games.batch_size, games.n_agents, dtype=dtype, device=games.device)
        self.true_reward = torch.zeros_like(self.reward)

    def __iter__(self) -> Iterator[Step]:
        games = self.games
        obs = games.reset() if self.reset else games.observe()
        for _ in range(games.config.episode_length):
            state = games.state
            actions = self.policy(obs, state)
            out = games.step(actions)
            self.reward += out.reward
            self.true_reward += out.true_reward
            obs = out.obs
            yield Step(state, actions, out, games.state)

    def play(self) -> Episode:
        """Run the whole episode (when no step needs a look); returns self for its sums."""
        for _ in self:
            pass
        return self
