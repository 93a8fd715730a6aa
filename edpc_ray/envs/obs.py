"""What crosses the game / network boundary: the observation layout, as plain types and pure functions.

The networks (``edpc_ray.nets``) and the game engine (``edpc_ray.envs.core``) both import this module; it imports
nothing of either, so a network never loads the engine just to know what an observation looks like.
Shapes: N agents, L foods, any leading batch shape ``...``.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

N_ACTIONS = 5  # no-op, +x, -x, +y, -y
SELF_DIM = 4  # own velocity (2), own position (2)
FOOD_DIM = 2  # food position relative to the observer
OTHER_DIM = 4  # other agent's position relative to the observer (2), its velocity (2)


class EntityObs(NamedTuple):
    """Observation of every agent, one tensor per entity kind (what the attention networks read)."""

    self_: Tensor  # [..., N, 4]: own velocity, own position
    foods: Tensor  # [..., N, L, 2]: each food's position relative to the agent
    others: Tensor  # [..., N, N-1, 4]: each other agent's relative position and velocity


def flat_obs_dim(n_agents: int, n_foods: int) -> int:
    """Features of one agent's flat observation (the PettingZoo view, the MLP networks)."""
    return SELF_DIM + FOOD_DIM * n_foods + OTHER_DIM * (n_agents - 1)


def flatten_obs(obs: EntityObs) -> Tensor:
    """[..., N, obs_dim]: self, then foods, then other agents (the PettingZoo layout)."""
    lead = obs.self_.shape[:-1]
    return torch.cat([obs.self_, obs.foods.reshape(*lead, -1), obs.others.reshape(*lead, -1)], dim=-1)


def unflatten_obs(flat: Tensor, n_foods: int) -> EntityObs:
    """The inverse of ``flatten_obs``: rows [..., N, obs_dim] (PettingZoo observations) -> EntityObs."""
    n = flat.shape[-2]
    if flat.shape[-1] != flat_obs_dim(n, n_foods):
        raise ValueError(
            f"observation rows of {flat.shape[-1]} features do not fit N={n} agents and L={n_foods} foods "
            f"({flat_obs_dim(n, n_foods)} features)"
        )
    lead = flat.shape[:-1]
    foods_end = SELF_DIM + FOOD_DIM * n_foods
    return EntityObs(
        flat[..., :SELF_DIM],
        flat[..., SELF_DIM:foods_end].reshape(*lead, n_foods, FOOD_DIM),
        flat[..., foods_end:].reshape(*lead, n - 1, OTHER_DIM),
    )
