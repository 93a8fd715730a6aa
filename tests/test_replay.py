"""Replay: the ring buffer wraps around, samples only written rows with the documented shapes, and draws from its
own generator. A replay too large for memory is in test_bad_input.py."""

from __future__ import annotations

import copy

import pytest
import torch

from edpc_ray.envs.food_collection import GameState, observe
from edpc_ray.replay import DTYPE, Replay, replay_nbytes, transition_layout

N_AGENTS, N_FOODS = 3, 2
CPU = torch.device("cpu")


def _replay(capacity: int, seed: int = 0) -> Replay:
    return Replay(capacity, N_AGENTS, N_FOODS, torch.Generator().manual_seed(seed), CPU)


def _step(first: int, b: int, g: torch.Generator) -> tuple[GameState, torch.Tensor, torch.Tensor, GameState]:
    """B transitions whose reward is their index (first, first + 1, ...) for every agent."""
    state = GameState(torch.rand(b, N_AGENTS, 2, generator=g) * 2 - 1, torch.randn(b, N_AGENTS, 2, generator=g),
                      torch.rand(b, N_FOODS, 2, generator=g) * 2 - 1, 0)  # fmt: skip
    next_state = GameState(state.agent_pos * 0.9, state.agent_vel * 0.5, state.food_pos, 1)
    actions = torch.softmax(torch.randn(b, N_AGENTS, 5, generator=g), -1)
    reward = torch.arange(first, first + b, dtype=torch.float32).unsqueeze(1).expand(b, N_AGENTS)
    return state, actions, reward, next_state


def test_wraps_around_keeping_the_newest_transitions_in_ring_order() -> None:
    replay, g = _replay(5), torch.Generator().manual_seed(1)
    replay.add(*_step(0, 3, g))
    assert len(replay) == 3
    replay.add(*_step(3, 3, g))  # rows 3, 4, then 0: the oldest transition (0) is overwritten
    assert len(replay) == 5
    assert replay.reward[:, 0].tolist() == [5.0, 1.0, 2.0, 3.0, 4.0]
    replay.add(*_step(6, 4, g))  # rows 1, 2, 3, 4
    assert len(replay) == 5
    assert replay.reward[:, 0].tolist() == [5.0, 6.0, 7.0, 8.0, 9.0]


def test_a_step_of_more_games_than_capacity_is_refused() -> None:
    replay = _replay(4)
    with pytest.raises(ValueError, match="5 games does not fit a replay of capacity 4"):
        replay.add(*_step(0, 5, torch.Generator().manual_seed(0)))
    assert len(replay) == 0
    with pytest.raises(ValueError, match="replay_capacity must be >= 1"):
        _replay(0)


def test_sample_shapes_and_observations_from_the_stored_states() -> None:
    replay, g = _replay(64), torch.Generator().manual_seed(2)
    state, actions, reward, next_state = _step(0, 10, g)
    replay.add(state, actions, reward, next_state)
    m = 32
    batch = replay.sample(m)
    assert batch.obs.self_.shape == batch.next_obs.self_.shape == (m, N_AGENTS, 4)
    assert batch.obs.foods.shape == (m, N_AGENTS, N_FOODS, 2)
    assert batch.obs.others.shape == (m, N_AGENTS, N_AGENTS - 1, 4)
    assert batch.actions.shape == (m, N_AGENTS, 5) and batch.reward.shape == (m, N_AGENTS)
    assert all(t.dtype == DTYPE for t in (*batch.obs, batch.actions, batch.reward))
    rows = batch.reward[:, 0].long()  # each transition's reward is its index
    assert int(rows.min()) >= 0 and int(rows.max()) < 10  # only written rows
    expected = observe(state.agent_pos[rows], state.agent_vel[rows], state.food_pos[rows])
    expected_next = observe(next_state.agent_pos[rows], next_state.agent_vel[rows], state.food_pos[rows])
    for got, want in ((batch.obs, expected), (batch.next_obs, expected_next)):
        for a, b in zip(got, want, strict=True):
            torch.testing.assert_close(a, b)
    torch.testing.assert_close(batch.actions, actions[rows])


def test_sampling_draws_from_its_generator_alone() -> None:
    g = torch.Generator().manual_seed(3)
    step = _step(0, 20, g)
    a, b, other = _replay(32, seed=7), _replay(32, seed=7), _replay(32, seed=8)
    for replay in (a, b, other):
        replay.add(*step)
    first = a.sample(16).reward
    torch.rand(100)  # a draw from the global RNG in between changes nothing
    assert torch.equal(first, b.sample(16).reward)
    assert not torch.equal(first, other.sample(16).reward)


def test_an_empty_replay_cannot_be_sampled() -> None:
    with pytest.raises(RuntimeError, match="empty replay"):
        _replay(4).sample(2)


def test_allocated_bytes_match_the_layout() -> None:
    replay = _replay(7)
    buffers = (replay.pos, replay.vel, replay.next_pos, replay.next_vel, replay.food, replay.actions, replay.reward,
               replay.step)  # fmt: skip
    assert sum(t.numel() * t.element_size() for t in buffers) == replay_nbytes(7, N_AGENTS, N_FOODS)
    layout = transition_layout(N_AGENTS, N_FOODS)
    assert replay.food.shape[1:] == layout["food"] == (N_FOODS, 2)
    assert replay.actions.shape[1:] == layout["actions"] == (N_AGENTS, 5)


def _episodes(replay: Replay, games: int, length: int, steps: int) -> None:
    """``steps`` lockstep steps of ``games`` games in episodes of ``length``; the reward and next_pos of game b
    at episode e, step t encode (e, t, b): 100 e + 10 t + b."""
    g = torch.Generator().manual_seed(5)
    for i in range(steps):
        e, t = divmod(i, length)
        code = torch.tensor([100.0 * e + 10 * t + b for b in range(games)])
        state = GameState(torch.rand(games, N_AGENTS, 2, generator=g), torch.zeros(games, N_AGENTS, 2),
                          torch.rand(games, N_FOODS, 2, generator=g), t)  # fmt: skip
        next_pos = code.view(games, 1, 1).expand(games, N_AGENTS, 2) / 1000
        next_state = GameState(next_pos, torch.zeros(games, N_AGENTS, 2), state.food_pos, t + 1)
        replay.add(state, torch.full((games, N_AGENTS, 5), 0.2), code.unsqueeze(1).expand(games, N_AGENTS), next_state)


@pytest.mark.parametrize("capacity", [64, 13])
def test_n_step_chains_follow_one_game_to_its_episodes_end_or_the_newest_step(capacity: int) -> None:
    """Each sampled transition's chain is the same game's next steps: it stops at the episode's end and at the
    newest stored step (a 2-step-old third episode), also once the ring has wrapped (capacity 13), and the
    batch's next_obs is the state after the chain's last step."""
    games, length, n_step = 2, 4, 3
    replay = _replay(capacity, seed=4)
    _episodes(replay, games, length, steps=2 * length + 2)
    batch = replay.sample(500, n_step)
    chain = batch.chain
    assert chain is not None and chain.reward.shape == (500, n_step - 1, N_AGENTS)
    assert chain.actions.shape == (500 * (n_step - 1), N_AGENTS, 5)
    code = batch.reward[:, 0].long()
    episode, step, game = code // 100, code // 10 % 10, code % 10
    newest = torch.where(episode == 2, 1, length - 1)  # the last step stored of each sample's episode
    want_steps = torch.minimum(torch.full_like(step, n_step), newest - step + 1)
    assert torch.equal(chain.steps, want_steps)
    assert bool((want_steps < n_step).any()) and bool((want_steps == n_step).any())  # both kinds were drawn
    for k in range(1, n_step):
        on = chain.mask[:, k - 1].bool()
        assert torch.equal(on, k < want_steps)
        torch.testing.assert_close(chain.reward[on, k - 1, 0], (code + 10 * k)[on].float())  # same game, t + k
    last = code + 10 * (want_steps - 1)  # the chain's last transition: its next_state ends the return
    p_last = next_pos_of(batch)
    torch.testing.assert_close(p_last, last.float() / 1000)
    assert bool((game < games).all())


def next_pos_of(batch: object) -> torch.Tensor:
    """Agent 0's position in next_obs (self_ is velocity then position)."""
    return batch.next_obs.self_[:, 0, 2]  # type: ignore[attr-defined]


def test_one_step_sampling_is_unchanged_and_mixed_adds_refuse_chains() -> None:
    replay = _replay(64, seed=4)
    _episodes(replay, 2, 4, steps=5)
    twin = copy.deepcopy(replay)
    one, default = replay.sample(16, 1), twin.sample(16)
    assert one.chain is None and torch.equal(one.reward, default.reward)
    replay.add(*_step(0, 3, torch.Generator().manual_seed(0)))  # 3 games after 2: no lockstep stride
    with pytest.raises(RuntimeError, match="same number of games"):
        replay.sample(4, 2)
