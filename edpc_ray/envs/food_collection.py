"""Batched food-collection game (EPC's ``food_collect`` scenario) as torch tensors.

B games x N agents x L foods advance in lockstep on any device; this module is the single source of truth for
the dynamics, rewards and observations (the PettingZoo view, replay and learner call it). Numbers follow
DESIGN.md "The game"; where the paper's text and EPC's code differ the paper is the default, EPC an option.
Shapes: ``agent_pos``/``agent_vel`` [B, N, 2], ``food_pos`` [B, L, 2], actions [B, N, 5], rewards [B, N].

Speed: no Python loop over games, agents or foods; a step computes the pairwise geometry once for the rewards,
the observations and the next step's contact forces (only pairs closer than CONTACT_CUTOFF are evaluated).
Relative positions come from matmuls with 0/1 matrices (``_tiled``): products with 0 or 1 and sums of exact
zeros round nothing, so they have the bits of the plain subtraction without slow broadcasts over a last dim of 2.
"""

from __future__ import annotations

import functools
import numbers
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor

from edpc_ray.envs.uncertainty import RewardNoise
from edpc_ray.seeding import derive_seed, torch_generator

WORLD_BOUND = 1.0  # positions clamped to [-1, 1]^2
DT = 0.1
DAMPING = 0.25
CONTACT_FORCE = 100.0  # MPE soft contact
CONTACT_MARGIN = 1e-3
AGENT_RADIUS = 0.05
AGENT_MASS = 1.0
AGENT_ACCEL = 4.0
MAX_SPEED = 4.0
FOOD_RADIUS = 0.03
AGENT_START = 1.0  # U(-1, 1)^2
FOOD_START = 0.9  # U(-0.9, 0.9)^2
OCCUPANCY_DIST = 0.08  # EPC food_collect: agent radius + food radius
COLLISION_DIST = 0.10  # two agent radii
EPISODE_LENGTH = 25
N_ACTIONS = 5  # no-op, +x, -x, +y, -y
SELF_DIM = 4  # own velocity (2), own position (2)
FOOD_DIM = 2  # food position relative to the observer
OTHER_DIM = 4  # other agent's position relative to the observer (2), its velocity (2)
# Pairs farther apart than this feel no contact force: softplus(-(d - 0.1) / 1e-3) * 1e-3 is below 1e-60 there
# (exactly 0 in float32, which underflows past d = 0.204), so only closer pairs are evaluated.
CONTACT_CUTOFF = 0.25

COLLISION_PENALTIES = ("paper", "epc")


@dataclass(frozen=True, kw_only=True)
class GameConfig:
    """The game's options (section ``env`` of the run config)."""

    n_agents: int = 3  # N
    n_foods: int | None = None  # L; None means L = N
    episode_length: int = EPISODE_LENGTH
    collision_penalty: str = "paper"  # "paper": -6/N per contact; "epc": EPC's code, -3/N
    occupancy_bonus: bool = False  # EPC's extra reward 10 - 2t/26 when every food is occupied
    noise_rate: float = 0.0  # sigma of the reward uncertainty
    truncation: float = 2.0  # theta of the reward uncertainty

    def __post_init__(self) -> None:
        _check_int("env.n_agents", self.n_agents, 1)
        if self.n_foods is not None:
            _check_int("env.n_foods", self.n_foods, 1)
        _check_int("env.episode_length", self.episode_length, 1)
        if self.collision_penalty not in COLLISION_PENALTIES:
            raise ValueError(
                f"env.collision_penalty must be one of {COLLISION_PENALTIES}, got {self.collision_penalty!r}"
            )
        if not isinstance(self.occupancy_bonus, bool):
            raise ValueError(f"env.occupancy_bonus must be true or false, got {self.occupancy_bonus!r}")
        RewardNoise(self.noise_rate, self.truncation)  # validates both

    @property
    def foods(self) -> int:
        return self.n_agents if self.n_foods is None else self.n_foods

    @property
    def collision_reward(self) -> float:
        """Reward per contact for each agent of a colliding pair."""
        return (-6.0 if self.collision_penalty == "paper" else -3.0) / self.n_agents

    @property
    def obs_dim(self) -> int:
        return flat_obs_dim(self.n_agents, self.foods)

    def with_agents(self, n_agents: int) -> GameConfig:
        """The same game for another population size (L follows N unless fixed)."""
        return GameConfig(**{**self.__dict__, "n_agents": n_agents})


def _check_int(name: str, value: object, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


class GameState(NamedTuple):
    """Everything that determines the future of B games; step is shared (games run in lockstep)."""

    agent_pos: Tensor  # [B, N, 2]
    agent_vel: Tensor  # [B, N, 2]
    food_pos: Tensor  # [B, L, 2]
    step: int  # steps taken in the current episode


class EntityObs(NamedTuple):
    """Observation of every agent, one tensor per entity kind (what the attention networks read)."""

    self_: Tensor  # [..., N, 4]: own velocity, own position
    foods: Tensor  # [..., N, L, 2]: each food's position relative to the agent
    others: Tensor  # [..., N, N-1, 4]: each other agent's relative position and velocity


class StepOutput(NamedTuple):
    obs: EntityObs
    reward: Tensor  # [B, N] what the agents receive: r + sigma * z (equals true_reward when sigma = 0)
    true_reward: Tensor  # [B, N] r, for evaluation only
    truncated: bool  # the episode reached its length; call reset


class _Pairs(NamedTuple):
    """Ordered pairs (i, j), i != j, of agents of a game closer than CONTACT_CUTOFF, in (game, i, j) order."""

    first: Tensor  # [P] int64, b * N + i
    second: Tensor  # [P] int64, b * N + j
    dist: Tensor  # [P] |p_i - p_j|


class _Geometry(NamedTuple):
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


def _tiled(xy: Tensor, n: int, block: int) -> Tensor:
    """[K, 2] -> [K, block*n]: (x, y, 0, ...) repeated n times, exactly (no rounding)."""
    exact_matmul = torch.get_float32_matmul_precision() == "highest" and not torch.is_autocast_enabled("cpu")
    if xy.device.type == "cpu" and exact_matmul:  # (bf16 / tf32 matmuls would round)
        return xy @ _tile(n, block, xy.device, xy.dtype)  # ~5x faster than the copy below on CPU
    padded = torch.nn.functional.pad(xy, (0, block - 2)) if block > 2 else xy
    return padded.unsqueeze(1).expand(-1, n, block).reshape(xy.shape[0], block * n)


def flat_obs_dim(n_agents: int, n_foods: int) -> int:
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


def _lead(x: Tensor, last: int) -> tuple[Tensor, torch.Size]:
    """Fold any leading batch shape into one dim: [..., K, last] -> [M, K, last]."""
    return x.reshape(-1, *x.shape[-2:-1], last), x.shape[:-2]


def _agent_geometry(agent_pos: Tensor, agent_vel: Tensor) -> tuple[Tensor, Tensor]:
    """[M, N, 2] states -> others [M, N, N-1, 4] and squared distances [M, N, N] (+inf on the diagonal)."""
    m, n, _ = agent_pos.shape
    # dense[b, i, 4j:4j+4] = (p_j - p_i, v_j) for every (i, j), the diagonal included
    pos_vel = torch.cat([agent_pos, agent_vel], -1).view(m, 1, 4 * n)
    dense = pos_vel - _tiled(agent_pos.reshape(m * n, 2), n, OTHER_DIM).view(m, n, 4 * n)
    square = (dense * dense).view(m, n, n, 4)
    dist_sq = square[..., 0] + square[..., 1]  # [M, N, N]
    dist_sq.diagonal(dim1=1, dim2=2).fill_(float("inf"))  # an agent does not touch itself
    # drop the diagonal blocks: of the N^2 blocks skip the first, view (N-1, N+1) blocks, keep N per row
    others = dense.view(m, n * n * 4)[:, 4:].view(m, n - 1, 4 * (n + 1))[:, :, : 4 * n]
    return others.reshape(m, n, n - 1, 4).contiguous(), dist_sq  # (a view only when N = 2)


def _food_geometry(agent_pos: Tensor, food_pos: Tensor) -> tuple[Tensor, Tensor]:
    """[M, N, 2], [M, L, 2] -> foods relative to each agent [M, N, L, 2], squared distances [M, N, L]."""
    m, n, _ = agent_pos.shape
    n_foods = food_pos.shape[1]
    tiled = _tiled(agent_pos.reshape(m * n, 2), n_foods, FOOD_DIM).view(m, n, 2 * n_foods)
    foods = food_pos.reshape(m, 1, 2 * n_foods) - tiled  # [M, N, 2L]: f_l - p_i
    square = (foods * foods).view(m, n, n_foods, 2)
    return foods.view(m, n, n_foods, 2), square[..., 0] + square[..., 1]


def _geometry(agent_pos: Tensor, agent_vel: Tensor, food_pos: Tensor) -> _Geometry:
    """Observations and squared distances of [M, N, 2] / [M, L, 2] states, from one pass."""
    others, agent_dist_sq = _agent_geometry(agent_pos, agent_vel)
    foods, food_dist_sq = _food_geometry(agent_pos, food_pos)
    self_ = torch.cat([agent_vel, agent_pos], -1)
    return _Geometry(EntityObs(self_, foods, others), agent_dist_sq, food_dist_sq)


def _close_pairs(agent_dist_sq: Tensor) -> _Pairs:
    """The ordered pairs closer than CONTACT_CUTOFF of [M, N, N] squared distances (diagonal +inf)."""
    n = agent_dist_sq.shape[-1]
    game, i, j = (agent_dist_sq < CONTACT_CUTOFF**2).nonzero().unbind(1)  # in (game, i, j) order
    base = game * n
    return _Pairs(base + i, base + j, agent_dist_sq[game, i, j].sqrt())


def _agent_dist_sq(agent_pos: Tensor) -> Tensor:
    return _agent_geometry(agent_pos, torch.zeros_like(agent_pos))[1]


def _contact_into(force: Tensor, flat_pos: Tensor, pairs: _Pairs) -> Tensor:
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
    pos, _ = _lead(agent_pos, 2)
    pairs = _close_pairs(_agent_dist_sq(pos))
    force = _contact_into(torch.zeros_like(pos).view(-1, 2), pos.reshape(-1, 2), pairs)
    return force.view(agent_pos.shape)


def action_force(actions: Tensor) -> Tensor:
    """u = (a1 - a2, a3 - a4) * acceleration, [..., N, 2] from [..., N, 5]."""
    return (actions[..., 1::2] - actions[..., 2::2]) * AGENT_ACCEL  # (a1, a3) - (a2, a4)


def _integrate(agent_pos: Tensor, agent_vel: Tensor, actions: Tensor, pairs: _Pairs) -> tuple[Tensor, Tensor]:
    """MPE integrate_state on [M, N, 2]: damp, add force/mass*dt, clip speed, move, clamp to the world."""
    flat_pos = agent_pos.reshape(-1, 2)
    force = action_force(actions.reshape(-1, N_ACTIONS))
    if pairs.first.numel():  # the shape of nonzero's output, no device sync
        force = _contact_into(force, flat_pos, pairs)
    vel = agent_vel.reshape(-1, 2) * (1 - DAMPING) + force * (DT / AGENT_MASS)
    square = vel * vel
    speed = (square[:, 0] + square[:, 1]).sqrt().unsqueeze(1)
    # MPE: v / speed * max_speed when speed > max_speed; dividing by speed / 4 (exact) rounds the same way
    vel = vel / (speed * (1 / MAX_SPEED)).clamp_(min=1.0)
    pos = (flat_pos + vel * DT).clamp_(-WORLD_BOUND, WORLD_BOUND)
    return pos.view(agent_pos.shape), vel.view(agent_pos.shape)


def physics_step(agent_pos: Tensor, agent_vel: Tensor, actions: Tensor) -> tuple[Tensor, Tensor]:
    """MPE integrate_state on [..., N, 2]: damp, add force/mass*dt, clip speed, move, clamp to the world."""
    pos, _ = _lead(agent_pos, 2)
    pairs = _close_pairs(_agent_dist_sq(pos))
    new_pos, new_vel = _integrate(pos, agent_vel.reshape(pos.shape), actions, pairs)
    return new_pos.view(agent_pos.shape), new_vel.view(agent_pos.shape)


class RewardTerms(NamedTuple):
    """What the reward is made of, per state (also what the demo and the renderer show)."""

    occupied: Tensor  # [..., L] bool: some agent within OCCUPANCY_DIST of the food
    contacts: Tensor  # [..., N] float: agents within COLLISION_DIST of the agent
    nearest_food: Tensor  # [..., N] distance to the nearest food


def _terms(geo: _Geometry, pairs: _Pairs) -> RewardTerms:
    m, n, _ = geo.food_dist_sq.shape
    # sqrt is monotone, so the min of the distances is the sqrt of the min of their squares (same bits)
    occupied = geo.food_dist_sq.amin(-2).sqrt_() < OCCUPANCY_DIST  # [M, L]
    touching = (pairs.dist < COLLISION_DIST).to(geo.food_dist_sq.dtype)
    contacts = torch.zeros(m * n, dtype=touching.dtype, device=touching.device).index_add_(0, pairs.first, touching)
    return RewardTerms(occupied, contacts.view(m, n), geo.food_dist_sq.amin(-1).sqrt_())


def _rewards(terms: RewardTerms, step: int, config: GameConfig) -> Tensor:
    n = terms.contacts.shape[-1]
    dtype = terms.contacts.dtype
    n_occupied = terms.occupied.sum(-1, keepdim=True, dtype=dtype)  # [M, 1]
    reward = 6.0 / n * n_occupied + config.collision_reward * terms.contacts - terms.nearest_food
    if config.occupancy_bonus:
        reward = reward + terms.occupied.all(-1, keepdim=True).to(dtype) * (10.0 - 2.0 * step / 26.0)
    return reward


def reward_terms(agent_pos: Tensor, food_pos: Tensor) -> RewardTerms:
    """Occupied foods, contacts and nearest-food distances of states [..., N, 2] / [..., L, 2]."""
    pos, lead = _lead(agent_pos, 2)
    geo = _geometry(pos, torch.zeros_like(pos), food_pos.reshape(pos.shape[0], -1, 2))
    return RewardTerms(*(x.view(*lead, -1) for x in _terms(geo, _close_pairs(geo.agent_dist_sq))))


def rewards(agent_pos: Tensor, food_pos: Tensor, step: int, config: GameConfig) -> Tensor:
    """True reward of every agent in the state reached by the ``step``-th step (0-based), [..., N].

    + 6/N to every agent per occupied food; collision_reward per agent of each colliding pair;
    - distance to the nearest food; optionally EPC's bonus when every food is occupied.
    """
    return _rewards(reward_terms(agent_pos, food_pos), step, config)


def _cdist(a: Tensor, b: Tensor) -> Tensor:
    """Exact Euclidean distances [B, N, L] (torch.cdist's matmul path loses precision near zero)."""
    return (a.unsqueeze(-2) - b.unsqueeze(-3)).square().sum(-1).sqrt()


def observe(agent_pos: Tensor, agent_vel: Tensor, food_pos: Tensor) -> EntityObs:
    """Entity-structured observation of every agent; works on any leading batch shape."""
    pos, lead = _lead(agent_pos, 2)
    obs = _geometry(pos, agent_vel.reshape(pos.shape), food_pos.reshape(pos.shape[0], -1, 2)).obs
    return EntityObs(*(x.view(*lead, *x.shape[1:]) for x in obs))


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
        _check_int("batch_size", batch_size, 1)
        self.config = config
        self.batch_size = batch_size
        self.device = torch.device(device)
        self.check = check
        self.noise = RewardNoise(config.noise_rate, config.truncation)
        self._cache: tuple[GameState, _Pairs] | None = None
        self.seed(seed)
        self.state = reset_state(batch_size, config.n_agents, config.foods, self._world_rng, self.device)

    @property
    def n_agents(self) -> int:
        return self.config.n_agents

    def seed(self, seed: int) -> None:
        """Re-seed the world's and the noise's generators (two independent streams)."""
        _check_int("seed", seed, 0)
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
        geo = _geometry(s.agent_pos, s.agent_vel, s.food_pos)
        self._cache = (s, _close_pairs(geo.agent_dist_sq))
        return geo.obs

    def step(self, actions: Tensor) -> StepOutput:
        """Advance every game one step with actions [B, N, 5]."""
        if self.check:
            check_actions(actions, self.batch_size, self.config.n_agents)
        s = self.state
        if self._cache is None or self._cache[0] is not s:  # state set from outside, or never observed
            self._cache = (s, _close_pairs(_agent_dist_sq(s.agent_pos)))
        actions = actions.detach().to(device=s.agent_pos.device, dtype=s.agent_pos.dtype)
        pos, vel = _integrate(s.agent_pos, s.agent_vel, actions, self._cache[1])
        geo = _geometry(pos, vel, s.food_pos)
        pairs = _close_pairs(geo.agent_dist_sq)
        true_reward = _rewards(_terms(geo, pairs), s.step, self.config)
        reward = self.noise.apply(true_reward, self._noise_rng)
        self.state = GameState(pos, vel, s.food_pos, s.step + 1)
        self._cache = (self.state, pairs)
        return StepOutput(geo.obs, reward, true_reward, self.state.step >= self.config.episode_length)
