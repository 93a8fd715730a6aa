"""The PettingZoo view food_collection_v0: API tests, spaces, seeding, agreement with the batched core,
pettingzoo's full test suite, the "human" render mode and SuperSuit's wrappers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
    state_test,
)

from edpc_ray.bench import __main__ as bench_cli
from edpc_ray.bench import env as bench_env
from edpc_ray.envs import food_collection_v0
from edpc_ray.envs.food_collection import FoodCollection, GameConfig, GameState, flatten_obs, reward_terms
from edpc_ray.envs.pettingzoo_env import FoodCollectionParallelEnv
from edpc_ray.envs.render import FOOD_OCCUPIED


def test_metadata_and_constructors() -> None:
    par = food_collection_v0.parallel_env()
    assert par.metadata["name"] == "food_collection_v0"
    assert par.possible_agents == ["agent_0", "agent_1", "agent_2"]
    aec = food_collection_v0.env(n_agents=4)
    assert aec.possible_agents == [f"agent_{i}" for i in range(4)]


@pytest.mark.parametrize("action_type", ["continuous", "discrete"])
def test_parallel_api(action_type: str) -> None:
    parallel_api_test(food_collection_v0.parallel_env(noise_rate=2.0, action_type=action_type), num_cycles=30)


def test_aec_api() -> None:
    api_test(food_collection_v0.env(n_agents=3, noise_rate=1.0, episode_length=10), num_cycles=20)


@pytest.mark.parametrize("action_type", ["continuous", "discrete"])
def test_parallel_seed(action_type: str) -> None:
    parallel_seed_test(lambda: food_collection_v0.parallel_env(noise_rate=3.0, action_type=action_type))


def test_pettingzoo_test_suite(monkeypatch: pytest.MonkeyPatch) -> None:
    """pettingzoo's own tests, as mpe2's envs pass them: AEC seeding, render (human first), state, max_cycles."""
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # "human" opens a pygame window that shows nothing
    seed_test(lambda: food_collection_v0.env(noise_rate=1.0), num_cycles=60)
    render_test(lambda render_mode=None: food_collection_v0.env(n_agents=2, render_mode=render_mode))
    state_test(food_collection_v0.env(n_agents=4, noise_rate=1.0), food_collection_v0.parallel_env(n_agents=4))
    max_cycles_test(food_collection_v0)
    assert isinstance(food_collection_v0.raw_env().unwrapped, FoodCollectionParallelEnv)


def test_module_is_the_public_entry_point() -> None:
    import edpc_ray.envs.food_collection_v0 as module
    from edpc_ray.envs import pettingzoo_env

    assert module is food_collection_v0 and sorted(module.__all__) == ["env", "parallel_env", "raw_env"]
    assert food_collection_v0.parallel_env is pettingzoo_env.parallel_env  # one implementation


def test_state_is_the_global_state() -> None:
    env = food_collection_v0.parallel_env(n_agents=3, n_foods=4, max_cycles=6, seed=0)
    env.reset(seed=2)
    assert env.state_space.shape == (4 * 3 + 2 * 4,) and env.state_space is env.unwrapped.state_space
    for _ in range(6):
        s = env.core.state
        state = env.state()
        expected = np.concatenate([s.agent_pos[0].numpy().ravel(), s.agent_vel[0].numpy().ravel(),
                                   s.food_pos[0].numpy().ravel()])  # fmt: skip
        assert state.dtype == np.float32 and np.array_equal(state, expected) and env.state_space.contains(state)
        env.step({a: np.full(5, 0.9, np.float32) * (a == "agent_0") for a in env.agents})
    assert env.agents == [] and env.core.config.episode_length == 6
    cfg = food_collection_v0.parallel_env(config=GameConfig(n_agents=2), max_cycles=3).core.config
    assert (cfg.n_agents, cfg.episode_length) == (2, 3)


def test_human_render_mode_shows_frames_in_a_window(monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    env = food_collection_v0.parallel_env(n_agents=2, render_mode="human", max_cycles=3)
    env.metadata = {**env.metadata, "render_fps": 1000}
    env.reset(seed=0)
    window = env._window
    assert window is not None and window.screen.get_size() == (400, 400)
    while env.agents:
        env.step({a: np.zeros(5, np.float32) for a in env.agents})
    assert env.render() is None
    rgb = food_collection_v0.parallel_env(n_agents=2, render_mode="rgb_array", seed=0)
    rgb.reset(seed=0)
    env.reset(seed=0)
    shown = np.asarray(window._pygame.surfarray.array3d(window.screen)).transpose(1, 0, 2)
    assert np.array_equal(shown, rgb.render())  # the window shows the rgb_array frame
    env.close()
    assert env._window is None


def test_supersuit_wrappers_and_cleanrl_vectorisation() -> None:
    """SuperSuit's common wrappers, and CleanRL's recipe: one vector env whose sub-envs are the agents."""
    ss = pytest.importorskip("supersuit")
    wrapped = ss.black_death_v3(food_collection_v0.parallel_env(n_agents=3, max_cycles=4))
    wrapped.reset(seed=0)
    steps = 0
    while wrapped.agents and steps < 10:  # black_death sends step({}) after the truncation: one zero step more
        obs, rewards, *_ = wrapped.step({a: wrapped.action_space(a).sample() for a in wrapped.agents})
        steps += 1
    assert steps == 5 and not wrapped.agents and all(np.all(o == 0) for o in obs.values())
    assert set(rewards.values()) == {0.0}
    for make in (
        lambda e: ss.clip_reward_v0(e, lower_bound=-1, upper_bound=1),
        lambda e: ss.dtype_v0(e, np.float64),
        lambda e: ss.normalize_obs_v0(ss.dtype_v0(e, np.float32)),
        lambda e: ss.frame_stack_v1(e, 3),
        lambda e: ss.agent_indicator_v0(e),
    ):
        parallel_api_test(make(food_collection_v0.parallel_env(n_agents=3)), num_cycles=30)

    env = ss.pettingzoo_env_to_vec_env_v1(food_collection_v0.parallel_env(n_agents=3, max_cycles=5))
    envs = ss.concat_vec_envs_v1(env, 2, num_cpus=0, base_class="gymnasium")
    obs, _ = envs.reset(seed=0)
    assert obs.shape == (6, 4 + 2 * 3 + 4 * 2)  # 2 games x 3 agents
    for t in range(12):  # past the end of an episode: the vector env resets the game itself
        obs, rewards, terms, truncs, _ = envs.step(np.stack([envs.action_space.sample() for _ in range(6)]))
        assert obs.shape == (6, 18) and rewards.shape == (6,) and np.isfinite(rewards).all()
        assert truncs.all() == (t % 5 == 4) and not terms.any()
    envs.close()


def play(env: FoodCollectionParallelEnv, seed: int) -> list:
    obs, _ = env.reset(seed=seed)
    record = [obs]
    rng = np.random.default_rng(seed)
    while env.agents:
        actions = {a: rng.random(5, dtype=np.float32) for a in env.agents}
        record.append(env.step(actions))
    return record


def test_reset_seed_reseeds_world_and_noise() -> None:
    env = food_collection_v0.parallel_env(noise_rate=2.0, seed=123)
    first, again = play(env, 9), play(env, 9)
    assert repr(first) == repr(again)  # bit-identical observations, noisy and true rewards
    assert repr(play(env, 10)) != repr(first)


@pytest.mark.parametrize("n", [1, 2, 3, 6, 12, 24])
def test_spaces_and_shapes(n: int) -> None:
    env = food_collection_v0.parallel_env(n_agents=n, noise_rate=1.0, render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    dim = 4 + 2 * n + 4 * (n - 1)
    for agent in env.agents:
        space = env.observation_space(agent)
        assert space is env.observation_space(agent) and space.shape == (dim,) and space.dtype == np.float32
        assert env.action_space(agent).shape == (5,) and env.action_space(agent).dtype == np.float32
        assert obs[agent].dtype == np.float32 and space.contains(obs[agent])
    for _ in range(25):  # random actions for a whole episode keep every observation inside its space
        obs, _, terms, truncs, _ = env.step({a: env.action_space(a).sample() for a in env.agents})
        assert all(env.observation_space(a).contains(o) for a, o in obs.items())
    assert all(truncs.values()) and not any(terms.values()) and env.agents == []
    assert env.render().shape == (400, 400, 3)


def test_truncation_rewards_and_infos() -> None:
    env = food_collection_v0.parallel_env(n_agents=2, episode_length=4, noise_rate=1.0, seed=0)
    env.reset(seed=1)
    for t in range(4):
        obs, rewards, terms, truncs, infos = env.step({a: np.full(5, 0.5, np.float32) for a in env.agents})
        assert set(obs) == set(rewards) == set(infos) == {"agent_0", "agent_1"}
        assert not any(terms.values()) and all(truncs.values()) == (t == 3)
        assert all(isinstance(r, float) for r in rewards.values())
        gaps = [abs(rewards[a] - infos[a]["true_reward"]) for a in rewards]
        assert all(0 < g <= 2.0 + 1e-4 for g in gaps)  # noisy reward, true reward in the info; |gap| <= sigma theta
    assert env.step({}) == ({}, {}, {}, {}, {})  # after the end: no live agents, nothing happens (as mpe2)
    with pytest.raises(ValueError, match=r"the episode is over \(no live agents\), got actions for \['agent_0'\]"):
        env.step({"agent_0": np.zeros(5, np.float32)})
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        food_collection_v0.parallel_env().step({})


def test_discrete_actions_are_one_hot() -> None:
    discrete = food_collection_v0.parallel_env(n_agents=3, action_type="discrete")
    continuous = food_collection_v0.parallel_env(n_agents=3)
    discrete.reset(seed=5)
    continuous.reset(seed=5)
    for k in [1, 3, 2, 4, 0]:
        a = discrete.step(dict.fromkeys(discrete.agents, k))
        b = continuous.step(dict.fromkeys(continuous.agents, np.eye(5, dtype=np.float32)[k]))
        assert repr(a) == repr(b)


def test_view_reproduces_game_0_of_a_batch_and_any_game_from_its_state() -> None:
    """Seeding: FoodCollection(cfg, 64, seed=s) and the view reset with seed s start game 0 identically (one
    draw of [B, N + L, 2] in game order), so identical per-step actions give identical trajectories. For game
    b != 0 the view is given game b's state; the noisy rewards differ (one noise draw per step for the batch),
    the states, observations and true rewards agree bit for bit."""
    n, seed = 6, 21
    batch = FoodCollection(GameConfig(n_agents=n, noise_rate=1.0), 64, seed=seed)
    view = food_collection_v0.parallel_env(n_agents=n, noise_rate=1.0)
    view_obs, _ = view.reset(seed=seed)
    batch_obs = flatten_obs(batch.reset(seed=seed))
    assert np.array_equal(np.stack([view_obs[a] for a in view.agents]), batch_obs[0].numpy())
    actions = torch.rand(25, 64, n, 5, generator=torch.Generator().manual_seed(0))
    for t in range(25):
        out = batch.step(actions[t])
        view_out = view.step({a: actions[t, 0, i].numpy() for i, a in enumerate(view.possible_agents)})
        assert torch.equal(view.core.state.agent_pos, batch.state.agent_pos[:1])
        assert torch.equal(view.core.state.agent_vel, batch.state.agent_vel[:1])
        assert np.array_equal(np.stack(list(view_out[0].values())), flatten_obs(out.obs)[0].numpy())
        assert [view_out[4][a]["true_reward"] for a in view.possible_agents] == out.true_reward[0].tolist()
    assert out.truncated and all(view_out[3].values())

    b, contacts = 37, 0.0
    batch.reset()
    view.reset()
    s = batch.state
    batch.state = s = GameState(s.agent_pos * 0.15, s.agent_vel, s.food_pos, 0)  # crowded: contact forces
    view.core.state = GameState(s.agent_pos[b : b + 1], s.agent_vel[b : b + 1], s.food_pos[b : b + 1], s.step)
    for t in range(25):
        out = batch.step(actions[t])
        view_out = view.step({a: actions[t, b, i].numpy() for i, a in enumerate(view.possible_agents)})
        assert torch.equal(view.core.state.agent_pos, batch.state.agent_pos[b : b + 1])
        assert [view_out[4][a]["true_reward"] for a in view.possible_agents] == out.true_reward[b].tolist()
        contacts += reward_terms(view.core.state.agent_pos, view.core.state.food_pos).contacts.sum().item()
    assert contacts > 0


def test_render_shows_occupied_foods() -> None:
    env = food_collection_v0.parallel_env(n_agents=2, render_mode="rgb_array")
    env.reset(seed=0)
    s = env.core.state
    assert not (env.render() == FOOD_OCCUPIED).all(-1).any()  # nothing occupied at the start (seed 0)
    pos = s.food_pos.clone()  # every agent on a food
    env.core.state = GameState(pos, torch.zeros_like(pos), s.food_pos, 0)
    image = env.render()
    assert image.dtype == np.uint8 and (image == FOOD_OCCUPIED).all(-1).sum() > 20
    assert food_collection_v0.parallel_env().render() is None


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"n_agent": 3}, TypeError, r"unknown option\(s\) \['n_agent'\]; game options are \['n_agents'"),
        ({"action_type": "box"}, ValueError, r"action_type must be one of \('continuous', 'discrete'\)"),
        ({"render_mode": "ansi"}, ValueError, r"render_mode must be one of \(None, 'human', 'rgb_array'\)"),
        ({"max_cycles": 5, "episode_length": 6}, TypeError, "max_cycles=5 and episode_length=6 disagree"),
        ({"n_agents": 0}, ValueError, "env.n_agents must be an integer >= 1"),
        ({"noise_rate": -1.0}, ValueError, "noise_rate"),
        ({"config": GameConfig(), "n_agents": 3}, TypeError, "either config or game options"),
    ],
)
def test_constructor_errors(kwargs: dict, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        food_collection_v0.parallel_env(**kwargs)


def test_step_errors() -> None:
    env = food_collection_v0.parallel_env(n_agents=2)
    env.reset(seed=0)
    good = np.zeros(5, np.float32)
    with pytest.raises(ValueError, match=r"missing \['agent_1'\]"):
        env.step({"agent_0": good})
    with pytest.raises(ValueError, match=r"must have shape \(5,\), got \(4,\)"):
        env.step({"agent_0": good, "agent_1": np.zeros(4)})
    with pytest.raises(ValueError, match="must be finite"):
        env.step({"agent_0": good, "agent_1": np.full(5, np.nan)})
    discrete = food_collection_v0.parallel_env(action_type="discrete")
    discrete.reset(seed=0)
    with pytest.raises(ValueError, match=r"integer in \[0, 5\)"):
        discrete.step(dict.fromkeys(discrete.agents, 5))


def test_bench_env_quick_runs(capsys: pytest.CaptureFixture[str]) -> None:
    assert bench_cli.main(["env", "--quick", "--agents", "2", "--batch", "1", "3"]) == 0
    out = capsys.readouterr().out
    assert "core agent-steps/s" in out and "mpe2 agent-steps/s" in out
    rows = [line.split() for line in out.splitlines() if line.split()[:1] == ["2"]]
    assert [r[1] for r in rows] == ["1", "3"] and all(r[-1].endswith("x") for r in rows)
    assert bench_env.target_summary([bench_env.Row(12, 256, 2e6, 1e4)]).endswith("(target 200x: met)")
    assert bench_env.simple_spread()[0] in bench_env.REFERENCE_NAMES


def test_bench_env_without_reference_fails(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    """No mpe2 simple_spread under any known name: the ratio is not judged and the benchmark exits 1."""
    monkeypatch.setattr(bench_env, "REFERENCE_NAMES", ("simple_spread_v999",))
    assert bench_cli.main(["env", "--quick", "--agents", "2", "--batch", "1"]) == 1
    captured = capsys.readouterr()
    assert "NOT AVAILABLE" in captured.out and "could not be measured" in captured.err
    summary = bench_env.target_summary([bench_env.Row(12, 256, 2e6, None)])
    assert summary.endswith("ratio target 200x NOT JUDGED (mpe2 reference not measured)")


def test_bench_dispatcher_reports_missing_modules(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(bench_cli, "SUBCOMMANDS", (*bench_cli.SUBCOMMANDS, "not_written_yet"))
    assert bench_cli.main(["not_written_yet"]) == 2
    assert "not implemented yet: edpc_ray.bench.not_written_yet" in capsys.readouterr().err
    assert bench_cli.main(["nonsense"]) == 2


def test_demo_writes_a_png(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    from edpc_ray import demo

    out = tmp_path / "demo.png"
    assert demo.main(["--agents", "3", "--episodes", "2", "--out", str(out)]) == 0
    assert out.stat().st_size > 1000
    line = capsys.readouterr().out.splitlines()[-1]
    assert "mean true episode reward" in line and "env-steps/s" in line


@pytest.mark.parametrize("value", [-0.1, 1.5, 2.0])
def test_continuous_action_outside_the_box_is_refused(value: float) -> None:
    env = food_collection_v0.parallel_env(n_agents=2)
    env.reset(seed=0)
    bad = np.zeros(5, np.float32)
    bad[1] = value
    with pytest.raises(ValueError, match=r"action of agent_1 must lie in its action space Box\(0\.0, 1\.0"):
        env.step({"agent_0": np.ones(5, np.float32), "agent_1": bad})
    assert env.agents == ["agent_0", "agent_1"]  # the refused step did not advance the game
