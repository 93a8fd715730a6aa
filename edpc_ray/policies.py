"""Reference policies for reading scores: the scripted heuristic, uniform random actions, and two heuristics
that bracket coordination: every agent to its nearest food (none), and to the food it is closest to (decentralised).

All act on the batched game core, so ``Individual.validate`` evaluates them on the same path as learned agents.
"""

from __future__ import annotations

import torch
from torch import Tensor

from edpc_ray.envs.food_collection import N_ACTIONS, GameState, _cdist

STEER_GAIN = 4.0  # proportional gain on the distance to the target food
STEER_DAMPING = 0.6  # velocity feedback, so agents stop on the food instead of overshooting
CLAIM_PENALTY = 10.0  # larger than any distance in the world: ranks unclaimed foods after claimed ones


def greedy_assignment(agent_pos: Tensor, food_pos: Tensor) -> Tensor:
    """Target food per agent [B, N]: repeatedly match the closest free (agent, food) pair.

    N rounds of a batched argmin over [B, N, L]; agents beyond L share the nearest food.
    """
    b, n, _ = agent_pos.shape
    dist = _cdist(agent_pos, food_pos).clone()  # [B, N, L]
    n_foods = dist.shape[-1]
    target = dist.argmin(-1)  # fallback when N > L
    rows = torch.arange(b, device=agent_pos.device)
    for _ in range(min(n, n_foods)):
        flat = dist.reshape(b, -1).argmin(-1)
        agent, food = flat // n_foods, flat % n_foods
        target[rows, agent] = food
        dist[rows, agent, :] = float("inf")
        dist[rows, :, food] = float("inf")
    return target


def scripted_actions(state: GameState) -> Tensor:
    """Steer every agent to its greedily assigned food with a damped proportional controller, [B, N, 5]."""
    return steer_to(state, greedy_assignment(state.agent_pos, state.food_pos))


def nearest_food_actions(state: GameState) -> Tensor:
    """Every agent steers to its own nearest food, [B, N, 5]: what the per-agent distance term alone asks for,
    with no coordination (two agents nearest the same food both go there)."""
    return steer_to(state, _cdist(state.agent_pos, state.food_pos).argmin(-1))


def claimed_food_actions(state: GameState) -> Tensor:
    """A decentralised heuristic, [B, N, 5]: each agent steers to the nearest food it is the closest agent to;
    if it is the closest to none, to the food whose closest agent is least ahead of it (smallest margin
    |d| - d_other). A function of the agent's own observation (the food-relation features of ``nets``), so a
    policy with those features can express it."""
    dist = _cdist(state.agent_pos, state.food_pos)  # [B, N, L]
    n = dist.shape[1]
    if n == 1:
        return nearest_food_actions(state)
    self_mask = torch.eye(n, dtype=torch.bool, device=dist.device).view(1, n, n, 1)
    d_other = dist.unsqueeze(1).expand(-1, n, -1, -1).masked_fill(self_mask, float("inf")).amin(2)  # [B, N, L]
    margin = dist - d_other
    far = CLAIM_PENALTY + margin  # every unclaimed food ranks behind every claimed one
    return steer_to(state, torch.where(margin < 0, dist, far).argmin(-1))


def steer_to(state: GameState, target: Tensor) -> Tensor:
    """Actions [B, N, 5] steering each agent to food ``target`` [B, N] with a damped proportional controller."""
    goal = torch.gather(state.food_pos, 1, target.unsqueeze(-1).expand(-1, -1, 2))
    u = STEER_GAIN * (goal - state.agent_pos) - STEER_DAMPING * state.agent_vel
    u = u.clamp(-1.0, 1.0)
    zero = torch.zeros_like(u[..., 0])
    return torch.stack([zero, u[..., 0].clamp(min=0), (-u[..., 0]).clamp(min=0),
                        u[..., 1].clamp(min=0), (-u[..., 1]).clamp(min=0)], -1)  # fmt: skip


def uniform_actions(batch: int, n_agents: int, generator: torch.Generator, device: torch.device) -> Tensor:
    """Each action component U(0, 1), as a random Box(0, 1, (5,)) action."""
    return torch.rand(batch, n_agents, N_ACTIONS, generator=generator, device=device)
