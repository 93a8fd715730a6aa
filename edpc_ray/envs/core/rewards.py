"""The reward of every agent: food occupancy, collisions, distance to the nearest food (DESIGN.md "The game").

Shapes: states [..., N, 2] / [..., L, 2]; inside, M games folded into one dim.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from edpc_ray.envs.core.config import GameConfig
from edpc_ray.envs.core.geometry import Geometry, Pairs, close_pairs, geometry, lead
from edpc_ray.envs.core.world import COLLISION_DIST, OCCUPANCY_DIST


class RewardTerms(NamedTuple):
    """What the reward is made of, per state (also what the demo and the renderer show)."""

    occupied: Tensor  # [..., L] bool: some agent within OCCUPANCY_DIST of the food
    contacts: Tensor  # [..., N] float: agents within COLLISION_DIST of the agent
    nearest_food: Tensor  # [..., N] distance to the nearest food


def terms_of(geo: Geometry, pairs: Pairs) -> RewardTerms:
    """The reward terms [M, ...] of states whose geometry and close pairs are already computed."""
    m, n, _ = geo.food_dist_sq.shape
    # sqrt is monotone, so the min of the distances is the sqrt of the min of their squares (same bits)
    occupied = geo.food_dist_sq.amin(-2).sqrt_() < OCCUPANCY_DIST  # [M, L]
    touching = (pairs.dist < COLLISION_DIST).to(geo.food_dist_sq.dtype)
    contacts = torch.zeros(m * n, dtype=touching.dtype, device=touching.device).index_add_(0, pairs.first, touching)
    return RewardTerms(occupied, contacts.view(m, n), geo.food_dist_sq.amin(-1).sqrt_())


def rewards_of(terms: RewardTerms, step: int, config: GameConfig) -> Tensor:
    """[..., N]: + 6/N per occupied food, collision_reward per contact, - nearest-food distance (+ EPC's bonus)."""
    n = terms.contacts.shape[-1]
    dtype = terms.contacts.dtype
    n_occupied = terms.occupied.sum(-1, keepdim=True, dtype=dtype)  # [M, 1]
    reward = 6.0 / n * n_occupied + config.collision_reward * terms.contacts - terms.nearest_food
    if config.occupancy_bonus:
        reward = reward + terms.occupied.all(-1, keepdim=True).to(dtype) * (10.0 - 2.0 * step / 26.0)
    return reward


def reward_terms(agent_pos: Tensor, food_pos: Tensor) -> RewardTerms:
    """Occupied foods, contacts and nearest-food distances of states [..., N, 2] / [..., L, 2]."""
    pos, shape = lead(agent_pos, 2)
    geo = geometry(pos, torch.zeros_like(pos), food_pos.reshape(pos.shape[0], -1, 2))
    return RewardTerms(*(x.view(*shape, -1) for x in terms_of(geo, close_pairs(geo.agent_dist_sq))))


def rewards(agent_pos: Tensor, food_pos: Tensor, step: int, config: GameConfig) -> Tensor:
    """True reward of every agent in the state reached by the ``step``-th step (0-based), [..., N].

    + 6/N to every agent per occupied food; collision_reward per agent of each colliding pair;
    - distance to the nearest food; optionally EPC's bonus when every food is occupied.
    """
    return rewards_of(reward_terms(agent_pos, food_pos), step, config)
