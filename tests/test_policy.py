"""Using trained agents: a saved set as a policy for food_collection_v0, zero-shot scores, ``main evaluate``."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from edpc_ray import main
from edpc_ray.config import IndividualConfig, LearnerConfig
from edpc_ray.envs import food_collection_v0
from edpc_ray.envs.food_collection import FoodCollection, GameConfig, flatten_obs, unflatten_obs
from edpc_ray.individual import Individual
from edpc_ray.policy import (
    AgentSetPolicy,
    architecture_of,
    assignment,
    fit_to_game,
    load_agent_set,
    network_of,
    save_agent_set,
)
from edpc_ray.zero_shot import format_rows, score_agent_set

LEARNER = LearnerConfig(hidden=32, batch_size=64, warmup_transitions=200, update_every=50, replay_capacity=10_000)


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Individual, Path]:
    """A smoke-trained 3-agent RA-MADDPG set (a few episodes with updates), saved as a run saves it."""
    torch.set_num_threads(1)
    ind = Individual(GameConfig(n_agents=3, noise_rate=1.0), LEARNER, IndividualConfig(n_envs=8), seed=3)
    assert ind.train(16).updates > 0
    path = save_agent_set(tmp_path_factory.mktemp("set") / "best_agents.safetensors",
                          [ind.agent_weights(k) for k in range(3)])  # fmt: skip
    return ind, path


def test_unflatten_obs_inverts_flatten_obs() -> None:
    games = FoodCollection(GameConfig(n_agents=4, n_foods=5), 3, seed=0)
    obs = games.reset()
    back = unflatten_obs(flatten_obs(obs), 5)
    assert all(torch.equal(a, b) for a, b in zip(back, obs, strict=True))
    with pytest.raises(ValueError, match="do not fit N=4 agents and L=4 foods"):
        unflatten_obs(flatten_obs(obs), 4)


def test_saved_set_loads_as_it_was_saved(trained: tuple[Individual, Path]) -> None:
    ind, path = trained
    agents = load_agent_set(path)
    assert len(agents) == 3 and network_of(agents) == ("ra_maddpg", 32)
    for k, agent in enumerate(agents):
        saved = ind.agent_weights(k)
        assert agent.keys() == saved.keys() and all(torch.equal(agent[key], saved[key]) for key in saved)
    assert assignment(3, 7) == [0, 1, 2, 0, 1, 2, 0]
    assert [a is agents[i % 3] for i, a in enumerate(fit_to_game(agents, 6))] == [True] * 6


@pytest.mark.parametrize("n", [3, 6])
def test_policy_acts_as_the_learner_does(trained: tuple[Individual, Path], n: int) -> None:
    """The callable's actions are bit for bit those of the set's learner (tiled into an N-agent Individual)."""
    _, path = trained
    agents = load_agent_set(path)
    ind = Individual.from_agents(fit_to_game(agents, n), GameConfig(n_agents=n), LEARNER, IndividualConfig(), 0)
    policy = AgentSetPolicy(path, n)
    obs = FoodCollection(GameConfig(n_agents=n), 5, seed=1).reset()
    policy.generator.manual_seed(7)
    expected = ind.learner.act(obs, generator=torch.Generator().manual_seed(7))
    assert torch.equal(policy.actions(flatten_obs(obs)), expected)


def test_policy_drives_the_pettingzoo_env(trained: tuple[Individual, Path]) -> None:
    _, path = trained
    env = food_collection_v0.parallel_env(n_agents=6, max_cycles=10)
    policy = AgentSetPolicy.for_env(path, env, seed=0)
    obs, _ = env.reset(seed=0)
    steps = 0
    while env.agents:
        actions = policy(obs)
        assert actions.keys() == set(env.agents)
        assert all(env.action_space(a).contains(v) for a, v in actions.items())
        obs, rewards, *_ = env.step(actions)
        assert all(math.isfinite(r) for r in rewards.values())
        steps += 1
    assert steps == 10
    discrete = food_collection_v0.env(n_agents=3, action_type="discrete", max_cycles=3)
    act = AgentSetPolicy.for_env(path, discrete, deterministic=True)
    discrete.reset(seed=0)
    for agent in discrete.agent_iter():  # the AEC view, one agent at a time
        ob, _, term, trunc, _ = discrete.last()
        discrete.step(None if term or trunc else act({agent: ob})[agent])
    with pytest.raises(KeyError, match="unknown agents"):
        policy({"agent_9": obs})


def test_scores_at_3_and_6_agents(trained: tuple[Individual, Path]) -> None:
    _, path = trained
    rows = score_agent_set(load_agent_set(path), GameConfig(noise_rate=2.0), [3, 6], episodes=48, seed=0)
    assert [r.n_agents for r in rows] == [3, 6]
    for r in rows:  # README: at N = 3 random scores about -14, scripted about +107
        assert all(math.isfinite(x) for x in (r.learned, r.learned_stderr, r.fraction_of_scripted))
        assert -40 < r.random < 10 and 60 < r.scripted < 250
    assert abs(rows[0].random - -14) < 5 and abs(rows[0].scripted - 107) < 15
    table = format_rows(rows)
    assert table.splitlines()[0].split()[:2] == ["N", "learned"] and len(table.splitlines()) == 4
    again = score_agent_set(load_agent_set(path), GameConfig(noise_rate=2.0), [3], episodes=48, seed=0)
    assert again[0] == rows[0]  # the same seed, the same games and samples
    mode = score_agent_set(load_agent_set(path), GameConfig(noise_rate=2.0), [3], episodes=48, seed=0, actions="mode")
    assert (mode[0].random, mode[0].scripted) == (rows[0].random, rows[0].scripted)  # the same games
    assert mode[0].learned != rows[0].learned and math.isfinite(mode[0].learned)
    with pytest.raises(ValueError, match="actions must be one of sample, mode"):
        score_agent_set(load_agent_set(path), GameConfig(), [3], episodes=4, actions="argmax")


def test_mlp_sets_play_only_their_own_game_size() -> None:
    mlp = LearnerConfig(variant="maddpg", hidden=16, replay_capacity=10)
    ind = Individual(GameConfig(n_agents=3), mlp, IndividualConfig(n_envs=1), seed=0)
    agents = [ind.agent_weights(k) for k in range(3)]
    assert network_of(agents) == ("maddpg", 16)
    assert len(fit_to_game(agents, 3)) == 3
    with pytest.raises(ValueError, match="zero-shot scale-up needs an attention variant"):
        fit_to_game(agents, 6)


def test_cli_evaluate_a_file_with_video(
    trained: tuple[Individual, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _, path = trained
    gif = tmp_path / "episode.gif"
    argv = ["evaluate", "--weights", str(path), "--agents", "3,6", "--episodes", "16", "--video", str(gif),
            "--noise-rate", "3", "--set", "env.episode_length=12"]  # fmt: skip
    assert main.cli(argv) == 0
    out = capsys.readouterr().out
    assert "3-agent set (ra_maddpg, hidden 32)" in out and "set agent i mod 3" in out and "sigma=3" in out
    rows = [line.split() for line in out.splitlines() if line.split()[:1] in (["3"], ["6"])]
    assert [r[0] for r in rows] == ["3", "6"] and all(r[-1].endswith("%") for r in rows)
    with Image.open(gif) as image:
        assert image.n_frames == 13 and image.size == (400, 400)  # reset + 12 steps
    assert main.cli(["evaluate", "--weights", str(tmp_path / "missing.safetensors")]) == 2
    assert "no agent set at" in capsys.readouterr().err


def test_cli_evaluate_an_mlflow_run(
    trained: tuple[Individual, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """--run downloads the run's agent set and config (its game: 4 foods here) and logs the GIF to the run."""
    from mlflow.tracking import MlflowClient

    from edpc_ray.config import load_config
    from edpc_ray.tracking import log_file, start_run

    _, path = trained
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    config = load_config(None, [f"tracking_uri={uri}", "env.n_foods=4", "env.episode_length=8"])
    run_id = start_run(config, uri, "trained")
    log_file(uri, run_id, path, "model")
    gif = tmp_path / "run.gif"
    common = ["evaluate", "--run", run_id, "--set", f"tracking_uri={uri}", "--episodes", "8"]
    assert main.cli([*common, "--agents", "3,6", "--video", str(gif)]) == 0
    out = capsys.readouterr().out
    assert f"from MLflow run {run_id}" in out and "game: L = 4 foods, 8 steps" in out and "logged to the run" in out
    assert [f.path for f in MlflowClient(uri).list_artifacts(run_id, "evaluate")] == ["evaluate/run.gif"]
    with Image.open(gif) as image:
        assert image.n_frames == 9
    assert main.cli(["evaluate", "--run", "0" * 32, "--set", f"tracking_uri={uri}"]) == 2
    assert f"no MLflow run '{'0' * 32}'" in capsys.readouterr().err
    assert np.isfinite(float(out.split("mean true reward ")[1].split()[0]))


def test_cli_evaluate_records_rows_that_the_report_renders(
    trained: tuple[Individual, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from edpc_ray.report import zero_shot_table

    _, path = trained
    record = tmp_path / "results" / "zero_shot" / "set3.json"
    argv = ["evaluate", "--weights", str(path), "--agents", "3,6", "--episodes", "8", "--record", str(record),
            "--set", "env.episode_length=12"]  # fmt: skip
    assert main.cli(argv) == 0
    printed = [line.split() for line in capsys.readouterr().out.splitlines() if line.split()[:1] in (["3"], ["6"])]
    table = zero_shot_table(tmp_path / "results").splitlines()
    assert len(table) == 4 and table[2].startswith("| set3 (3 agents) | 0 | 3 | ")
    for row, line in zip(printed, table[2:], strict=True):  # the report shows the numbers evaluate printed
        assert f"| {row[0]} | {row[1]} ± {row[3]} | {row[4]} | {row[5]} |" in line
    assert zero_shot_table(tmp_path / "nothing").startswith("_no zero-shot records")
    mode = tmp_path / "results" / "zero_shot" / "set3_mode.json"
    assert main.cli([*argv[:8], str(mode), *argv[9:], "--actions", "mode"]) == 0
    assert "actions mode" in capsys.readouterr().out
    assert json.loads(mode.read_text())["actions"] == "mode"
    assert zero_shot_table(tmp_path / "results").splitlines()[4].startswith("| set3_mode (3 agents, mode) | 0 | 3 | ")


@pytest.mark.parametrize(
    "shape",
    [
        {"food_relations": True, "entity_embed": 0, "entity_embed_critic": True},
        {"food_relations": True, "entity_embed": 8, "entity_embed_critic": True},
        {"food_relations": True, "entity_embed": 8, "entity_embed_critic": False},
        {"food_relations": False, "entity_embed": 8, "entity_embed_critic": False},
    ],
)
def test_sets_with_relations_or_embeddings_load_act_and_score(shape: dict[str, object], tmp_path: Path) -> None:
    """A set saved from any attention architecture says its own shape (``architecture_of``), acts as its learner
    does and scores at N = 3 and 6 (zero-shot), with nothing but the file."""
    learner = LearnerConfig(hidden=16, replay_capacity=10, variant="ra_maddpg", **shape)  # type: ignore[arg-type]
    ind = Individual(GameConfig(n_agents=3), learner, IndividualConfig(n_envs=1), seed=0)
    path = save_agent_set(tmp_path / "set.safetensors", [ind.agent_weights(k) for k in range(3)])
    agents = load_agent_set(path)
    assert architecture_of(agents) == {"variant": "ra_maddpg", "hidden": 16, **shape}
    policy_only = [{k: v for k, v in a.items() if k.startswith("policy/")} for a in agents]
    assert architecture_of(policy_only)["entity_embed"] == shape["entity_embed"]
    policy = AgentSetPolicy(path, 3)
    obs = FoodCollection(GameConfig(n_agents=3), 5, seed=1).reset()
    policy.generator.manual_seed(7)
    expected = ind.learner.act(obs, generator=torch.Generator().manual_seed(7))
    assert torch.equal(policy.actions(flatten_obs(obs)), expected)
    rows = score_agent_set(agents, GameConfig(), [3, 6], episodes=4, seed=0)
    assert all(math.isfinite(r.learned) for r in rows)


def test_architecture_of_a_mlp_set_is_its_variant_and_width() -> None:
    ind = Individual(GameConfig(n_agents=3), LearnerConfig(variant="r_maddpg", hidden=16, replay_capacity=10),
                     IndividualConfig(n_envs=1), seed=0)  # fmt: skip
    assert architecture_of([ind.agent_weights(k) for k in range(3)]) == {"variant": "r_maddpg", "hidden": 16}
