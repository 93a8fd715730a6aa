"""Pairwise geometry of B games, computed once per step for the rewards, the observations and the contacts.

Shapes: M games (any leading batch shape folded into one dim), N agents, L foods.
Speed tricks, each held bit for bit against the plain broadcasting of ``edpc_ray.envs.reference`` by
tests/test_env_reference.py:
- relative positions come from matmuls with 0/1 matrices (``tiled``): products with 0 or 1 and sums of exact
  zeros round nothing, so they have the bits of the plain subtraction without slow broadcasts over a last dim of
  2. Where a matmul may round (float32 matmul precision below "highest", CPU autocast) an exact copy replaces it;
- the 0/1 matrices are cached per (n, block, device, dtype);
- the others' block of the observation drops the diagonal by view arithmetic instead of a boolean mask;
- only pairs of agents closer than CONTACT_CUTOFF are listed (``close_pairs``) for the contact forces.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import torch
from torch import Tensor

from edpc_ray.envs.core.world import CONTACT_CUTOFF
from edpc_ray.envs.obs import FOOD_DIM, OTHER_DIM, EntityObs


class Pairs(NamedTuple):
    """Ordered pairs (i, j), i != j, of agents of a game closer than CONTACT_CUTOFF, in (game, i, j) order."""

    first: Tensor  # [P] int64, b * N + i
    second: Tensor  # [P] int64, b * N + j
    dist: Tensor  # [P] |p_i - p_j|


class Geometry(NamedTuple):
    obs: EntityObs
    agent_dist_sq: Tensor  # [M, N, N], +inf on the diagonal
    food_dist_sq: Tensor  # [M, N, L]


@functools.lru_cache(maxsize=64)
def _tile(n: int, block: int, device: torch.device, dtype: torch.dtype) -> Tensor:
    """[2, block*n] of 0/1: (x, y) -> (x, y, 0, ...) repeated for n entities of ``block`` features."""
    tile = torch.zeros(2, block * n, device=device, dtype=dtype)
    for c in range(2):  # setup only, not on the step path
        tile[c, c::block] = 1
    return tile


def tiled(xy: Tensor, n: int, block: int) -> Tensor:
    """[K, 2] -> [K, block*n]: (x, y, 0, ...) repeated n times, exactly (no rounding)."""
    exact_matmul = torch.get_float32_matmul_precision() == "highest" and not torch.is_autocast_enabled("cpu")
    if xy.device.type == "cpu" and exact_matmul:  # (bf16 / tf32 matmuls would round)
        return xy @ _tile(n, block, xy.device, xy.dtype)  # ~5x faster than the copy below on CPU
    padded = torch.nn.functional.pad(xy, (0, block - 2)) if block > 2 else xy
    return padded.unsqueeze(1).expand(-1, n, block).reshape(xy.shape[0], block * n)


def lead(x: Tensor, last: int) -> tuple[Tensor, torch.Size]:
    """Fold any leading batch shape into one dim: [..., K, last] -> [M, K, last], and the leading shape."""
    return x.reshape(-1, *x.shape[-2:-1], last), x.shape[:-2]


def agent_geometry(agent_pos: Tensor, agent_vel: Tensor) -> tuple[Tensor, Tensor]:
    """[M, N, 2] states -> others [M, N, N-1, 4] and squared distances [M, N, N] (+inf on the diagonal)."""
    m, n, _ = agent_pos.shape
    # dense[b, i, 4j:4j+4] = (p_j - p_i, v_j) for every (i, j), the diagonal included
    pos_vel = torch.cat([agent_pos, agent_vel], -1).view(m, 1, 4 * n)
    dense = pos_vel - tiled(agent_pos.reshape(m * n, 2), n, OTHER_DIM).view(m, n, 4 * n)
    square = (dense * dense).view(m, n, n, 4)
    dist_sq = square[..., 0] + square[..., 1]  # [M, N, N]
    dist_sq.diagonal(dim1=1, dim2=2).fill_(float("inf"))  # an agent does not touch itself
    # drop the diagonal blocks: of the N^2 blocks skip the first, view (N-1, N+1) blocks, keep N per row
    others = dense.view(m, n * n * 4)[:, 4:].view(m, n - 1, 4 * (n + 1))[:, :, : 4 * n]
    return others.reshape(m, n, n - 1, 4).contiguous(), dist_sq  # (a view only when N = 2)


def food_geometry(agent_pos: Tensor, food_pos: Tensor) -> tuple[Tensor, Tensor]:
    """[M, N, 2], [M, L, 2] -> foods relative to each agent [M, N, L, 2], squared distances [M, N, L]."""
    m, n, _ = agent_pos.shape
    n_foods = food_pos.shape[1]
    tiles = tiled(agent_pos.reshape(m * n, 2), n_foods, FOOD_DIM).view(m, n, 2 * n_foods)
    foods = food_pos.reshape(m, 1, 2 * n_foods) - tiles  # [M, N, 2L]: f_l - p_i
    square = (foods * foods).view(m, n, n_foods, 2)
    return foods.view(m, n, n_foods, 2), square[..., 0] + square[..., 1]


def geometry(agent_pos: Tensor, agent_vel: Tensor, food_pos: Tensor) -> Geometry:
    """Observations and squared distances of [M, N, 2] / [M, L, 2] states, from one pass."""
    others, agent_dist_sq = agent_geometry(agent_pos, agent_vel)
    foods, food_dist_sq = food_geometry(agent_pos, food_pos)
    self_ = torch.cat([agent_vel, agent_pos], -1)
    return Geometry(EntityObs(self_, foods, others), agent_dist_sq, food_dist_sq)


def close_pairs(agent_dist_sq: Tensor) -> Pairs:
    """The ordered pairs closer than CONTACT_CUTOFF of [M, N, N] squared distances (diagonal +inf)."""
    n = agent_dist_sq.shape[-1]
    game, i, j = (agent_dist_sq < CONTACT_CUTOFF**2).nonzero().unbind(1)  # in (game, i, j) order
    base = game * n
    return Pairs(base + i, base + j, agent_dist_sq[game, i, j].sqrt())


def agent_dist_sq(agent_pos: Tensor) -> Tensor:
    """[M, N, N] squared distances between the agents of [M, N, 2] positions, +inf on the diagonal."""
    return agent_geometry(agent_pos, torch.zeros_like(agent_pos))[1]


def exact_cdist(a: Tensor, b: Tensor) -> Tensor:
    """Exact Euclidean distances [B, N, L] (torch.cdist's matmul path loses precision near zero)."""
    return (a.unsqueeze(-2) - b.unsqueeze(-3)).square().sum(-1).sqrt()
