"""Episode: the transitions it yields chain up, its sums are the steps' rewards, and reset=False plays on."""

from __future__ import annotations

import itertools

import torch

from edpc_ray.envs.food_collection import FoodCollection, GameConfig
from edpc_ray.policies import uniform_actions
from edpc_ray.rollout import Episode

GAME = GameConfig(n_agents=3, noise_rate=1.0, episode_length=6)


def _random(b: int, seed: int = 0):
    rng = torch.Generator().manual_seed(seed)
    return lambda obs, state: uniform_actions(b, GAME.n_agents, rng, torch.device("cpu"))


def test_steps_chain_and_sums_are_the_rewards() -> None:
    games = FoodCollection(GAME, 4, seed=1)
    episode = Episode(games, _random(4), dtype=torch.float64)
    steps = list(episode)
    assert len(steps) == GAME.episode_length
    assert steps[0].state.step == 0 and steps[-1].next_state.step == GAME.episode_length
    assert steps[-1].out.truncated and not steps[0].out.truncated
    for before, after in itertools.pairwise(steps):
        assert after.state is before.next_state
    assert steps[0].actions.shape == (4, 3, 5)
    torch.testing.assert_close(episode.reward, sum(s.out.reward.double() for s in steps))
    torch.testing.assert_close(episode.true_reward, sum(s.out.true_reward.double() for s in steps))
    assert episode.reward.dtype == torch.float64 and episode.reward.shape == (4, 3)
    assert not torch.equal(episode.reward, episode.true_reward)  # sigma = 1: the received reward is noisy


def test_reset_draws_new_games_and_reset_false_plays_the_games_as_built() -> None:
    games = FoodCollection(GAME, 2, seed=2)
    built = games.state
    first = next(iter(Episode(games, _random(2), reset=False)))
    assert first.state is built
    games = FoodCollection(GAME, 2, seed=2)
    first = next(iter(Episode(games, _random(2))))
    assert not torch.equal(first.state.agent_pos, built.agent_pos)


def test_the_same_seeds_play_the_same_episode() -> None:
    a = Episode(FoodCollection(GAME, 3, seed=5), _random(3, seed=1)).play()
    b = Episode(FoodCollection(GAME, 3, seed=5), _random(3, seed=1)).play()
    c = Episode(FoodCollection(GAME, 3, seed=5), _random(3, seed=2)).play()
    assert torch.equal(a.reward, b.reward) and torch.equal(a.true_reward, b.true_reward)
    assert not torch.equal(a.true_reward, c.true_reward)
