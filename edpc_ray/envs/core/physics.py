"""MPE's integration and soft contact on B games of N agents (foods do not collide and never move).

Shapes: ``agent_pos`` / ``agent_vel`` [..., N, 2], actions [..., N, 5]; inside, M games folded into one dim.
"""

from __future__ import annotations

import torch
from torch import Tensor

from edpc_ray.envs.core.geometry import Pairs, agent_dist_sq, close_pairs, lead
from edpc_ray.envs.core.world import (
    AGENT_ACCEL,
    AGENT_MASS,
    AGENT_RADIUS,
    CONTACT_FORCE,
    CONTACT_MARGIN,
    DAMPING,
    DT,
    MAX_SPEED,
    WORLD_BOUND,
)
from edpc_ray.envs.obs import N_ACTIONS


def contact_into(force: Tensor, flat_pos: Tensor, pairs: Pairs) -> Tensor:
    """Add MPE's soft contact forces to ``force`` [M*N, 2] in place, in MPE's order (pairs by increasing j).

    MPE core.get_collision_force: penetration = logaddexp(0, -(d - d_min) / k) * k and
    force = contact_force * (p_i - p_j) / d * penetration. The per-pair factor is computed in float64 and
    rounded once, so it does not depend on where a pair falls in the vector lanes (game 0 of a batch and a
    single game agree bit for bit); softplus's linear branch above 20 is exact in float32. Coinciding agents
    (d = 0, NaN in MPE) feel no force.
    """
    delta = flat_pos.index_select(0, pairs.first) - flat_pos.index_select(0, pairs.second)  # [P, 2]
    dist = pairs.dist.double()
    penetration = torch.nn.functional.softplus((2 * AGENT_RADIUS - dist) / CONTACT_MARGIN)
    factor = penetration * (CONTACT_MARGIN * CONTACT_FORCE) / dist.clamp_min(1e-30)
    return force.index_add_(0, pairs.first, delta * factor.to(delta.dtype).unsqueeze(1))


def contact_forces(agent_pos: Tensor) -> Tensor:
    """MPE soft contact between every pair of agents, [..., N, 2] (foods do not collide)."""
    pos, _ = lead(agent_pos, 2)
    pairs = close_pairs(agent_dist_sq(pos))
    force = contact_into(torch.zeros_like(pos).view(-1, 2), pos.reshape(-1, 2), pairs)
    return force.view(agent_pos.shape)


def action_force(actions: Tensor) -> Tensor:
    """u = (a1 - a2, a3 - a4) * acceleration, [..., N, 2] from [..., N, 5]."""
    return (actions[..., 1::2] - actions[..., 2::2]) * AGENT_ACCEL  # (a1, a3) - (a2, a4)


def integrate(agent_pos: Tensor, agent_vel: Tensor, actions: Tensor, pairs: Pairs) -> tuple[Tensor, Tensor]:
    """MPE integrate_state on [M, N, 2] with the close ``pairs`` of ``agent_pos``: damp, add force/mass*dt,
    clip speed, move, clamp to the world."""
    flat_pos = agent_pos.reshape(-1, 2)
    force = action_force(actions.reshape(-1, N_ACTIONS))
    if pairs.first.numel():  # the shape of nonzero's output, no device sync
        force = contact_into(force, flat_pos, pairs)
    vel = agent_vel.reshape(-1, 2) * (1 - DAMPING) + force * (DT / AGENT_MASS)
    square = vel * vel
    speed = (square[:, 0] + square[:, 1]).sqrt().unsqueeze(1)
    # MPE: v / speed * max_speed when speed > max_speed; dividing by speed / 4 (exact) rounds the same way
    vel = vel / (speed * (1 / MAX_SPEED)).clamp_(min=1.0)
    pos = (flat_pos + vel * DT).clamp_(-WORLD_BOUND, WORLD_BOUND)
    return pos.view(agent_pos.shape), vel.view(agent_pos.shape)


def physics_step(agent_pos: Tensor, agent_vel: Tensor, actions: Tensor) -> tuple[Tensor, Tensor]:
    """MPE integrate_state on [..., N, 2]: damp, add force/mass*dt, clip speed, move, clamp to the world."""
    pos, _ = lead(agent_pos, 2)
    pairs = close_pairs(agent_dist_sq(pos))
    new_pos, new_vel = integrate(pos, agent_vel.reshape(pos.shape), actions, pairs)
    return new_pos.view(agent_pos.shape), new_vel.view(agent_pos.shape)
