"""The fast game core against the plain broadcasting reference step (``edpc_ray.envs.reference``), bit for bit.

Bit for bit, not to a tolerance: every speed trick of the core claims exactness (0/1 matmuls round nothing, the
distance cut-off only drops contact forces that are exactly 0 in float32, the per-pair contact factor is rounded
once from float64, contacts are summed in MPE's order), and the reference makes the same floating-point choices
(see its docstring), so any difference is a bug, not rounding. ``torch.equal`` treats -0.0 as 0.0.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest
import torch

from edpc_ray.envs import food_collection_v0
from edpc_ray.envs.food_collection import (
    FoodCollection,
    GameConfig,
    GameState,
    StepOutput,
    flatten_obs,
    reward_terms,
)
from edpc_ray.envs.reference import ReferenceStep, distances, reference_step
from edpc_ray.envs.uncertainty import RewardNoise
from edpc_ray.seeding import derive_seed, torch_generator

SHAPES = [(1, 1, 1), (3, 1, 4), (2, 2, 2), (5, 3, 3), (4, 3, 7), (6, 6, 6), (3, 12, 4), (2, 24, 24), (1, 5, 1)]


def crowded_state(b: int, n: int, n_foods: int, seed: int) -> GameState:
    """B random games with every hard case: agents piled in a small box (contacts, ties at the thresholds'
    scale), agents exactly on foods and on each other, agents at the walls, speeds above the clip."""
    g = torch.Generator().manual_seed(seed)
    food = torch.rand(b, n_foods, 2, generator=g) * 1.8 - 0.9
    pos = torch.rand(b, n, 2, generator=g) * 0.3 - 0.15  # a crowd around the centre
    wide = torch.rand(b, 1, 1, generator=g) < 0.3  # some games spread over the world instead
    pos = torch.where(wide, torch.rand(b, n, 2, generator=g) * 2 - 1, pos)
    on_food = torch.rand(b, n, 1, generator=g) < 0.3
    on_food |= torch.rand(b, 1, 1, generator=g) < 0.3  # every agent on a food: all foods taken when N >= L
    pos = torch.where(on_food, food[:, torch.arange(n) % n_foods] + torch.randn(b, n, 2, generator=g) * 0.02, pos)
    if n > 1:  # two coinciding agents (d = 0) in half the games
        pos[:, -1] = torch.where(torch.rand(b, 1, generator=g) < 0.5, pos[:, 0], pos[:, -1])
    pos[0, 0] = torch.tensor([1.0, -1.0])  # in a corner
    speed = torch.tensor([0.0, 0.3, 3.0])[torch.randint(3, (b, 1, 1), generator=g)]  # per game; |v| > 4 for some
    vel = torch.randn(b, n, 2, generator=g) * speed
    return GameState(pos.clamp(-1, 1), vel, food, 0)


def random_actions(b: int, n: int, seed: int) -> torch.Tensor:
    """Box(0, 1) actions, one-hot for some agents (pure pushes) and all-equal (u = 0) for others."""
    g = torch.Generator().manual_seed(seed)
    actions = torch.rand(b, n, 5, generator=g)
    one_hot = torch.eye(5)[torch.randint(5, (b, n), generator=g)]
    kind = torch.randint(3, (b, n, 1), generator=g)
    return torch.where(kind == 0, one_hot, torch.where(kind == 1, torch.full_like(actions, 0.5), actions))


def reference_of(state: GameState, actions: torch.Tensor, config: GameConfig) -> ReferenceStep:
    return reference_step(
        state.agent_pos, state.agent_vel, state.food_pos, actions, state.step,
        collision_reward=config.collision_reward, occupancy_bonus=config.occupancy_bonus,
        episode_length=config.episode_length,
    )  # fmt: skip


def assert_same(fast: torch.Tensor, ref: torch.Tensor, what: str) -> None:
    assert fast.shape == ref.shape and fast.dtype == ref.dtype, what
    if not torch.equal(fast, ref):
        worst = (fast.double() - ref.double()).abs().max().item()
        raise AssertionError(f"{what}: differs from the reference (max |diff| {worst:.3g})")


def assert_step_matches(games: FoodCollection, out: StepOutput, ref: ReferenceStep) -> None:
    """The state reached, its observations, each reward term, the total, termination and truncation."""
    s = games.state
    assert_same(s.agent_pos, ref.agent_pos, "positions")
    assert_same(s.agent_vel, ref.agent_vel, "velocities")
    for name, fast, plain in zip(ref.obs._fields, out.obs, ref.obs, strict=True):
        assert_same(fast, plain, f"obs.{name}")
    terms = reward_terms(s.agent_pos, s.food_pos)
    assert_same(terms.occupied, ref.rewards.occupied, "occupied foods")
    assert_same(terms.contacts, ref.rewards.contacts, "contacts")
    assert_same(terms.nearest_food, ref.rewards.nearest_food, "nearest-food distance")
    assert_same(out.true_reward, ref.rewards.total, "true reward")
    assert out.truncated == ref.truncated and not ref.terminated.any()


@pytest.mark.parametrize(("b", "n", "n_foods"), SHAPES)
@pytest.mark.parametrize(("penalty", "bonus"), [("paper", False), ("epc", True)])
def test_one_step_from_crowded_states(b: int, n: int, n_foods: int, penalty: str, bonus: bool) -> None:
    config = GameConfig(n_agents=n, n_foods=n_foods, collision_penalty=penalty, occupancy_bonus=bonus)
    for seed in range(4):
        state = crowded_state(b, n, n_foods, seed)._replace(step=seed)
        actions = random_actions(b, n, seed)
        games = FoodCollection(config, b, seed=0)
        games.state = state
        out = games.step(actions)
        assert_step_matches(games, out, reference_of(state, actions, config))


def test_the_crowded_states_exercise_every_term() -> None:
    """The cases above are not vacuous: contacts, occupied foods, all-occupied bonuses and speed clips occur."""
    config = GameConfig(n_agents=3, n_foods=3, occupancy_bonus=True)
    states = [crowded_state(64, 3, 3, s) for s in range(4)]
    refs = [reference_of(state, random_actions(64, 3, s), config) for s, state in enumerate(states)]
    before = torch.cat([distances(s.agent_pos, s.agent_pos)[:, [0, 0, 1], [1, 2, 2]] for s in states])
    assert (before == 0).sum() > 50 and (before < 0.1).sum() > 100  # coinciding and touching agents
    assert ((before > 0.204) & (before < 0.25)).sum() > 10  # inside the cut-off, where float32 contact is 0
    assert sum(r.rewards.contacts.sum().item() for r in refs) > 50
    assert sum(r.rewards.occupied.sum().item() for r in refs) > 50
    assert sum((r.rewards.bonus > 0).sum().item() for r in refs) > 10
    assert sum((r.agent_vel.norm(dim=-1) > 3.99).sum().item() for r in refs) > 50  # speed clips


def toward_food(state: GameState, g: torch.Generator) -> torch.Tensor:
    """[B, N, 5]: every agent pushes toward food 0 (so the agents pile up on it), with random jitter."""
    d = state.food_pos[:, :1] - state.agent_pos  # [B, N, 2]
    push = torch.stack([d[..., 0].clamp(min=0), (-d[..., 0]).clamp(min=0), d[..., 1].clamp(min=0),
                        (-d[..., 1]).clamp(min=0)], -1)  # fmt: skip
    push = (push * 5).clamp(max=1)
    jitter = torch.rand(*push.shape[:2], 5, generator=g)
    return torch.cat([jitter[..., :1], push], -1) * 0.7 + jitter * 0.3


@pytest.mark.parametrize(("b", "n", "n_foods"), [(1, 1, 1), (3, 2, 5), (8, 6, 6), (4, 12, 3)])
def test_many_steps_match_an_independent_reference_rollout(b: int, n: int, n_foods: int) -> None:
    """Three episodes (75 steps) of the engine, with noise on, against the reference stepped on its own state.

    The engine reuses each step's close pairs for the next (the identity cache); the reference recomputes all.
    The noisy reward is the reference's true reward plus RewardNoise from a generator seeded as the engine's.
    """
    config = GameConfig(n_agents=n, n_foods=n_foods, noise_rate=2.0, occupancy_bonus=True, episode_length=25)
    games = FoodCollection(config, b, seed=7)
    noise, noise_rng = RewardNoise(2.0, 2.0), torch_generator(derive_seed(7, "reward_noise"), "cpu")
    g = torch.Generator().manual_seed(n)
    contacts = 0.0
    for _ in range(3):
        games.reset()
        ref_state = games.state
        for t in range(config.episode_length):
            actions = toward_food(ref_state, g)
            out = games.step(actions)
            ref = reference_of(ref_state, actions, config)
            assert_step_matches(games, out, ref)
            assert_same(out.reward, noise.apply(ref.rewards.total, noise_rng), "noisy reward")
            assert out.truncated == (t == config.episode_length - 1)
            ref_state = GameState(ref.agent_pos, ref.agent_vel, ref_state.food_pos, t + 1)
            contacts += ref.rewards.contacts.sum().item()
    assert n == 1 or contacts > 0  # the agents did pile up


@contextmanager
def matmul_precision(precision: str) -> Iterator[None]:
    previous = torch.get_float32_matmul_precision()
    torch.set_float32_matmul_precision(precision)
    try:
        yield
    finally:
        torch.set_float32_matmul_precision(previous)


def trajectory(n: int = 6, n_foods: int = 4, b: int = 16, steps: int = 30) -> list[torch.Tensor]:
    games = FoodCollection(GameConfig(n_agents=n, n_foods=n_foods, noise_rate=1.0), b, seed=3)
    games.state = crowded_state(b, n, n_foods, 11)
    g = torch.Generator().manual_seed(0)
    record = []
    for _ in range(steps):
        out = games.step(toward_food(games.state, g))
        record += [games.state.agent_pos, games.state.agent_vel, *out.obs, out.reward, out.true_reward]
    return record


@pytest.mark.parametrize("mode", ["high", "medium", "autocast-bf16"])
def test_same_bits_whatever_the_matmul_precision(mode: str) -> None:
    """The 0/1-matmul tiling is only taken where matmuls are exact; elsewhere an exact copy gives the same bits."""
    exact = trajectory()
    with matmul_precision("highest"):
        assert all(torch.equal(x, y) for x, y in zip(exact, trajectory(), strict=True))
    if mode == "autocast-bf16":
        with torch.autocast("cpu", dtype=torch.bfloat16):
            other = trajectory()
    else:
        with matmul_precision(mode):
            other = trajectory()
    assert all(torch.equal(x, y) for x, y in zip(exact, other, strict=True))


def test_lower_precision_matmuls_would_round() -> None:
    """Why the guard exists: where bf16 matmuls are used, the 0/1 tiling product itself is not exact."""
    xy = torch.rand(64, 2, generator=torch.Generator().manual_seed(0)) * 2 - 1
    tile = torch.zeros(2, 8)
    tile[0, 0::4] = tile[1, 1::4] = 1
    with torch.autocast("cpu", dtype=torch.bfloat16):
        product = xy @ tile
    assert not torch.equal(product.float()[:, 0], xy[:, 0])


def test_pettingzoo_view_matches_the_reference() -> None:
    """One game through food_collection_v0: flat observations, true rewards, terminations, truncations."""
    env = food_collection_v0.parallel_env(n_agents=3, n_foods=2, max_cycles=6, seed=5)
    env.reset(seed=5)
    config = env.core.config
    state = env.core.state
    rng = np.random.default_rng(0)
    for t in range(config.episode_length):
        actions = rng.random((3, 5), dtype=np.float32)
        obs, _, terminations, truncations, infos = env.step(dict(zip(env.possible_agents, actions, strict=True)))
        ref = reference_of(state, torch.from_numpy(actions)[None], config)
        flat = flatten_obs(ref.obs)[0].numpy()
        for i, agent in enumerate(env.possible_agents):
            assert np.array_equal(obs[agent], flat[i])
            assert infos[agent]["true_reward"] == ref.rewards.total[0, i].item()
            assert terminations[agent] is bool(ref.terminated[0, i]) is False
            assert truncations[agent] is ref.truncated is (t == config.episode_length - 1)
        state = GameState(ref.agent_pos, ref.agent_vel, state.food_pos, t + 1)
    assert env.agents == []


def test_the_networks_do_not_load_the_engine() -> None:
    """nets reads only the observation types: importing it loads no module of the game core."""
    code = "import sys, edpc_ray.nets; print(sorted(m for m in sys.modules if m.startswith('edpc_ray.envs')))"
    loaded = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert loaded.strip() == "['edpc_ray.envs', 'edpc_ray.envs.obs']"
