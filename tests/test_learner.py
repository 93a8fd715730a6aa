"""The RA-MADDPG update: nature actor (eq. 8), critic (eqs. 10-11), actor (eq. 9), targets, per-agent clipping."""

from __future__ import annotations

import copy
import math
import platform
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from edpc_ray.bench.learner import synthetic_batch
from edpc_ray.config import MADDPG_UPDATE, VARIANTS, LearnerConfig
from edpc_ray.envs.food_collection import observe
from edpc_ray.envs.uncertainty import RewardNoise
from edpc_ray.learner import (
    BETA_RANGE,
    AgentSetLearner,
    actor_due,
    adapt_beta,
    clip_grad_norm_per_agent,
    cpu_flags,
    lr_scale,
    native_bf16,
    policy_entropy,
    polyak_update,
    resolve_dtype,
)
from edpc_ray.nets import StackedLinear, gumbel_softmax, owner_slice
from edpc_ray.process import keep_freed_memory
from edpc_ray.replay import Batch, Chain

N_AGENTS, N_FOODS, SAMPLES = 3, 3, 32
CriticStep = Callable[..., tuple[float, float, torch.Tensor | None]]


def _learner(**overrides: object) -> AgentSetLearner:
    # fp32 unless a test asks: the exact-math checks compare against fp32 references (dtype="auto" was bf16 on
    # CPUs with avx512_bf16/AMX until 2026-12-24, and is on CUDA); MADDPG's update (the defaults these tests were
    # written for) unless a test asks for the greedy setting's parts, which have tests of their own below
    config = LearnerConfig(**{**MADDPG_UPDATE, "hidden": 16, "batch_size": SAMPLES, "dtype": "float32", **overrides})
    return AgentSetLearner(config, N_AGENTS, N_FOODS, torch.Generator().manual_seed(1), torch.device("cpu"),
                           init_generator=torch.Generator().manual_seed(0))  # fmt: skip


def _batch(samples: int = SAMPLES, seed: int = 0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    pos, vel = torch.rand(samples, N_AGENTS, 2, generator=g) * 2 - 1, torch.randn(samples, N_AGENTS, 2, generator=g)
    food = torch.rand(samples, N_FOODS, 2, generator=g) * 1.8 - 0.9
    next_pos = (pos + 0.1 * vel).clamp(-1, 1)
    actions = torch.softmax(torch.randn(samples, N_AGENTS, 5, generator=g), -1)
    reward = torch.randn(samples, N_AGENTS, generator=g)
    return Batch(observe(pos, vel, food), actions, reward, observe(next_pos, vel, food))


def _params(module: nn.Module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def _same(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize("variant", VARIANTS)
def test_one_update_per_variant(variant: str) -> None:
    learner = _learner(variant=variant)
    batch = _batch()
    assert learner.act(batch.obs).shape == (SAMPLES, N_AGENTS, 5)
    stats = learner.update(batch)
    values = [stats.critic_loss, stats.actor_loss, stats.q_mean]
    if learner.config.nature:
        values += [stats.nature_loss, stats.nature_mean]
    else:
        assert stats.nature_loss != stats.nature_loss  # nan without a nature actor
    assert all(torch.isfinite(torch.tensor(values)))
    for role, online, target in learner.roles():
        for p, t in zip(online.parameters(), target.parameters(), strict=True):
            assert p.shape == t.shape and p.shape[0] == N_AGENTS, role


@pytest.mark.parametrize("lam", [1.0, 0.0])
def test_nature_converges_to_mean_minus_half_lambda(lam: float) -> None:
    """Eq. 8 on a stream of one fixed (s, a) with truncated-normal reward noise (sigma 3, theta 2): the
    minimiser of E[(r^ - r~)^2] + lambda r^ is E[r~] - lambda / 2 (lambda = 0: plain regression to the mean)."""
    learner = _learner(lr_nature=1e-2, nature_lambda=lam, hidden=8)
    one = _batch(1)
    samples = 128
    obs = type(one.obs)(*(x.expand(samples, *x.shape[1:]) for x in one.obs))
    actions = one.actions.expand(samples, -1, -1)
    mean = torch.tensor([1.0, -2.0, 0.5])  # per agent, at this (s, a)
    noise, g = RewardNoise(3.0, 2.0), torch.Generator().manual_seed(7)
    tail = []
    for step in range(500):
        if step == 300:  # smaller steps to read off the fixed point
            learner.optimizers["nature"].param_groups[0]["lr"] = 1e-3
        reward = noise.apply(mean.expand(samples, -1).contiguous(), g)
        r_hat, _ = learner.nature_step(Batch(obs, actions, reward, obs))
        if step >= 350:
            tail.append(r_hat.mean(1))
    estimate = torch.stack(tail).mean(0)
    print(f"lambda {lam}: r^ {estimate.tolist()} vs {(mean - lam / 2).tolist()}")
    torch.testing.assert_close(estimate, mean - lam / 2, atol=0.1, rtol=0.0)


def test_losses_touch_only_their_own_networks() -> None:
    """The critic loss leaves the nature's gradients and parameters untouched; the actor loss leaves the critic's
    parameters unchanged; the whole update moves the nature exactly as its own step alone would."""
    learner, batch = _learner(), _batch()
    nature_before, critic_before, policy_before = (_params(m) for m in (learner.nature, learner.critic,
                                                                        learner.policy))  # fmt: skip
    with torch.no_grad():
        y = learner.critic_target_value(batch, learner.nature(batch.obs, batch.actions, learner.owner_agents))
    learner.critic_step(batch, y)
    assert all(p.grad is None for p in learner.nature.parameters())
    assert _same(_params(learner.nature), nature_before) and _same(_params(learner.policy), policy_before)
    assert not _same(_params(learner.critic), critic_before)

    critic_before = _params(learner.critic)
    critic_grads = [p.grad.clone() for p in learner.critic.parameters() if p.grad is not None]
    learner.actor_step(batch)
    assert _same(_params(learner.critic), critic_before) and _same(_params(learner.nature), nature_before)
    assert _same([p.grad for p in learner.critic.parameters() if p.grad is not None], critic_grads)
    assert all(p.requires_grad for p in learner.critic.parameters())  # unfrozen again

    whole, alone = _learner(), _learner()
    whole.update(batch)
    alone.nature_step(batch)
    assert _same(_params(whole.nature), _params(alone.nature))


def test_critic_target_uses_nature_reward() -> None:
    """Eq. 11: with a nature actor the critic regresses on Nat(s, a) + gamma Q', not on the received reward."""
    for nature_reward in ("online", "target"):
        learner, batch = _learner(nature_reward=nature_reward, tau=1.0), _batch()
        net = learner.nature if nature_reward == "online" else learner.nature_target
        with torch.no_grad():
            r_hat = net(batch.obs, batch.actions, learner.owner_agents)
        state = learner.generator.get_state()
        expected = learner.critic_target_value(batch, r_hat)
        learner.generator.set_state(state)
        shifted = Batch(batch.obs, batch.actions, batch.reward + 100.0, batch.next_obs)  # received reward unused
        seen: list[torch.Tensor] = []
        learner.critic_step = _recording(learner.critic_step, seen)  # type: ignore[method-assign]
        learner.update(shifted)
        # the nature step draws no randoms, so the target policy's Gumbel noise is the same as in `expected`
        torch.testing.assert_close(seen[0], expected, atol=1e-6, rtol=1e-6)


def _recording(critic_step: CriticStep, seen: list[torch.Tensor]) -> CriticStep:
    def record(batch: Batch, y: torch.Tensor, **kwargs: bool) -> tuple[float, float, torch.Tensor | None]:
        seen.append(y)
        return critic_step(batch, y, **kwargs)

    return record


def test_polyak_tau_zero_and_one() -> None:
    g = torch.Generator().manual_seed(0)
    online, target = StackedLinear(2, 3, 4, generator=g), StackedLinear(2, 3, 4, generator=g)
    before = _params(target)
    polyak_update(online, target, 0.0)
    assert _same(_params(target), before)
    polyak_update(online, target, 1.0)
    assert _same(_params(target), _params(online))


def test_targets_trail_online_networks_after_an_update() -> None:
    learner = _learner(variant="ra_maddpg", tau=0.01)
    initial = {role: _params(target) for role, _, target in learner.roles()}
    learner.update(_batch())
    for role, online, target in learner.roles():
        assert not _same(_params(target), _params(online)), role
        assert not _same(_params(target), initial[role]), role  # moved a little towards the online network


def test_per_agent_gradient_clipping() -> None:
    """Agent k's norm over slice k of every gradient is clipped to max_norm (as clip_grad_norm_ on agent k's
    networks alone); agents below max_norm keep their gradients exactly."""
    g = torch.Generator().manual_seed(0)
    module = nn.Sequential(StackedLinear(3, 4, 5, generator=g), StackedLinear(3, 5, 2, generator=g))
    for p in module.parameters():
        p.grad = torch.randn(p.shape, generator=g) * torch.tensor([10.0, 0.01, 1.0]).view(-1, *([1] * (p.dim() - 1)))
    before = [p.grad.clone() for p in module.parameters()]
    expected = []
    for k in range(3):
        single = owner_slice(module, [k])
        for p, g in zip(single.parameters(), before, strict=True):
            p.grad = g[k : k + 1].clone()
        nn.utils.clip_grad_norm_(single.parameters(), 0.5)
        expected.append([p.grad[0] for p in single.parameters()])
    norms = clip_grad_norm_per_agent(list(module.parameters()), 0.5)
    assert norms[0] > 0.5 and norms[1] < 0.5
    after = torch.cat([p.grad.flatten(1) for p in module.parameters()], 1).norm(dim=1)
    assert after[0] <= 0.5 + 1e-6 and after[2] <= 0.5 + 1e-6
    for p, b in zip(module.parameters(), before, strict=True):
        assert torch.equal(p.grad[1], b[1])  # below the norm: untouched
    for k in range(3):
        for p, e in zip(module.parameters(), expected[k], strict=True):
            torch.testing.assert_close(p.grad[k], e, atol=1e-7, rtol=1e-6)


def test_agent_state_round_trip_and_errors() -> None:
    learner = _learner()
    states = [learner.agent_state(k) for k in (2, 0, 1)]
    other = _learner()
    other.load_agent_states(states)
    assert all(torch.equal(other.agent_state(i)[key], states[i][key]) for i in range(3) for key in states[i])
    with pytest.raises(ValueError, match="needs 3 agent dicts"):
        other.load_agent_states(states[:2])
    broken = dict(states[0])
    broken.pop("policy/head.weight")
    with pytest.raises(ValueError, match="missing keys"):
        other.load_agent_states([broken, states[1], states[2]])
    wider = _learner(hidden=8)
    with pytest.raises(ValueError, match="hidden sizes must match"):
        wider.load_agent_states(states)


def test_update_is_deterministic() -> None:
    a, b, batch = _learner(), _learner(), _batch()
    assert a.update(batch) == b.update(batch)
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values(), strict=True))


def test_owner_slice_learner_copy_is_independent() -> None:
    learner = _learner()
    clone = copy.deepcopy(learner)
    clone.update(_batch())
    assert not _same(_params(clone.critic), _params(learner.critic))


def test_benches_run_quick(capsys: pytest.CaptureFixture[str]) -> None:
    """Both learner benchmarks run end to end in --quick mode (speed is not asserted in tests)."""
    from edpc_ray.bench import learner as bench_learner
    from edpc_ray.bench import train as bench_train

    assert bench_learner.main(["--quick"]) == 0
    assert bench_train.main(["--quick"]) == 0
    out = capsys.readouterr().out
    assert "stacked upd/s" in out and "env-steps/s" in out


def test_bench_learner_judges_the_peak_share_by_the_cpus_kind() -> None:
    """Issue 9's target: 40 % of the fp32 peak on a CPU with AVX-512, 60 % on one without; the summary says
    which applied."""
    from edpc_ray.bench.learner import Row, target_peak_fraction, target_summary

    avx512, avx2 = frozenset({"avx2", "avx512f"}), frozenset({"avx2", "fma"})
    assert (target_peak_fraction(avx512), target_peak_fraction(avx2)) == (0.40, 0.60)
    row = Row(12, 1024, "float32", 1.0, 0.5, 50.0, 50.0, 0.5)  # 50 GFLOP/s = 50 % of a 100 GFLOP/s peak
    targets, ceiling = target_summary([row], 100.0, avx512).splitlines()
    assert targets.endswith("target on a CPU with AVX-512 40%: met)")
    assert target_summary([row], 100.0, avx2).splitlines()[0].endswith("target on a CPU without AVX-512 60%: MISSED)")
    assert target_summary([row._replace(n_agents=6)], 100.0, avx2) is None
    # half the op time in matmuls: the matmuls alone run at 100 GFLOP/s, all of the peak
    assert "alone run at 100.0 GFLOP/s = 100% of the peak" in ceiling
    assert ceiling.endswith("within that ceiling: it needs 40% of the op time in matmuls, 50% now")
    assert "(50% of its op time now)" in ceiling
    slow = target_summary([row._replace(stacked_updates_per_s=0.5, matmul_share=0.8)], 100.0, avx2)
    assert slow.endswith("= 31% of the peak, what the update would reach with no time outside matmuls (20% of its "
                         "op time now); the target is ABOVE that ceiling")  # fmt: skip


def test_bench_learn_runs_quick(capsys: pytest.CaptureFixture[str]) -> None:
    """``bench learn --quick`` trains from scratch, validates against random, scripted and the two heuristics,
    prints the table."""
    from edpc_ray.bench import learn as bench_learn

    assert bench_learn.main(["--quick"]) == 0
    out = capsys.readouterr().out
    assert "edpc_ray bench learn: CPU" in out and "torch thread" in out
    assert "upd@50%" in out and "fin/best" in out and "nearest food" in out
    assert "entropy" in out and "dead actions" in out and "  mode " in out
    assert "idle agents" in out
    table = out.split("claimed  mode idle repairs\n")[-1].strip().splitlines()
    assert len(table) == 1 and table[0].split()[:2] == ["2", "0"]
    nearest, claimed, mode = (float(x) for x in table[0].split()[-5:-2])  # fractions: random 0, scripted 1
    assert 0.2 < nearest < claimed <= 1.05 and -1 < mode < 1.05
    assert table[0].split()[-2] in ("0", "1", "2")  # idle agents at the last check, of N = 2
    assert table[0].split()[-1] == "0"  # no copies: --quick trains fewer updates than idle_repair_every


def test_bench_learn_keeps_every_set_flag(capsys: pytest.CaptureFixture[str]) -> None:
    """``--set a=1 --set b=2`` applies both, as ``--set a=1 b=2`` does (a repeated flag once replaced the earlier)."""
    from edpc_ray.bench import learn as bench_learn

    assert bench_learn.main(["--quick", "--set", "tau=0.02", "--set", "gamma=0.8", "lr_decay_start=7"]) == 0
    learner_line = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("learner:"))
    assert "gamma=0.8 tau=0.02" in learner_line and "lr_decay_start=7 " in learner_line


def test_mode_validation_is_the_mode_score_and_the_share_of_games_an_agent_ends_on_a_food() -> None:
    """With every agent holding still ('no force' from the start, zero initial velocity) an agent ends on a food in
    the validation games where it starts within the occupancy distance of one (but for the few games where two
    agents start in contact and push each other); the share is per agent, over rounds of EVAL_BATCH games as
    validation plays them, and the score is validation's mode score to the bit."""
    from edpc_ray.bench.learn import VALIDATION_SEED, mode_validation
    from edpc_ray.config import IndividualConfig
    from edpc_ray.envs.food_collection import OCCUPANCY_DIST, EntityObs, FoodCollection, GameConfig
    from edpc_ray.individual import EVAL_BATCH, Individual

    ind = Individual(GameConfig(n_agents=3), LearnerConfig(hidden=8, batch_size=8), IndividualConfig(n_envs=2), 0)

    def hold_still(obs: EntityObs) -> torch.Tensor:
        return F.one_hot(torch.zeros(obs.self_.shape[:2], dtype=torch.long), 5).float()  # action 0: no force

    ind.learner.mode_actions = hold_still  # type: ignore[method-assign]
    episodes = 4000  # 15 rounds of 256 games and one of 160
    games = FoodCollection(ind.game, EVAL_BATCH, seed=VALIDATION_SEED, check=False)
    starts = []
    for done in range(0, episodes, EVAL_BATCH):
        games.reset()  # what each round's episode starts from (as validation's games do)
        start = games.state
        starts.append((torch.cdist(start.agent_pos, start.food_pos) < OCCUPANCY_DIST).any(-1)[: episodes - done])
    expected = torch.cat(starts).float().mean(0).numpy()
    score, share = mode_validation(ind, episodes)
    assert share.shape == (3,) and float(abs(share - expected).max()) <= 3 / 4000 and float(share.min()) > 0
    assert (ind.ends_on_food(episodes, seed=VALIDATION_SEED) == share).all()
    assert score == float(ind.validate(episodes, rewards="true", policy="mode", seed=VALIDATION_SEED).mean())


def test_bench_learn_summary_over_seeds(capsys: pytest.CaptureFixture[str]) -> None:
    """``--seeds`` trains each seed (two at a time in spawned processes), prints a table per seed and the
    summary; the same seed gives the same cells in a worker as in-process."""
    from edpc_ray.bench import learn as bench_learn

    assert bench_learn.main(["--quick", "--seeds", "0", "1", "--jobs", "2"]) == 0
    out = capsys.readouterr().out
    assert "seed 0:" in out and "seed 1:" in out and "over 2 seeds" in out
    summary = out.split("per seed (best / final)\n")[-1].strip().splitlines()
    assert len(summary) == 1 and summary[0].split()[:3] == ["2", "0", "2"]
    assert bench_learn.main(["--quick", "--seed", "1"]) == 0
    alone = capsys.readouterr().out.strip().splitlines()[-1]
    assert alone in out.split("seed 1:")[1]


def test_summary_is_mean_and_standard_error_over_seeds() -> None:
    from edpc_ray.bench.learn import Cell, Check, format_summary, mean_and_error, meets_target

    def cell(best: float, final: float, n: int = 3) -> Cell:
        checks = (Check(10, 1.0, 0.0, best, mode=best + 0.05), *(Check(20 + k, 2.0, 0.0, final) for k in range(3)))
        return Cell(n, 3.0, -10.0, 100.0, checks)

    assert mean_and_error([0.5, 0.7]) == pytest.approx((0.6, 0.1))
    assert math.isnan(mean_and_error([0.5])[1])
    assert meets_target(cell(0.85, 0.84)) and not meets_target(cell(0.85, 0.70)) and not meets_target(cell(0.7, 0.7))
    assert meets_target(cell(0.72, 0.72, n=6)) and meets_target(cell(0.9, 0.9, n=4)) is None
    line = format_summary({0: [cell(0.85, 0.84)], 1: [cell(0.65, 0.60)]}).splitlines()[1]
    assert line.split()[:9] == ["3", "3", "2", "0.75", "±", "0.10", "0.72", "±", "0.12"]
    assert line.split()[9:13] == ["1/2", "0.80", "±", "0.10"]  # the mode's best: 0.90 and 0.70
    assert "s0 0.85 / 0.84, s1 0.65 / 0.60" in line


def test_action_distribution_reports_entropy_and_dead_actions() -> None:
    learner, batch = _learner(), _batch()
    entropy, probs = learner.action_distribution(batch.obs)
    assert entropy.shape == (N_AGENTS,) and probs.shape == (N_AGENTS, 5)
    assert bool(((entropy > 0) & (entropy <= math.log(5) + 1e-6)).all())
    assert torch.allclose(probs.sum(-1), torch.ones(N_AGENTS))
    with torch.no_grad():
        learner.policy.head.bias[1, 0] = -50.0  # agent 1 never takes action 0
    entropy_after, probs_after = learner.action_distribution(batch.obs)
    assert float(probs_after[1, 0]) < 1e-6 and float(probs_after[0, 0]) > 0.01
    assert float(entropy_after[1]) < float(entropy[1]) and torch.equal(entropy_after[0], entropy[0])


def test_bench_learn_overrides() -> None:
    from edpc_ray.bench.learn import parse_overrides

    assert parse_overrides(["hidden=32", "lr_actor=3e-3", "food_relations=false"]) == {
        "hidden": 32, "lr_actor": 3e-3, "food_relations": False,
    }  # fmt: skip
    with pytest.raises(ValueError, match="learner field"):
        parse_overrides(["no_such_field=1"])


def test_cpu_flags_and_native_bf16_detection(tmp_path) -> None:
    amx = tmp_path / "amx"
    amx.write_text("processor\t: 0\nmodel name\t: Some Xeon\nflags\t\t: fpu avx512f avx512_bf16 amx_bf16 amx_tile\n")
    plain = tmp_path / "plain"
    plain.write_text("processor\t: 0\nflags\t\t: fpu sse avx2 avx512f\n")
    assert {"avx512_bf16", "amx_bf16"} <= cpu_flags(amx)
    assert "avx512_bf16" not in cpu_flags(plain)
    assert cpu_flags(tmp_path / "missing") == frozenset()
    cpu = torch.device("cpu")
    assert native_bf16(cpu, cpu_flags(amx)) and not native_bf16(cpu, cpu_flags(plain))
    assert native_bf16(cpu, frozenset({"amx_bf16"})) and native_bf16(cpu, frozenset({"avx512_bf16"}))
    assert resolve_dtype("auto", cpu, cpu_flags(amx)) == "float32"  # native, but bf16 gains little on a CPU
    assert resolve_dtype("auto", cpu, cpu_flags(plain)) == "float32"
    assert resolve_dtype("float32", cpu, cpu_flags(amx)) == "float32"
    assert resolve_dtype("bfloat16", cpu, cpu_flags(plain)) == "bfloat16"  # asked for explicitly: honoured
    if not torch.cuda.is_available():
        assert not native_bf16(torch.device("cuda"), frozenset({"amx_bf16"}))


def test_auto_dtype_follows_this_machine() -> None:
    learner = _learner(dtype="auto")
    assert learner.dtype == "float32"  # on every CPU (resolve_dtype); bf16 only when asked for
    assert LearnerConfig().dtype == "auto"


def test_bfloat16_update_is_finite_and_close_to_float32() -> None:
    """A bf16-autocast update gives finite losses near the fp32 ones and moves the weights the same way."""
    fp32, bf16, batch = _learner(dtype="float32"), _learner(dtype="bfloat16"), _batch(samples=128)
    before = _params(fp32.policy) + _params(fp32.critic)
    a, b = fp32.update(batch), bf16.update(batch)
    for name in ("critic_loss", "actor_loss", "nature_loss", "q_mean", "nature_mean"):
        x, y = getattr(a, name), getattr(b, name)
        assert torch.isfinite(torch.tensor(y)), (name, y)
        assert abs(x - y) <= 0.05 * abs(x) + 0.02, (name, x, y)
    after32 = _params(fp32.policy) + _params(fp32.critic)
    after16 = _params(bf16.policy) + _params(bf16.critic)
    step32 = torch.cat([(x - w).flatten() for x, w in zip(after32, before, strict=True)])
    step16 = torch.cat([(x - w).flatten() for x, w in zip(after16, before, strict=True)])
    assert all(p.dtype == torch.float32 for p in bf16.parameters())  # master weights stay fp32
    assert torch.isfinite(step16).all()
    assert torch.nn.functional.cosine_similarity(step32, step16, dim=0) > 0.9


@pytest.mark.parametrize(
    ("variant", "entropy_bonus", "actor_gradient", "bootstrap", "actor_values"),
    [("ra_maddpg", 0.0, "gumbel", "policy", "after"), ("maddpg", 0.0, "gumbel", "policy", "after"),
     ("ra_maddpg", 0.5, "gumbel", "policy", "after"), ("ra_maddpg", 0.0, "expected", "policy", "after"),
     ("r_maddpg", 0.0, "expected", "policy", "after"), ("ra_maddpg", 0.0, "gumbel", "greedy", "after"),
     ("r_maddpg", 0.0, "gumbel", "double", "after"), ("ra_maddpg", 0.0, "greedy", "greedy", "after"),
     ("r_maddpg", 0.0, "greedy", "policy", "after"), ("ra_maddpg", 0.0, "greedy", "greedy", "before"),
     ("ra_maddpg", 0.0, "expected", "policy", "before"), ("r_maddpg", 0.0, "greedy", "policy", "before")],
)  # fmt: skip
def test_per_agent_loop_reference_is_the_same_update(
    variant: str, entropy_bonus: float, actor_gradient: str, bootstrap: str, actor_values: str,
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    """The benchmark's reference (1-owner networks updated one agent after another, as public MADDPG code does)
    computes the same update as the stacked learner: with deterministic actions (softmax instead of a Gumbel
    sample) and tau = 0 (its in-turn target updates then change nothing), every agent ends with the same weights.
    ``actor_values`` before: the actor's values come from the critic before its step (the stacked critic's one
    forward pass serves both)."""
    from edpc_ray.bench import learner as bench_learner

    def softmax(logits: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        return torch.softmax(logits, -1)

    monkeypatch.setattr("edpc_ray.learner.gumbel_softmax", softmax)
    monkeypatch.setattr(bench_learner, "gumbel_softmax", softmax)
    stacked = _learner(variant=variant, tau=0.0, entropy_bonus=entropy_bonus, actor_gradient=actor_gradient,
                       bootstrap=bootstrap, actor_values=f"{actor_values}_critic_step")  # fmt: skip
    loop = bench_learner.PerAgentLoop(stacked)
    batch = _batch()
    stacked.update(batch)
    loop.update(batch)
    # Adam's first step is lr g / (|g| + eps): on a gradient entry near 0 it turns float noise between the two
    # orders of summation into up to ~3e-5 of weight (seen on an AVX2 EPYC); a wrong update moves weights by ~lr
    for k, nets in enumerate(loop.agents):
        for role, online, _ in stacked.roles():
            for (name, p), q in zip(online.named_parameters(), nets[role].parameters(), strict=True):
                torch.testing.assert_close(q[0], p[k], atol=2e-4, rtol=1e-5, msg=f"agent {k} {role}/{name}")


@pytest.mark.parametrize(("variant", "critic_embed"), [("ra_maddpg", False), ("ra_maddpg", True), ("r_maddpg", False)])
@pytest.mark.parametrize("n_agents", [1, 3, 9])
def test_own_action_values_are_q_at_each_one_hot_own_action(variant: str, critic_embed: bool, n_agents: int) -> None:
    """Column a of own_action_values is the critic with every owner's own action replaced by one-hot a (the
    actor update's own_actions path), at N = 1 (no others) and more; the 5 candidate tokens of a sample share
    its entities (and, with ``critic_embed``, their embedding)."""
    config = LearnerConfig(variant=variant, hidden=16, food_relations=True, entity_embed_critic=critic_embed,
                           dtype="float32")  # fmt: skip
    learner = AgentSetLearner(config, n_agents, n_agents,
                              torch.Generator().manual_seed(0), torch.device("cpu"),
                              init_generator=torch.Generator().manual_seed(1))  # fmt: skip
    batch = synthetic_batch(n_agents, n_agents, 11)
    with torch.no_grad():
        q_all = learner.critic.own_action_values(batch.obs, batch.actions, learner.owner_agents)
        assert q_all.shape == (n_agents, 11, 5)
        for a in range(5):
            one_hot = F.one_hot(torch.full((n_agents, 11), a), 5).float()
            q = learner.critic(batch.obs, batch.actions, learner.owner_agents, own_actions=one_hot)
            torch.testing.assert_close(q_all[..., a], q, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("variant", ["ra_maddpg", "r_maddpg"])
@pytest.mark.parametrize("n_agents", [1, 3])
def test_values_and_own_action_values_are_forward_and_own_action_values(variant: str, n_agents: int) -> None:
    """The critic step's one pass (``values_and_own_action_values``) returns bitwise what ``forward`` and
    ``own_action_values`` return apart, and Q's gradient is forward's; the action values carry no graph."""
    config = LearnerConfig(variant=variant, hidden=16, dtype="float32")
    learner = AgentSetLearner(config, n_agents, n_agents, torch.Generator().manual_seed(0), torch.device("cpu"),
                              init_generator=torch.Generator().manual_seed(1))  # fmt: skip
    batch = learner.observed(synthetic_batch(n_agents, n_agents, 11))
    critic, owners = learner.critic, learner.owner_agents
    q, q_all = critic.values_and_own_action_values(batch.obs, batch.actions, owners)
    assert not q_all.requires_grad and q_all.shape == (n_agents, 11, 5)
    q.square().sum().backward()
    shared_grads = [p.grad.clone() if p.grad is not None else None for p in critic.parameters()]
    critic.zero_grad(set_to_none=True)
    q_apart = critic(batch.obs, batch.actions, owners)
    q_apart.square().sum().backward()
    with torch.no_grad():
        q_all_apart = critic.own_action_values(batch.obs, batch.actions, owners)
    assert torch.equal(q, q_apart) and torch.equal(q_all, q_all_apart)
    grads = [p.grad for p in critic.parameters()]
    assert [g is None for g in grads] == [g is None for g in shared_grads]  # (at N = 1 no other-agent attention)
    assert all(a is None or torch.equal(a, b) for a, b in zip(shared_grads, grads, strict=True))


@pytest.mark.parametrize("actor_values", ["before_critic_step", "after_critic_step"])
def test_the_greedy_actor_takes_its_values_from_the_critic_actor_values_names(actor_values: str) -> None:
    """``actor_values``: the greedy actor's a* comes from the critic as the critic loss saw it (before its step)
    or after its step. With a critic step large enough to move a*, the update's actor loss is the cross-entropy
    to the a* of the critic it names, and not to the other's."""
    learner = _learner(variant="ra_maddpg", actor_gradient="greedy", bootstrap="greedy", logit_penalty=0.0,
                       lr_critic=0.5, actor_values=actor_values)  # fmt: skip
    batch = _batch()
    obs = learner.observed(batch)

    def cross_entropy_to_best() -> float:
        with torch.no_grad():
            best = learner.critic.own_action_values(obs.obs, obs.actions, learner.owner_agents).argmax(-1)
            logits = learner.policy(obs.obs, learner.owner_agents)
            return F.cross_entropy(logits.flatten(0, 1), best.flatten()).item()

    before = cross_entropy_to_best()
    policy = copy.deepcopy(learner.policy)
    stats = learner.update(batch)
    learner.policy, stepped = policy, learner.policy  # the policy as the actor step saw it
    after = cross_entropy_to_best()
    learner.policy = stepped
    assert before != pytest.approx(after, rel=1e-3)  # the critic step moved a*: the two can be told apart
    expected, other = (before, after) if actor_values == "before_critic_step" else (after, before)
    assert stats.actor_loss == pytest.approx(expected, rel=1e-5)
    assert stats.actor_loss != pytest.approx(other, rel=1e-3)


def test_expected_actor_gradient_moves_each_policy_towards_its_best_action() -> None:
    """With actor_gradient=expected, one policy step raises pi(a|o) of the action with the highest Q(.., e_a, ..)
    on average over the batch (the expected gradient is pi_a (Q_a - V) per logit), and draws no Gumbel noise."""
    learner = _learner(actor_gradient="expected", logit_penalty=0.0, lr_actor=1e-2)
    batch = _batch()
    with torch.no_grad():
        q_all = learner.critic.own_action_values(batch.obs, batch.actions, learner.owner_agents)  # [N, M, 5]
        best = q_all.mean(1).argmax(-1)  # [N]
        before = torch.softmax(learner.policy(batch.obs, learner.owner_agents), -1).mean(1)  # [N, 5]
    state = learner.generator.get_state()
    learner.actor_step(batch)
    assert torch.equal(learner.generator.get_state(), state)
    with torch.no_grad():
        after = torch.softmax(learner.policy(batch.obs, learner.owner_agents), -1).mean(1)
    rows = torch.arange(N_AGENTS)
    assert bool((after[rows, best] > before[rows, best]).all())


def test_greedy_actor_gradient_is_the_cross_entropy_to_the_best_one_hot_action() -> None:
    """With actor_gradient=greedy, the policy loss is -log pi_i(a*|o_i) per sample (a* = argmax_a Q_i(.., e_a,
    ..)) plus the logit penalty, each agent's step raises pi(a*|o) on average, and no Gumbel noise is drawn."""
    learner = _learner(actor_gradient="greedy", logit_penalty=0.0, lr_actor=1e-2)
    batch = _batch()
    with torch.no_grad():
        q_all = learner.critic.own_action_values(batch.obs, batch.actions, learner.owner_agents)  # [N, M, 5]
        best = q_all.argmax(-1)  # [N, M]
        logits = learner.policy(batch.obs, learner.owner_agents)
        cross_entropy = F.cross_entropy(logits.flatten(0, 1), best.flatten(), reduction="none").view(best.shape)
        before = torch.softmax(logits, -1).gather(-1, best[..., None]).mean((1, 2))  # [N]
    state = learner.generator.get_state()
    loss = learner.actor_step(batch)
    assert torch.equal(learner.generator.get_state(), state)
    assert loss == pytest.approx(cross_entropy.mean().item(), rel=1e-5)
    with torch.no_grad():
        after = torch.softmax(learner.policy(batch.obs, learner.owner_agents), -1).gather(-1, best[..., None])
    assert bool((after.mean((1, 2)) > before).all())


@pytest.mark.parametrize("variant", ["ra_maddpg", "r_maddpg"])
@pytest.mark.parametrize("bootstrap", ["policy", "greedy", "double"])
def test_bootstrap_values_the_own_next_action_by_the_policy_or_the_best_one_hot_action(
    variant: str, bootstrap: str
) -> None:
    """y = r + gamma Q'_i(s', a'): the others' a'_j = a Gumbel sample of pi'_j (the same draw for every
    bootstrap), the own a'_i = that sample (policy), the one-hot action of the highest Q'_i (greedy), or the one
    of the highest online Q_i, valued by Q'_i (double, never above greedy)."""
    learner = _learner(variant=variant, bootstrap=bootstrap, gamma=0.9)
    with torch.no_grad():  # the target critic apart from the online one, so that greedy and double differ
        for p in learner.critic_target.parameters():
            p.add_(0.3 * torch.randn(p.shape, generator=torch.Generator().manual_seed(p.numel())))
    batch, reward = _batch(), torch.randn(N_AGENTS, SAMPLES)
    state = learner.generator.get_state()
    y = learner.critic_target_value(batch, reward)
    learner.generator.set_state(state)
    with torch.no_grad():
        sample = gumbel_softmax(learner.policy_target(batch.next_obs, learner.owner_agents), learner.generator)
        others = sample.transpose(0, 1)
        on_policy = learner.critic_target(batch.next_obs, others, learner.owner_agents)
        per_action = torch.stack([
            learner.critic_target(batch.next_obs, others, learner.owner_agents,
                                  own_actions=F.one_hot(torch.full((N_AGENTS, SAMPLES), a), 5).float())
            for a in range(5)
        ], -1)  # fmt: skip
        online = torch.stack([
            learner.critic(batch.next_obs, others, learner.owner_agents,
                           own_actions=F.one_hot(torch.full((N_AGENTS, SAMPLES), a), 5).float())
            for a in range(5)
        ], -1)  # fmt: skip
    want = {
        "policy": on_policy,
        "greedy": per_action.amax(-1),
        "double": per_action.gather(-1, online.argmax(-1, keepdim=True)).squeeze(-1),
    }[bootstrap]
    torch.testing.assert_close(y, reward + 0.9 * want, atol=1e-5, rtol=1e-5)
    if bootstrap == "double":  # the two critics disagree somewhere, and then double is below greedy
        assert bool((online.argmax(-1) != per_action.argmax(-1)).any())
        assert bool((want <= per_action.amax(-1)).all())


def _chain(batch: Batch, k: int, steps: list[int], seed: int = 3) -> Batch:
    """``batch`` with a Chain of k later steps (random states), of which sample m uses the first steps[m] - 1."""
    m = batch.actions.shape[0]
    later = _batch(m * k, seed)
    mask = (torch.arange(1, k + 1) < torch.tensor(steps).unsqueeze(1)).float()
    chain = Chain(later.obs, later.actions, later.reward.view(m, k, N_AGENTS), mask, torch.tensor(steps))
    return batch._replace(chain=chain)


@pytest.mark.parametrize("variant", ["ra_maddpg", "a_maddpg"])
def test_n_step_return_sums_the_chains_rewards_and_discounts_the_bootstrap(variant: str) -> None:
    """y = r_t + sum_k gamma^k r_{t+k} (k < steps) + gamma^steps Q'(s'): the chain's rewards are the nature
    actor's predictions with a nature actor (eq. 11), the received rewards without one; a chain of 1 step is
    the 1-step target."""
    learner = _learner(variant=variant, gamma=0.9)
    steps = [1, 2, 3, 3] * (SAMPLES // 4)
    batch = _chain(_batch(), 2, steps)
    reward = torch.randn(N_AGENTS, SAMPLES)
    later_sum, discount = learner.chain_terms(batch)
    total = reward + later_sum
    chain = batch.chain
    if learner.nature is not None:
        with torch.no_grad():
            later = learner.nature(chain.obs, chain.actions, learner.owner_agents).view(N_AGENTS, SAMPLES, 2)
    else:
        later = chain.reward.permute(2, 0, 1)
    s = torch.tensor(steps)
    want = reward + 0.9 * later[..., 0] * (s >= 2) + 0.81 * later[..., 1] * (s >= 3)
    torch.testing.assert_close(total, want)
    torch.testing.assert_close(discount, 0.9 ** s.float())
    assert learner.chain_terms(batch._replace(chain=None)) == (0.0, 0.9)
    masked = learner.chain_terms(_chain(_batch(), 2, [1] * SAMPLES))
    assert torch.equal(masked[0], torch.zeros(N_AGENTS, SAMPLES)) and bool((masked[1] == 0.9).all())


def test_lr_scale_is_constant_then_linear_then_final() -> None:
    assert [lr_scale(u, 100, 0, 0.1) for u in (0, 200, 10**6)] == [1.0, 1.0, 1.0]  # length 0: constant
    assert lr_scale(100, 100, 50, 0.1) == 1.0
    assert lr_scale(125, 100, 50, 0.1) == pytest.approx(0.55)
    assert lr_scale(150, 100, 50, 0.1) == pytest.approx(0.1)
    assert lr_scale(10**6, 100, 50, 0.1) == pytest.approx(0.1)


def test_set_lr_scale_scales_every_optimiser_and_reload_restarts_at_the_configured_rates() -> None:
    learner = _learner(lr_actor=3e-3, lr_critic=1e-2, lr_nature=2e-2)
    learner.set_lr_scale(0.5)
    assert {r: o.param_groups[0]["lr"] for r, o in learner.optimizers.items()} == pytest.approx(
        {"policy": 1.5e-3, "critic": 5e-3, "nature": 1e-2}
    )
    learner.load_agent_states([learner.agent_state(k) for k in range(N_AGENTS)])  # a new stage: new optimisers
    assert {r: o.param_groups[0]["lr"] for r, o in learner.optimizers.items()} == pytest.approx(
        {"policy": 3e-3, "critic": 1e-2, "nature": 2e-2}
    )


def _minor_faults() -> int:
    return int(Path("/proc/self/stat").read_text().rpartition(")")[2].split()[7])  # field 10, minflt


@pytest.mark.skipif(platform.system() != "Linux", reason="glibc's mallopt and /proc are Linux's")
def test_keep_freed_memory_makes_a_freed_large_block_reusable_without_page_faults() -> None:
    """Without it glibc unmaps a freed 64 MB block and the next one faults in all of its 16,384 pages."""
    assert keep_freed_memory()
    faults = []
    for _ in range(4):  # the suite's earlier allocations leave the heap fragmented: the first reuse may miss
        before = _minor_faults()
        block = torch.empty(16 << 20)  # 64 MB of fp32
        block.fill_(1.0)
        faults.append(_minor_faults() - before)
        del block
    assert min(faults[1:]) < 1_000, faults


def test_bench_flop_count_includes_the_encoders_in_place_accumulation() -> None:
    """The split output layer accumulates with ``baddbmm_``; the FLOP count (and so % of peak) must see it."""
    from edpc_ray.bench.learner import count_gflop

    a, b, c = torch.randn(2, 8, 4), torch.randn(2, 4, 3), torch.zeros(2, 8, 3)
    expected = 2 * 2 * 8 * 4 * 3 / 1e9
    assert count_gflop(lambda: torch.baddbmm(c, a, b)) == pytest.approx(expected)
    assert count_gflop(lambda: c.clone().baddbmm_(a, b)) == pytest.approx(expected)


def test_bench_matmul_share_splits_matmul_time_from_the_rest() -> None:
    from edpc_ray.bench.learner import matmul_share

    a, x = torch.randn(256, 256), torch.randn(1 << 16)
    assert matmul_share(lambda: [a @ a for _ in range(4)]) > 0.8
    assert matmul_share(lambda: [torch.relu(x) for _ in range(4)]) == 0.0


def test_bench_learn_decays_over_the_second_half_of_the_budget_unless_set() -> None:
    from edpc_ray.bench.learn import with_decay

    learner = LearnerConfig()
    decayed = with_decay(learner, 8000, {})
    assert (decayed.lr_decay_start, decayed.lr_decay_updates) == (4000, 4000)
    assert with_decay(learner, 8000, {"lr_decay_updates": 0}) is learner  # --set chose: kept as given


def test_entity_embedding_can_be_the_policys_alone() -> None:
    """``entity_embed_critic=false``: the policy embeds entities, the critic and the nature actor keep linear keys
    (their O x M x N tokens are where an embedding costs); the agent dicts carry exactly those weights."""
    both = _learner(food_relations=True, entity_embed=8, entity_embed_critic=True)
    policy_only = _learner(food_relations=True, entity_embed=8, entity_embed_critic=False)
    for learner, critic_embeds in ((both, True), (policy_only, False)):
        assert learner.policy.encoder.food_attention.embed is not None
        for net in (learner.critic, learner.nature, learner.critic_target):
            assert (net.encoder.food_attention.embed is not None) is critic_embeds
            assert (net.encoder.other_attention.embed is not None) is critic_embeds
    keys = set(policy_only.agent_state(0))
    assert "policy/encoder.food_attention.embed.weight" in keys
    assert not any(k.startswith(("critic", "nature")) and ".embed." in k for k in keys)
    stats = policy_only.update(_batch())
    assert math.isfinite(stats.critic_loss) and math.isfinite(stats.actor_loss)


def test_actor_due_waits_out_the_warmup_then_steps_every_delay() -> None:
    assert [actor_due(u, 0, 1) for u in range(4)] == [True] * 4  # the defaults: every update
    assert [actor_due(u, 3, 1) for u in range(6)] == [False, False, False, True, True, True]
    assert [actor_due(u, 2, 3) for u in range(9)] == [False, False, True, False, False, True, False, False, True]


def test_policy_entropy_is_ln5_for_uniform_and_0_for_one_action() -> None:
    h = policy_entropy(torch.tensor([[0.0] * 5, [0.0, 0.0, 0.0, 0.0, 60.0]]))
    torch.testing.assert_close(h, torch.tensor([math.log(5), 0.0]), atol=1e-6, rtol=0)


def test_update_without_the_actor_leaves_the_policy_and_trains_the_rest() -> None:
    learner, batch = _learner(), _batch()
    policy, critic, nature = _params(learner.policy), _params(learner.critic), _params(learner.nature)
    stats = learner.update(batch, actor=False)
    assert math.isnan(stats.actor_loss) and math.isfinite(stats.critic_loss) and math.isfinite(stats.nature_loss)
    assert _same(_params(learner.policy), policy)
    assert not _same(_params(learner.critic), critic) and not _same(_params(learner.nature), nature)


def test_entropy_bonus_raises_the_policys_entropy() -> None:
    """The same updates with and without the bonus: with a large beta the policy's entropy ends higher (and the
    bonus enters the actor loss as -beta x entropy)."""
    batch = _batch(samples=128)
    entropies = []
    for beta in (0.0, 5.0):
        learner = _learner(entropy_bonus=beta, logit_penalty=0.0, lr_actor=3e-2)
        for _ in range(20):
            learner.update(batch)
        entropies.append(learner.action_distribution(batch.obs)[0].mean().item())
    assert entropies[1] > entropies[0] + 0.05, entropies
    assert entropies[1] > 0.95 * math.log(5), entropies


def test_adapt_beta_rises_below_the_target_falls_above_and_stays_in_range() -> None:
    beta = torch.tensor([0.03, 0.03, 5.0, 2e-4])
    out = adapt_beta(beta, torch.tensor([0.1, 1.2, 0.0, 1.6]), target=0.5, rate=0.01)
    assert out[0] > beta[0] and out[1] < beta[1]
    torch.testing.assert_close(out[0], beta[0] * math.exp(0.01 * 0.4))
    for _ in range(2000):
        beta = adapt_beta(beta, torch.tensor([0.0, 0.0, 1.6, 1.6]), target=0.5, rate=0.01)
    assert beta.tolist() == pytest.approx([BETA_RANGE[1]] * 2 + [BETA_RANGE[0]] * 2)


def test_entropy_target_holds_the_policys_entropy_up_and_restarts_each_stage() -> None:
    """With a target near uniform the per-agent weights grow while the policy is sharper than that, and the
    agents' entropy ends higher than without; a new stage (load_agent_states) starts the weights again at
    entropy_bonus.

    Compared on the mean over agents: one agent's entropy is not monotone in its own weight over 100 updates (the
    others' policies, and so the critic, differ between the two runs); with the default rate (0.01) one agent
    ended sharper on 3 of 4 batch seeds on an AVX-512 CPU while passing on an AVX2 one, float rounding alone."""
    batch, entropies = _batch(samples=128), []
    for target in (0.0, 1.5):
        learner = _learner(entropy_bonus=0.01, entropy_target=target, entropy_rate=0.05, lr_actor=3e-2)
        for _ in range(100):
            learner.update(batch)
        entropies.append(learner.action_distribution(batch.obs)[0])
    assert (learner.entropy_beta > 0.01).all(), learner.entropy_beta
    assert entropies[1].mean() > entropies[0].mean() + 0.15, entropies
    learner.load_agent_states([learner.agent_state(k) for k in range(N_AGENTS)])
    assert torch.equal(learner.entropy_beta, torch.full((N_AGENTS,), 0.01))
