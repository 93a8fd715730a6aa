"""A plain reference step of the food-collection game, written from DESIGN.md "The game" and MPE's core.py.

Readable and slow on purpose: straightforward broadcasting over [B, N, N] and [B, N, L], every pair of agents
evaluated (no cut-off), no caches, no 0/1-matmul tiling, no view arithmetic; a boolean mask drops the diagonal.
It shares nothing with ``edpc_ray.envs.core`` but the numbers (``core.world``) and the observation types.
tests/test_env_reference.py holds the fast engine against it.

Where floating point leaves a choice, the reference makes the choice MPE and the engine make, so that the two
agree bit for bit rather than to a tolerance:
- contact forces are summed onto the action force one other agent at a time, by increasing j (MPE's order;
  float addition is not associative);
- the per-pair contact factor k F softplus((d_min - d) / k) / d is computed in float64 and rounded once to
  float32 (MPE computes in float64 throughout; its logaddexp(0, x) is torch's softplus);
- the speed clip is MPE's v / |v| * max_speed; the reward adds its terms in DESIGN.md's order.
Shapes: B games, N agents, L foods; ``agent_pos`` / ``agent_vel`` [B, N, 2], ``food_pos`` [B, L, 2],
actions [B, N, 5].
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from edpc_ray.envs.core.world import (
    AGENT_ACCEL,
    AGENT_MASS,
    AGENT_RADIUS,
    COLLISION_DIST,
    CONTACT_FORCE,
    CONTACT_MARGIN,
    DAMPING,
    DT,
    MAX_SPEED,
    OCCUPANCY_DIST,
    WORLD_BOUND,
)
from edpc_ray.envs.obs import EntityObs


class ReferenceRewards(NamedTuple):
    """Every reward term of the state reached, [B, N] unless noted."""

    occupied: Tensor  # [B, L] bool: some agent closer than OCCUPANCY_DIST
    contacts: Tensor  # [B, N] float: other agents closer than COLLISION_DIST
    nearest_food: Tensor  # [B, N] distance to the nearest food
    food: Tensor  # + 6/N for each occupied food, to every agent
    collision: Tensor  # collision_reward per contact
    distance: Tensor  # - nearest_food
    bonus: Tensor  # EPC's 10 - 2t/26 when every food is occupied (0 when the option is off)
    total: Tensor  # food + collision + distance + bonus


class ReferenceStep(NamedTuple):
    agent_pos: Tensor  # [B, N, 2]
    agent_vel: Tensor  # [B, N, 2]
    obs: EntityObs
    rewards: ReferenceRewards
    terminated: Tensor  # [B, N] bool: always False (the game has no terminal state)
    truncated: bool  # the episode reached its length


def pair_offsets(a: Tensor, b: Tensor) -> Tensor:
    """[B, I, 2], [B, J, 2] -> [B, I, J, 2]: b_j - a_i."""
    return b[:, None, :, :] - a[:, :, None, :]


def distances(a: Tensor, b: Tensor) -> Tensor:
    """[B, I, 2], [B, J, 2] -> [B, I, J]: |a_i - b_j|."""
    return pair_offsets(a, b).square().sum(-1).sqrt()


def not_self(n: int, device: torch.device) -> Tensor:
    """[N, N] bool, False on the diagonal."""
    return ~torch.eye(n, dtype=torch.bool, device=device)


def contact_forces(agent_pos: Tensor) -> Tensor:
    """MPE get_collision_force on every ordered pair, [B, N, N, 2]: the force on agent i from agent j.

    f_ij = F (p_i - p_j) / d * k log(1 + exp(-(d - 2 r) / k)); none between an agent and itself, nor between
    coinciding agents (d = 0, where MPE divides by zero).
    """
    delta = -pair_offsets(agent_pos, agent_pos)  # [B, N, N, 2]: p_i - p_j
    dist = delta.square().sum(-1).sqrt().double()  # [B, N, N]
    penetration = torch.nn.functional.softplus((2 * AGENT_RADIUS - dist) / CONTACT_MARGIN)
    factor = torch.where(dist > 0, penetration * (CONTACT_MARGIN * CONTACT_FORCE) / dist, 0.0)
    factor = factor * not_self(agent_pos.shape[1], agent_pos.device)
    return delta * factor.to(delta.dtype)[..., None]


def integrate(agent_pos: Tensor, agent_vel: Tensor, actions: Tensor) -> tuple[Tensor, Tensor]:
    """MPE integrate_state: p_force = u + contacts; v = v (1 - damping) + p_force / m dt; clip |v|; p += v dt."""
    force = torch.stack([actions[..., 1] - actions[..., 2], actions[..., 3] - actions[..., 4]], -1) * AGENT_ACCEL
    pair_force = contact_forces(agent_pos)
    for j in range(agent_pos.shape[1]):  # MPE adds the contacts of agent i by increasing j
        force = force + pair_force[:, :, j]
    vel = agent_vel * (1 - DAMPING)
    vel = vel + force / AGENT_MASS * DT
    speed = vel.square().sum(-1, keepdim=True).sqrt()
    vel = torch.where(speed > MAX_SPEED, vel / speed * MAX_SPEED, vel)
    pos = (agent_pos + vel * DT).clamp(-WORLD_BOUND, WORLD_BOUND)
    return pos, vel


def observe(agent_pos: Tensor, agent_vel: Tensor, food_pos: Tensor) -> EntityObs:
    """Agent i sees (v_i, p_i); f_l - p_i for every food; (p_j - p_i, v_j) for every j != i by increasing j."""
    b, n, _ = agent_pos.shape
    self_ = torch.cat([agent_vel, agent_pos], -1)
    foods = pair_offsets(agent_pos, food_pos)  # [B, N, L, 2]
    others = torch.cat([pair_offsets(agent_pos, agent_pos), agent_vel[:, None].expand(b, n, n, 2)], -1)
    return EntityObs(self_, foods, others[:, not_self(n, agent_pos.device)].reshape(b, n, n - 1, 4))


def rewards(
    agent_pos: Tensor, food_pos: Tensor, step: int, collision_reward: float, occupancy_bonus: bool
) -> ReferenceRewards:
    """DESIGN.md's reward of the state reached by the ``step``-th step (0-based)."""
    n = agent_pos.shape[1]
    food_dist = distances(agent_pos, food_pos)  # [B, N, L]
    occupied = (food_dist < OCCUPANCY_DIST).any(1)  # [B, L]
    touching = (distances(agent_pos, agent_pos) < COLLISION_DIST) & not_self(n, agent_pos.device)
    contacts = touching.sum(-1).to(agent_pos.dtype)  # [B, N]
    nearest_food = food_dist.min(-1).values
    food = (6.0 / n * occupied.sum(-1, keepdim=True).to(agent_pos.dtype)).expand_as(nearest_food)
    collision = collision_reward * contacts
    distance = -nearest_food
    all_occupied = occupied.all(-1, keepdim=True).to(agent_pos.dtype).expand_as(nearest_food)
    bonus = all_occupied * (10.0 - 2.0 * step / 26.0) if occupancy_bonus else torch.zeros_like(nearest_food)
    total = food + collision + distance
    if occupancy_bonus:
        total = total + bonus
    return ReferenceRewards(occupied, contacts, nearest_food, food, collision, distance, bonus, total)


def reference_step(
    agent_pos: Tensor,
    agent_vel: Tensor,
    food_pos: Tensor,
    actions: Tensor,
    step: int,
    *,
    collision_reward: float,
    occupancy_bonus: bool = False,
    episode_length: int,
) -> ReferenceStep:
    """One step of B games: the next state, its observations, the true rewards, terminations, truncation."""
    pos, vel = integrate(agent_pos, agent_vel, actions)
    terms = rewards(pos, food_pos, step, collision_reward, occupancy_bonus)
    terminated = torch.zeros(pos.shape[:2], dtype=torch.bool, device=pos.device)
    return ReferenceStep(pos, vel, observe(pos, vel, food_pos), terms, terminated, step + 1 >= episode_length)
