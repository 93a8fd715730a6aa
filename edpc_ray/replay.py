"""Replay of joint transitions as preallocated tensors; observations derive from stored game states.

Storing the state (positions, velocities, foods) instead of N observations per agent keeps a transition at
O(N + L) floats instead of O(N (N + L)), and the sampled observations come from the same ``observe`` the
games use when acting.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from edpc_ray.config import ConfigError
from edpc_ray.envs.food_collection import N_ACTIONS, EntityObs, GameState, observe

DTYPE = torch.float32  # every buffer


STEP_DTYPE = torch.int32  # the episode step of each transition (n-step chains), as wide as DTYPE


def transition_layout(n_agents: int, n_foods: int) -> dict[str, tuple[int, ...]]:
    """Shape of one stored transition per buffer (what ``Replay`` allocates, ``capacity`` rows each)."""
    return {
        "pos": (n_agents, 2), "vel": (n_agents, 2), "next_pos": (n_agents, 2), "next_vel": (n_agents, 2),
        "food": (n_foods, 2), "actions": (n_agents, N_ACTIONS), "reward": (n_agents,), "step": (),
    }  # fmt: skip


def replay_nbytes(capacity: int, n_agents: int, n_foods: int) -> int:
    """Bytes a replay of ``capacity`` transitions allocates."""
    floats = sum(math.prod(shape) for shape in transition_layout(n_agents, n_foods).values())
    return capacity * floats * DTYPE.itemsize


def available_bytes(device: torch.device | str = "cpu") -> int:
    """Memory free for new allocations: psutil's ``available`` on the host, the CUDA driver's free bytes on a GPU."""
    device = torch.device(device)
    if device.type == "cuda":
        return int(torch.cuda.mem_get_info(device)[0])
    import psutil

    return int(psutil.virtual_memory().available)


def check_memory(needed: int, what: str, device: torch.device | str = "cpu") -> None:
    """Refuse ``needed`` bytes that do not fit the memory available now (a clear error, not the allocator's)."""
    available = available_bytes(device)
    if needed > available:
        raise ConfigError(
            f"{what} needs {needed:,} bytes ({needed / 2**30:.1f} GiB) of {torch.device(device).type} memory, "
            f"but {available:,} bytes ({available / 2**30:.1f} GiB) are available; lower learner.replay_capacity"
        )


class Chain(NamedTuple):
    """The K = n_step - 1 transitions after each sampled one in the same game (n-step returns).

    Step k of sample m is the transition k steps later; ``mask[m, k - 1]`` is 1 where that step is part of m's
    chain (chains stop at the episode's end and at the newest stored step), and the batch's ``next_obs`` is then
    the state after the chain's last step: y = sum_k gamma^k r_{t+k} + gamma^steps Q'(s_{t+steps}).
    """

    obs: EntityObs  # leading [M * K, N] (sample-major)
    actions: Tensor  # [M * K, N, 5]
    reward: Tensor  # [M, K, N] the received (noisy) reward
    mask: Tensor  # [M, K] 1.0 where the step belongs to the chain, else 0.0
    steps: Tensor  # [M] transitions in the chain, 1 + mask.sum(1) (the exponent of the bootstrap's gamma)


class Batch(NamedTuple):
    obs: EntityObs  # leading [M, N]
    actions: Tensor  # [M, N, 5]
    reward: Tensor  # [M, N] the received (noisy) reward
    next_obs: EntityObs  # [M, N]: after the transition, or after the chain's last step when ``chain`` is given
    chain: Chain | None = None


class Replay:
    """Ring buffer of ``capacity`` transitions of games with N agents and L foods."""

    def __init__(
        self, capacity: int, n_agents: int, n_foods: int, generator: torch.Generator, device: torch.device
    ) -> None:
        if capacity < 1:
            raise ValueError(f"learner.replay_capacity must be >= 1, got {capacity}")
        self.capacity, self.generator, self.device = capacity, generator, device
        check_memory(
            replay_nbytes(capacity, n_agents, n_foods),
            f"learner.replay_capacity={capacity:,} (a replay of {n_agents} agents and {n_foods} foods)",
            device,
        )
        # uninitialised: rows are read only once written (sample < size)
        layout = transition_layout(n_agents, n_foods)
        self.pos, self.vel, self.next_pos, self.next_vel, self.food, self.actions, self.reward = (
            torch.empty(capacity, *layout[name], dtype=DTYPE, device=device)
            for name in ("pos", "vel", "next_pos", "next_vel", "food", "actions", "reward")
        )
        self.step = torch.empty(capacity, dtype=STEP_DTYPE, device=device)  # episode step of ``state``
        self.size = 0
        self._next = 0
        self.games = 0  # transitions per add (B games in lockstep: game b's next step is B rows on); -1: mixed

    def __len__(self) -> int:
        return self.size

    def add(self, state: GameState, actions: Tensor, reward: Tensor, next_state: GameState) -> None:
        """Append B transitions at once (state tensors [B, ...])."""
        b = actions.shape[0]
        if b > self.capacity:
            raise ValueError(f"a step of {b} games does not fit a replay of capacity {self.capacity}")
        idx = (self._next + torch.arange(b, device=self.device)) % self.capacity
        for store, value in (
            (self.pos, state.agent_pos), (self.vel, state.agent_vel), (self.food, state.food_pos),
            (self.actions, actions), (self.reward, reward),
            (self.next_pos, next_state.agent_pos), (self.next_vel, next_state.agent_vel),
        ):  # fmt: skip
            store.index_copy_(0, idx, value.to(store.dtype))
        self.step.index_fill_(0, idx, int(state.step))
        self.games = b if self.games in (0, b) else -1
        self._next = (self._next + b) % self.capacity
        self.size = min(self.size + b, self.capacity)

    def sample(self, batch_size: int, n_step: int = 1) -> Batch:
        """``batch_size`` transitions drawn uniformly; with ``n_step`` > 1 each also brings its ``Chain`` of the
        next n_step - 1 steps of the same game (shorter at the episode's end and at the newest stored step)."""
        if self.size == 0:
            raise RuntimeError("cannot sample from an empty replay")
        idx = torch.randint(self.size, (batch_size,), generator=self.generator, device=self.device)
        food = self.food[idx]
        obs = observe(self.pos[idx], self.vel[idx], food)
        if n_step == 1:
            return Batch(
                obs, self.actions[idx], self.reward[idx], observe(self.next_pos[idx], self.next_vel[idx], food)
            )
        if self.games < 1:
            raise RuntimeError("n-step chains need every add to hold the same number of games")
        k = torch.arange(1, n_step, device=self.device)  # [K]
        later = (self._next - 1 - idx) % self.capacity  # transitions stored after each sampled one
        pos = (idx.unsqueeze(1) + k * self.games) % self.capacity  # [M, K]: the same game, k steps on
        linked = (k * self.games <= later.unsqueeze(1)) & (self.step[pos] == self.step[idx].unsqueeze(1) + k)
        mask = linked.int().cummin(1).values  # a chain ends at its first break
        steps = 1 + mask.sum(1)
        pos = torch.where(mask.bool(), pos, idx.unsqueeze(1))  # steps off the chain read a stored row (masked out)
        last = (idx + (steps - 1) * self.games) % self.capacity  # the chain's last transition
        m, n_agents = idx.shape[0], self.pos.shape[1]
        flat = pos.reshape(-1)
        chain = Chain(
            observe(self.pos[flat], self.vel[flat], food.repeat_interleave(n_step - 1, 0)),
            self.actions[flat],
            self.reward[flat].view(m, n_step - 1, n_agents),
            mask.to(DTYPE),
            steps,
        )
        return Batch(obs, self.actions[idx], self.reward[idx], observe(self.next_pos[last], self.next_vel[last], food),
                     chain)  # fmt: skip
