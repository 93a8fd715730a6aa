"""An Individual: determinism, checkpoint round trip, and agents as genes across game sizes."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest
import torch

from edpc_ray.config import MADDPG_UPDATE, IndividualConfig, LearnerConfig
from edpc_ray.envs.food_collection import FoodCollection, GameConfig, GameState, observe
from edpc_ray.individual import IDLE_ON_FOOD, REPAIR_SOURCE_ON_FOOD, Individual, TrainReport, idle_repairs, mean_of_made
from edpc_ray.learner import lr_scale
from edpc_ray.policies import claimed_food_actions, nearest_food_actions, scripted_actions

TIMING_FIELDS = {"wall_s", "env_steps_per_s", "updates_per_s"}
# Small and fast; gamma, the linear entity keys, the learning rates and MADDPG's actor and critic target as they
# were when the pinned numbers below were recorded (the defaults changed since: config/schema.py LearnerConfig).
SMALL = {
    "hidden": 16, "batch_size": 64, "warmup_transitions": 256, "update_every": 50, "replay_capacity": 20_000,
    "lr_actor": 1e-3, "lr_nature": 1e-3, **MADDPG_UPDATE,
}  # fmt: skip


def _individual(
    n_agents: int = 3, variant: str = "ra_maddpg", seed: int = 5, sigma: float = 1.0, **learner: object
) -> Individual:
    return Individual(
        GameConfig(n_agents=n_agents, noise_rate=sigma),
        LearnerConfig(variant=variant, **{**SMALL, **learner}),
        IndividualConfig(n_envs=8),
        seed=seed,
    )


def _numbers(report: TrainReport) -> dict[str, object]:
    """Everything a TrainReport says except the timings."""
    return {k: v for k, v in dataclasses.asdict(report).items() if k not in TIMING_FIELDS}


def test_same_seed_same_numbers() -> None:
    """Two individuals trained from scratch with the same seed report identical losses and rewards."""
    a, b = _individual(), _individual()
    for episodes in (32, 16):
        ra, rb = a.train(episodes), b.train(episodes)
        assert ra.updates > 0
        assert _numbers(ra) == _numbers(rb)
    assert (a.validate(16) == b.validate(16)).all()
    assert _numbers(_individual(seed=6).train(8)) != _numbers(_individual().train(8))


@pytest.mark.parametrize(
    "learner",
    [{}, {"entropy_bonus": 0.05, "entropy_target": 1.5}, {"n_step": 3, "actor_gradient": "expected"},
     {"bootstrap": "double"}, {"idle_repair_every": 3}],
)  # fmt: skip
def test_checkpoint_restore_continues_identically(learner: dict[str, object]) -> None:
    """restore(checkpoint) on a fresh individual continues exactly as the original.

    The checkpoint holds agents, optimisers, counters, generators and the adaptive entropy weights; the replay is
    not in it (it refills), so the fresh individual gets a copy of the replay as it was at the checkpoint.
    """
    a = _individual(**learner)
    a.train(32)
    if "entropy_target" in learner:
        assert not torch.equal(a.learner.entropy_beta, a.learner.initial_beta())  # it adapted: the test can fail
    ckpt, replay = copy.deepcopy(a.checkpoint()), copy.deepcopy(a.replay)
    expected = [_numbers(a.train(16)) for _ in range(2)]
    b = _individual(seed=99, **learner)  # another seed: everything that matters must come from the checkpoint
    b.restore(ckpt)
    b.replay = replay
    assert [_numbers(b.train(16)) for _ in range(2)] == expected


def _obs(n_agents: int, seed: int = 0) -> object:
    g = torch.Generator().manual_seed(seed)
    pos, vel = torch.rand(16, n_agents, 2, generator=g) * 2 - 1, torch.randn(16, n_agents, 2, generator=g)
    return observe(pos, vel, torch.rand(16, n_agents, 2, generator=g) * 1.8 - 0.9)


def test_agents_keep_their_behaviour_in_a_larger_set() -> None:
    """Agents of a 3-agent set, loaded into a 6-agent set, keep every weight and give the same logits and Q
    values on the same observation (the same entities): no weight of theirs depends on N."""
    small = _individual(3)
    small.train(32)
    agents = [small.agent_weights(k) for k in range(3)]
    order = [2, 0, 1, 1, 0, 2]  # P1' u P2': copies in any order
    large = Individual.from_agents([agents[k] for k in order], small.game, small.learner_config,
                                   small.individual_config, seed=11)  # fmt: skip
    assert large.n_agents == 6 and large.game.foods == 6
    for position, k in enumerate(order):
        moved = large.agent_weights(position)
        assert moved.keys() == agents[k].keys()
        assert all(torch.equal(moved[key], agents[k][key]) for key in moved)

    obs, actions = _obs(3), torch.softmax(torch.randn(16, 3, 5, generator=torch.Generator().manual_seed(1)), -1)
    as_agent = torch.tensor(order)  # owner o of the large set acts as agent order[o] of the 3-agent game
    with torch.no_grad():
        logits_small = small.learner.policy(obs, torch.arange(3))
        logits_large = large.learner.policy(obs, as_agent)
        q_small = small.learner.critic(obs, actions, torch.arange(3))
        q_large = large.learner.critic(obs, actions, as_agent)
    torch.testing.assert_close(logits_large, logits_small[as_agent], atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(q_large, q_small[as_agent], atol=1e-6, rtol=1e-6)
    assert large.learner.act(_obs(6)).shape == (16, 6, 5)  # and they act in the 6-agent game
    assert large.train(8).episodes == 8


def test_mismatched_agents_fail_clearly() -> None:
    small = _individual(3)
    agents = [small.agent_weights(k) for k in range(3)]
    large = _individual(6)
    with pytest.raises(ValueError, match="needs 6 agent dicts"):
        large.load_agents(agents)
    broken = {k: v for k, v in agents[0].items() if not k.startswith("nature/")}
    with pytest.raises(ValueError, match="missing keys"):
        large.load_agents([broken, *agents[1:], *agents])
    no_nature = _individual(3, variant="a_maddpg")
    with pytest.raises(ValueError, match="unexpected keys"):
        no_nature.load_agents(agents)
    mlp = _individual(3, variant="maddpg")
    mlp_agents = [mlp.agent_weights(k) for k in range(3)]
    with pytest.raises(ValueError, match="fixed number of agents"):
        Individual.from_agents(mlp_agents * 2, mlp.game, mlp.learner_config, mlp.individual_config, seed=1)
    with pytest.raises(IndexError):
        small.agent_weights(3)


def test_reference_policies_validate() -> None:
    ind = _individual(3, sigma=0.0)
    random, scripted = ind.validate(32, "true", "random"), ind.validate(32, "true", "scripted")
    assert random.shape == scripted.shape == (3,)
    assert scripted.mean() > random.mean() + 50


def _target_of(actions: torch.Tensor, state: GameState) -> torch.Tensor:
    """The food each agent steers toward (at rest, the force points straight at the target)."""
    force = torch.stack([actions[..., 1] - actions[..., 2], actions[..., 3] - actions[..., 4]], -1)
    to_food = state.food_pos.unsqueeze(1) - state.agent_pos.unsqueeze(2)  # [B, N, L, 2]
    cosine = (to_food * force.unsqueeze(2)).sum(-1) / (to_food.norm(dim=-1) * force.norm(dim=-1, keepdim=True))
    return cosine.argmax(-1)


def test_coordination_heuristics_pick_the_foods_they_say() -> None:
    """Agents 0 and 1 are both nearest food 0 (agent 0 closer), but agent 1 is the closest agent to food 1; agent 2
    is nearest food 2. "nearest" sends 0 and 1 to food 0; "claimed" (and the scripted assignment) sends 1 to food 1."""
    agent_pos = torch.tensor([[[0.0, 0.0], [0.3, 0.0], [0.6, 0.6]]])
    food_pos = torch.tensor([[[0.1, 0.0], [0.6, 0.2], [0.7, 0.7]]])
    state = GameState(agent_pos, torch.zeros_like(agent_pos), food_pos, 0)
    assert _target_of(nearest_food_actions(state), state).tolist() == [[0, 0, 2]]
    # agent 1's margins |d| - d_other: food 0: 0.2 - 0.1, food 1: 0.36 - 0.4 < 0 (it is the closest to food 1)
    assert _target_of(claimed_food_actions(state), state).tolist() == [[0, 1, 2]]
    assert _target_of(scripted_actions(state), state).tolist() == [[0, 1, 2]]


def test_coordination_heuristics_bracket_the_learner_ceiling() -> None:
    """On the same fixed games: random < nearest food (no coordination) < claimed food < scripted (central)."""
    ind = _individual(3, sigma=0.0)
    score = {
        p: float(ind.validate(128, "true", p, seed=11).mean()) for p in ("random", "nearest", "claimed", "scripted")
    }
    assert score["random"] < score["nearest"] < score["claimed"] < score["scripted"]
    fraction = {p: (score[p] - score["random"]) / (score["scripted"] - score["random"]) for p in score}
    assert 0.4 < fraction["nearest"] < 0.7 < fraction["claimed"] < 0.97  # README: 0.56 and 0.89 on 256 games


def test_mode_plays_each_agents_most_probable_action_deterministically() -> None:
    """policy="mode": one-hot argmax of each agent's logits, no random draw (two validations on the same games
    agree exactly), and a policy that always prefers +x plays +x at full force."""
    ind = _individual(3, sigma=0.0)
    obs = FoodCollection(ind.game, 4, seed=3, check=False).reset()
    actions = ind.learner.mode_actions(obs)
    logits = ind.learner.policy(obs, ind.learner.owner_agents).transpose(0, 1)
    assert actions.shape == (4, 3, 5) and torch.equal(actions.sum(-1), torch.ones(4, 3))
    assert torch.equal(actions.argmax(-1), logits.argmax(-1))
    assert np.array_equal(ind.validate(16, "true", "mode", seed=5), ind.validate(16, "true", "mode", seed=5))
    with torch.no_grad():
        ind.learner.policy.head.bias[:, 1] = 1e3  # +x dominates every other logit
    assert bool((ind.learner.mode_actions(obs).argmax(-1) == 1).all())


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        (lambda v: v.clone().fill_(float("nan")), "non-finite"),
        (lambda v: v.clone().fill_(float("inf")), "non-finite"),
        (lambda v: v.to(torch.bool), "torch.bool"),
        (lambda v: v.to(torch.int64), "torch.int64"),
        (lambda v: v.to(torch.complex64), "torch.complex64"),
        (lambda v: v.numpy(), "ndarray"),
    ],
    ids=["nan", "inf", "bool", "int", "complex", "numpy"],
)
def test_load_agents_requires_finite_floating_tensors(bad, message) -> None:
    ind = _individual(3)
    agents = [ind.agent_weights(k) for k in range(3)]
    key = sorted(agents[1])[0]
    before = ind.agent_weights(1)[key].clone()
    agents[1] = {**agents[1], key: bad(agents[1][key])}
    with pytest.raises(ValueError, match=rf"agent 1: {key} .*{message}"):
        ind.load_agents(agents)
    assert torch.equal(ind.agent_weights(1)[key], before)  # nothing was loaded


def test_load_agents_refuses_an_agent_that_is_not_a_dict() -> None:
    ind = _individual(3)
    agents = [ind.agent_weights(k) for k in range(3)]
    with pytest.raises(ValueError, match="agent 2 must be a dict of tensors"):
        ind.load_agents([*agents[:2], list(agents[2].values())])


# Recorded from the episode loops as they were before the shared rollout (edpc_ray/rollout.py): the same seed
# must give these numbers. The tolerances leave room for another CPU's float kernels, not for another draw order
# (which moves these rewards by whole units): numbers from before any update to 1e-6, from after the 12 updates
# (which carry a kernel's last-bit differences on; 7e-5 between an AVX-512 Xeon and an AVX2 EPYC, 1e-3 in a small
# critic loss) to 1e-3, the losses to 1e-2.
# The learned numbers were re-recorded when the encoder's 3H -> H layer became three accumulated H -> H products
# (nets.ObsEncoder.encode): the same draws, summed in another order; 12 updates carry that 1e-7 to ~1e-3.
PINNED_CURVE = (
    (8, -8.50466537475586, -8.2461519241333),
    (16, -15.950828552246094, -14.886128425598145),
    (24, -15.162610054016113, -15.638778686523438),
    (32, -12.123847961425781, -12.240962982177734),
)
PINNED_LOSSES = (0.008841349290580386, 0.1300074540906482, 1.5983324978086682)
PINNED_VALIDATE = (-12.945976912713377, -14.435844713269034, -14.728346292198694)
PINNED_VALIDATE_TRUE_300 = (-14.570077054823438, -14.055499997759858, -14.398098203775783)
PINNED_SCRIPTED_FIRST = (123.70510879904032, 122.44693768024445, 122.1022487282753)
PINNED_RANDOM_FIRST = (-1.1836302727460861, -7.138342350721359, -4.503053784370422)


def test_same_seed_gives_the_pinned_numbers() -> None:
    """train, validate (two rounds, the second cut) and the reference policies reproduce the recorded numbers."""
    ind = _individual()
    report = ind.train(32)
    assert report.updates == 12
    assert [c[0] for c in report.curve] == [c[0] for c in PINNED_CURVE]
    assert [x for c in report.curve for x in c[1:]] == pytest.approx([x for c in PINNED_CURVE for x in c[1:]], rel=1e-3)
    assert (report.critic_loss, report.actor_loss, report.nature_loss) == pytest.approx(PINNED_LOSSES, rel=1e-2)
    assert tuple(ind.validate(16)) == pytest.approx(PINNED_VALIDATE, rel=1e-3)
    assert tuple(ind.validate(300, "true")) == pytest.approx(PINNED_VALIDATE_TRUE_300, rel=1e-3)
    scripted = ind.episode_rewards(5, "true", "scripted", seed=3)
    random = ind.episode_rewards(5, "true", "random", seed=3)
    assert scripted.shape == random.shape == (5, 3)
    assert tuple(scripted[0]) == pytest.approx(PINNED_SCRIPTED_FIRST, rel=1e-6)
    assert tuple(random[0]) == pytest.approx(PINNED_RANDOM_FIRST, rel=1e-6)


def test_lr_decay_follows_the_stage_updates_and_survives_a_restore() -> None:
    learner = LearnerConfig(**{**SMALL, "lr_decay_start": 4, "lr_decay_updates": 16, "lr_final": 0.25})

    def make() -> Individual:
        return Individual(GameConfig(n_agents=3, noise_rate=1.0), learner, IndividualConfig(n_envs=8), seed=5)

    def scales(ind: Individual) -> list[float]:
        return [o.param_groups[0]["lr"] / ind.learner.base_lr(r) for r, o in ind.learner.optimizers.items()]

    ind = make()
    ind.train(40)  # 6 updates after the warm-up: inside the decay
    assert 4 < ind.updates < 20 and scales(ind) == pytest.approx([lr_scale(ind.updates - 1, 4, 16, 0.25)] * 3)
    twin = make()
    twin.restore(copy.deepcopy(ind.checkpoint()))  # the schedule reads the restored update count
    twin.train(8)
    assert scales(twin) == pytest.approx([lr_scale(twin.updates - 1, 4, 16, 0.25)] * 3)
    ind.train(64)
    assert ind.updates > 20 and scales(ind) == pytest.approx([0.25] * 3)  # past the decay's end


def test_train_until_trains_only_what_is_missing() -> None:
    ind = _individual()  # 8 games per round
    assert ind.train_until(16).episodes == 16 and ind.episodes_done == 16
    again = ind.train_until(16)  # a retried call: nothing twice
    assert (again.episodes, again.updates, again.curve) == (0, 0, ()) and math.isnan(again.mean_reward)
    early = copy.deepcopy(ind.checkpoint())
    assert ind.train_until(23).episodes == 8 and ind.episodes_done == 24  # whole rounds
    twin = _individual()
    twin.restore(early)  # an older checkpoint: catches up to the target
    assert twin.train_until(24).episodes == 8 and twin.episodes_done == 24


@pytest.mark.parametrize(("hold", "draws"), [(1, 0), (3, 9), (25, 1)])
def test_exploration_hold_draws_noise_once_per_hold(hold: int, draws: int) -> None:
    """learner.exploration_hold = k: the training games draw each agent's Gumbel noise at steps 0, k, 2k, ... of
    an episode (25 steps: 9 draws for k = 3) and act softmax(logits + held noise) in between; k = 1 is MADDPG's
    fresh sample each step (``act``'s own draw)."""
    ind = Individual(
        GameConfig(n_agents=3), LearnerConfig(exploration_hold=hold, **SMALL), IndividualConfig(n_envs=4), seed=2
    )
    drawn: list[torch.Tensor] = []
    draw = ind.learner.exploration_noise
    ind.learner.exploration_noise = lambda b: drawn.append(draw(b)) or drawn[-1]  # type: ignore[method-assign]
    ind.train(4)  # one round of 4 games
    assert len(drawn) == draws
    if drawn:
        assert drawn[0].shape == (3, 4, 5)
        state = ind.envs.state
        obs = observe(state.agent_pos, state.agent_vel, state.food_pos)
        logits = ind.learner.policy(obs, ind.learner.owner_agents)
        expected = torch.softmax(logits + drawn[-1], -1).transpose(0, 1)
        assert torch.allclose(ind.learner.act(obs, noise=drawn[-1]), expected)


def test_exploration_epsilon_stores_uniform_one_hot_actions() -> None:
    """learner.exploration_epsilon = 1: every training action is a one-hot action (the replay holds what was
    played); 0 (MADDPG's, pinned by SMALL) stores the policy's soft Gumbel samples."""

    def stored(epsilon: float) -> torch.Tensor:
        ind = Individual(GameConfig(n_agents=3), LearnerConfig(**{**SMALL, "exploration_epsilon": epsilon}),
                         IndividualConfig(n_envs=4), seed=2)  # fmt: skip
        ind.train(4)
        return ind.replay.actions[: len(ind.replay)]

    one_hot, soft = stored(1.0), stored(0.0)
    assert len(one_hot) == 100 and torch.equal(one_hot.sum(-1), torch.ones(100, 3))
    assert set(one_hot.unique().tolist()) == {0.0, 1.0} and len(one_hot.argmax(-1).unique()) == 5
    assert ((soft > 0) & (soft < 1)).float().mean() > 0.9


def test_actor_warmup_holds_the_policy_then_releases_it() -> None:
    """With ``actor_warmup`` W the first W updates leave every policy weight alone (the critic still learns) and
    report no actor loss; after W the policy moves."""
    ind = Individual(
        GameConfig(n_agents=3, noise_rate=1.0),
        LearnerConfig(**{**SMALL, "actor_warmup": 10}),
        IndividualConfig(n_envs=8),
        seed=5,
    )
    policy = [p.detach().clone() for p in ind.learner.policy.parameters()]
    critic = [p.detach().clone() for p in ind.learner.critic.parameters()]
    report = ind.train(24)  # 24 x 25 steps = 600 transitions: 256 warm-up, then (600 - 256) // 50 = 6 updates
    assert 0 < report.updates <= 10 and math.isnan(report.actor_loss) and math.isfinite(report.critic_loss)
    assert all(torch.equal(p, q) for p, q in zip(ind.learner.policy.parameters(), policy, strict=True))
    assert not all(torch.equal(p, q) for p, q in zip(ind.learner.critic.parameters(), critic, strict=True))
    report = ind.train(40)
    assert ind.updates > 10 and math.isfinite(report.actor_loss)
    assert not all(torch.equal(p, q) for p, q in zip(ind.learner.policy.parameters(), policy, strict=True))


def test_mean_of_made_skips_the_steps_not_made() -> None:
    nan = math.nan
    out = mean_of_made([(1.0, nan, nan), (3.0, 2.0, nan)])
    assert out[0] == 2.0 and out[1] == 2.0 and math.isnan(out[2])
    assert all(math.isnan(x) for x in mean_of_made([]))


def test_idle_repairs_pair_each_idle_agent_with_the_agent_on_a_food_most_often() -> None:
    assert idle_repairs(np.array([0.9, 0.05, 0.6])) == [(1, 0)]
    assert idle_repairs(np.array([0.0, 0.7, 0.02, 0.7])) == [(0, 1), (2, 1)]  # equals: the lowest index
    assert idle_repairs(np.array([0.8, IDLE_ON_FOOD, 0.5])) == []  # at the threshold an agent is not idle
    assert idle_repairs(np.array([0.9, 0.8, 0.7])) == []
    # before any agent has learned (none at REPAIR_SOURCE_ON_FOOD) nothing is copied, however idle they are
    assert idle_repairs(np.array([REPAIR_SOURCE_ON_FOOD - 0.01, 0.0, 0.0])) == []
    assert idle_repairs(np.array([REPAIR_SOURCE_ON_FOOD, 0.0, 0.3])) == [(1, 0)]


def test_copy_agent_copies_one_agents_networks_targets_and_adam_moments_over_another() -> None:
    ind = _individual(entropy_bonus=0.05, entropy_target=1.5)
    ind.train(32)
    learner = ind.learner
    before = [ind.agent_weights(k) for k in range(3)]
    moments = {key: [s[key].clone() for o in learner.optimizers.values() for s in o.state.values()]
               for key in ("exp_avg", "exp_avg_sq")}  # fmt: skip
    learner.entropy_beta = torch.tensor([0.1, 0.2, 0.3])
    learner.copy_agent(0, 2)
    after = [ind.agent_weights(k) for k in range(3)]
    assert all(torch.equal(after[2][key], before[0][key]) for key in before[0])  # targets included ("role_target/")
    assert any(key.startswith("critic_target/") for key in before[0])
    for k in (0, 1):
        assert all(torch.equal(after[k][key], before[k][key]) for key in before[k])
    for key, old in moments.items():
        new = [s[key] for o in learner.optimizers.values() for s in o.state.values()]
        assert all(torch.equal(n[2], o[0]) and torch.equal(n[:2], o[:2]) for n, o in zip(new, old, strict=True))
    assert learner.entropy_beta.tolist() == pytest.approx([0.1, 0.2, 0.1])
    with pytest.raises(IndexError, match="out of range"):
        learner.copy_agent(0, 3)
    ind.train(8)  # trains on from the copy
    assert ind.weights_finite()


def test_idle_repair_checks_at_its_update_boundaries_and_copies_the_idle_agents(monkeypatch) -> None:
    """Every ``idle_repair_every`` updates (at the end of the round that crosses the boundary) the set plays
    games of a seed derived from the boundary; an idle agent there becomes a copy of the best agent, reported in
    TrainReport.repairs."""
    ind = _individual(idle_repair_every=5)
    seen: list[tuple[int, int | None]] = []

    def ends_on_food(episodes: int, policy: str = "mode", seed: int | None = None) -> np.ndarray:
        seen.append((ind.updates, seed))
        assert policy == "mode"
        return np.array([0.8, 0.0, 0.4])

    monkeypatch.setattr(ind, "ends_on_food", ends_on_food)
    report = ind.train(48)  # 8 games a round: 200 transitions, 4 updates once the replay holds 256
    assert report.updates == ind.updates >= 10
    assert [u // 5 for u, _ in seen] == list(range(1, ind.updates // 5 + 1))  # one check per boundary crossed
    assert len({s for _, s in seen}) == len(seen)  # each boundary its own games
    assert report.repairs == tuple((u, 1, 0) for u, _ in seen)
    assert all(torch.equal(v, ind.agent_weights(0)[k]) for k, v in ind.agent_weights(1).items())
    mlp = _individual(variant="r_maddpg", idle_repair_every=5)  # MLP networks read agents in index order: no copies
    monkeypatch.setattr(mlp, "ends_on_food", ends_on_food)
    assert mlp.train(48).repairs == () and mlp.updates >= 10


def test_idle_repair_that_copies_nothing_leaves_training_unchanged() -> None:
    """The repair's check plays its own games and draws from no training stream: while it copies nothing (an
    untrained set has no agent on a food half the time), training matches a set without it number for number."""
    a, b = _individual(idle_repair_every=3), _individual()
    ra, rb = a.train(48), b.train(48)
    assert ra.updates >= 6 and ra.repairs == ()
    assert _numbers(ra) == _numbers(rb)
    assert (a.validate(16) == b.validate(16)).all()


@pytest.mark.parametrize(("dtype", "ran"), [("auto", "float32"), ("bfloat16", "bfloat16")])
def test_train_reports_the_dtype_its_updates_ran_in(dtype: str, ran: str) -> None:
    report = _individual(dtype=dtype, warmup_transitions=64).train(8)  # 8 games of 25 steps: 3 updates
    assert report.updates > 0 and report.dtype == ran
