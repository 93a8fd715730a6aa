"""Stacked networks: the batched computation over owners equals each agent's networks run on their own, and
the attention networks compute eqs. 12-15 as written (checked against a plain per-sample reference)."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from edpc_ray.envs.food_collection import EntityObs, flat_obs_dim, observe
from edpc_ray.nets import (
    AttentionCritic,
    AttentionPolicy,
    EntityAttention,
    MLPCritic,
    MLPPolicy,
    ObsEncoder,
    Observed,
    StackedLinear,
    agent_attention,
    attend,
    entity_features,
    epsilon_actions,
    gumbel_noise,
    gumbel_softmax,
    observed,
    owner_slice,
    permute_runs,
    value_output,
)

N_AGENTS, N_FOODS, SAMPLES, HIDDEN, HEADS = 4, 3, 6, 16, 2
TOL = 1e-5


def _obs(n_agents: int = N_AGENTS, n_foods: int = N_FOODS, samples: int = SAMPLES, seed: int = 0) -> EntityObs:
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(samples, n_agents, 2, generator=g) * 2 - 1
    vel = torch.randn(samples, n_agents, 2, generator=g)
    food = torch.rand(samples, n_foods, 2, generator=g) * 1.8 - 0.9
    return observe(pos, vel, food)


def _actions(shape: tuple[int, ...], seed: int = 1) -> Tensor:
    return torch.softmax(torch.randn(*shape, 5, generator=torch.Generator().manual_seed(seed)), -1)


def _grads(module: nn.Module) -> dict[str, Tensor]:
    return {n: (p.grad if p.grad is not None else torch.zeros_like(p)) for n, p in module.named_parameters()}


def _init(seed: int = 3) -> torch.Generator:
    """The generator a network's initial weights are drawn from."""
    return torch.Generator().manual_seed(seed)


def _networks(kind: str, owners: int = N_AGENTS) -> nn.Module:
    obs_dim = flat_obs_dim(N_AGENTS, N_FOODS)
    rich = {"food_relations": True, "entity_embed": 8, "generator": _init()}
    return {
        "attention_policy": lambda: AttentionPolicy(owners, HIDDEN, HEADS, generator=_init()),
        "attention_critic": lambda: AttentionCritic(owners, HIDDEN, HEADS, generator=_init()),
        # food relation features and an entity embedding before attention (LearnerConfig options)
        "rich_policy": lambda: AttentionPolicy(owners, HIDDEN, HEADS, **rich),
        "rich_critic": lambda: AttentionCritic(owners, HIDDEN, HEADS, **rich),
        "mlp_policy": lambda: MLPPolicy(owners, obs_dim, HIDDEN, generator=_init()),
        "mlp_critic": lambda: MLPCritic(owners, N_AGENTS, obs_dim, HIDDEN, generator=_init()),
    }[kind]()


def _run(net: nn.Module, owner_agents: Tensor, own_actions: Tensor | None = None) -> Tensor:
    obs = _obs()
    if isinstance(net, AttentionPolicy | MLPPolicy):
        return net(obs, owner_agents)
    return net(obs, _actions((SAMPLES, N_AGENTS)), owner_agents, own_actions=own_actions)


@pytest.mark.parametrize(
    "kind", ["attention_policy", "attention_critic", "rich_policy", "rich_critic", "mlp_policy", "mlp_critic"]
)
@pytest.mark.parametrize("own_path", [False, True])
def test_stacked_equals_each_agent_alone(kind: str, own_path: bool) -> None:
    """Slice k of every stacked parameter, as a 1-owner network acting as agent k, gives the same output and
    the same gradients (the own_actions path is the one the actor update uses)."""
    if own_path and "policy" in kind:
        pytest.skip("policies have no own_actions path")
    stacked = _networks(kind)
    owners = torch.arange(N_AGENTS)
    weights = torch.randn(N_AGENTS, SAMPLES, *(() if "critic" in kind else (5,)), generator=_init(4))
    own = _actions((N_AGENTS, SAMPLES), seed=5).requires_grad_() if own_path else None
    out = _run(stacked, owners, own)
    (out * weights).sum().backward()
    for k in range(N_AGENTS):
        single = owner_slice(stacked, [k])
        own_k = own.detach()[k : k + 1].clone().requires_grad_() if own_path else None
        out_k = _run(single, torch.tensor([k]), own_k)
        torch.testing.assert_close(out_k[0], out[k].detach(), atol=TOL, rtol=TOL)
        (out_k * weights[k : k + 1]).sum().backward()
        stacked_grads, single_grads = _grads(stacked), _grads(single)
        for name, g in single_grads.items():
            torch.testing.assert_close(g[0], stacked_grads[name][k], atol=TOL, rtol=TOL, msg=name)
        if own_path:
            torch.testing.assert_close(own_k.grad[0], own.grad[k], atol=TOL, rtol=TOL)


def test_own_actions_path_equals_swapping_the_action() -> None:
    """Q_i with own_actions equals Q_i on the joint action with a_i replaced, value and gradients, whether or not
    the critic's parameters require gradients (the actor update freezes them)."""
    critic = _networks("attention_critic")
    obs, actions = _obs(), _actions((SAMPLES, N_AGENTS))
    own = _actions((N_AGENTS, SAMPLES), seed=7)
    for frozen in (False, True):
        critic.requires_grad_(not frozen)
        critic.zero_grad(set_to_none=True)
        own_a = own.clone().requires_grad_()
        q = critic(obs, actions, torch.arange(N_AGENTS), own_actions=own_a)
        q.sum().backward()
        for k in range(N_AGENTS):
            swapped = actions.clone()
            own_b = own[k].clone().requires_grad_()
            swapped[:, k] = own_b
            single = owner_slice(critic, [k])
            single.requires_grad_(not frozen)
            q_k = single(obs, swapped, torch.tensor([k]))[0]
            torch.testing.assert_close(q[k].detach(), q_k.detach(), atol=TOL, rtol=TOL)
            q_k.sum().backward()
            torch.testing.assert_close(own_a.grad[k], own_b.grad, atol=TOL, rtol=TOL)
            if not frozen:
                for name, g in _grads(single).items():
                    torch.testing.assert_close(g[0], _grads(critic)[name][k], atol=TOL, rtol=TOL, msg=name)
    critic.requires_grad_(True)


def test_shared_linear_equals_per_owner_linear() -> None:
    layer = StackedLinear(3, 7, 5, generator=_init())
    x = torch.randn(4, 2, 7, generator=_init(4))
    expected = torch.stack([x @ layer.weight[o] + layer.bias[o] for o in range(3)])
    torch.testing.assert_close(layer.shared(x), expected)
    torch.testing.assert_close(layer(x.expand(3, 4, 2, 7)), expected)


def test_grid_layers_reorder_their_weight_not_the_input() -> None:
    """input_grid (a, b): the input arrives indexed (j, i) for weight rows indexed (i, j); output_grid likewise for
    the columns and the bias. Same parameters, the same function of the reindexed input and output."""
    owners, a, b, out = 3, 4, 5, 6
    plain = StackedLinear(owners, a * b, a * b, generator=_init())
    grid = StackedLinear(owners, a * b, a * b, generator=_init(), input_grid=(a, b), output_grid=(a, b))
    assert all(torch.equal(p, q) for p, q in zip(plain.parameters(), grid.parameters(), strict=True))
    x = torch.randn(owners, 7, a, b, generator=_init(4))  # indexed (i, j)
    expected = plain(x.flatten(2)).unflatten(2, (a, b)).transpose(2, 3).flatten(2)  # output reindexed (j, i)
    torch.testing.assert_close(grid(x.transpose(2, 3).flatten(2)), expected)
    wide = StackedLinear(owners, 8 * b, out, generator=_init(), input_grid=(8, b))  # > 32 inputs: baddbmm path
    xw = torch.randn(owners, 7, 8, b, generator=_init(5))
    torch.testing.assert_close(
        wide(xw.transpose(2, 3).flatten(2)), torch.baddbmm(wide.bias.unsqueeze(1), xw.flatten(2), wide.weight)
    )
    with pytest.raises(ValueError, match="input_grid"):
        StackedLinear(owners, 10, out, generator=_init(), input_grid=(3, 3))


@pytest.mark.parametrize("kind", ["attention_critic", "mlp_critic"])
def test_critic_values_leave_in_fp32_under_a_bf16_autocast(kind: str) -> None:
    """Q's last layer runs in fp32 under a bf16 autocast (``value_output``): the values the greedy target and
    actor compare keep fp32's resolution, not bf16's 8 bits; outside an autocast it is the plain layer."""
    net = _networks(kind)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        q = _run(net, torch.arange(N_AGENTS))
        q_all = net.own_action_values(_obs(), _actions((SAMPLES, N_AGENTS)), torch.arange(N_AGENTS))
    assert q.dtype == q_all.dtype == torch.float32
    assert (q.float() != q.to(torch.bfloat16).float()).any()  # finer than bf16's steps
    layer, x = StackedLinear(2, 8, 1, generator=_init()), torch.randn(2, 5, 8, generator=_init(3))
    torch.testing.assert_close(value_output(layer, x), layer(x).squeeze(-1), rtol=0, atol=0)
    expected = layer(x.bfloat16().float()).squeeze(-1)  # the bf16 input, the layer in fp32
    with torch.autocast("cpu", dtype=torch.bfloat16):
        torch.testing.assert_close(value_output(layer, x.bfloat16()), expected, rtol=0, atol=0)


def test_agent_attention_gradients_keep_fp32_precision_under_a_bf16_autocast() -> None:
    """Eqs. 13-14 run in fp32 under a bf16 autocast (``agent_attention``). Encodings of different agents by one
    encoder are alike, so the softmax's backward subtracts nearly equal products h_ij . dv; computed in bf16 they
    cancel to noise. The case here: a shared part plus 1 % differences per agent, at values bf16 holds exactly.
    Computed in bf16, the gradients came out at a cosine of 0.07 to the exact ones (float64 on the same
    values); through ``agent_attention`` they must be within 1e-4 of it."""
    owners, m, n, hidden = 3, 64, 6, 32
    gen = _init(5)
    h = torch.randn(owners, m, 1, hidden, generator=gen) + 0.01 * torch.randn(owners, m, n, hidden, generator=gen)
    g = torch.randn(owners, m, hidden, generator=gen)
    dv = torch.randn(owners, m, hidden, generator=gen)
    is_own = F.one_hot(torch.arange(owners), n).bool()

    h, g = h.bfloat16().float(), g.bfloat16().float()  # values bf16 holds exactly: only the arithmetic differs

    def grads(dtype: torch.dtype) -> tuple[Tensor, Tensor]:
        hx, gx = h.to(dtype).requires_grad_(), g.to(dtype).requires_grad_()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == torch.bfloat16):
            v = agent_attention(hx, gx, is_own)
        assert v.dtype == (torch.float64 if dtype == torch.float64 else torch.float32)  # the bf16 case too
        (v.double() * dv.double()).sum().backward()
        return hx.grad.double(), gx.grad.double()

    exact = grads(torch.float64)
    for dtype in (torch.bfloat16, torch.float32):  # fp32: the plain computation
        for a, b in zip(exact, grads(dtype), strict=True):
            assert F.cosine_similarity(a.flatten(), b.flatten(), 0) > 1 - 1e-4, dtype


def test_gumbel_softmax_draws_its_noise_in_fp32_for_bf16_logits() -> None:
    """bf16 logits (a policy under a bf16 autocast) get the same fp32 Gumbel noise as fp32 logits: the sample
    differs only by the logits' own rounding, and the noise keeps its tail above bf16's ceiling of 5.5."""
    logits = torch.randn(4, 256, 5, generator=_init(7)).bfloat16()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = gumbel_softmax(logits, _init(8))
    want = gumbel_softmax(logits.float(), _init(8))
    assert got.dtype == torch.float32
    torch.testing.assert_close(got, want, rtol=0, atol=0)
    assert gumbel_noise((100_000,), _init(9), torch.device("cpu")).max() > 6.0


def _reference_attention(att: EntityAttention, o: int, s: Tensor, x: Tensor) -> Tensor:
    """Plain multi-head attention of embedding s [H] over entities x [E, F] for owner o."""
    q = (s @ att.query.weight[o] + att.query.bias[o]).view(att.heads, att.features)
    pooled = []
    for h in range(att.heads):
        alpha = torch.softmax(x @ q[h] / math.sqrt(att.features), 0)
        pooled.append((alpha.unsqueeze(1) * x).sum(0))
    return F.relu(torch.cat(pooled) @ att.value.weight[o] + att.value.bias[o])


def _reference_encoder(enc: ObsEncoder, o: int, self_in: Tensor, foods: Tensor, others: Tensor) -> Tensor:
    s = F.relu(self_in @ enc.self_embed.weight[o] + enc.self_embed.bias[o])
    ctx = [s, _reference_attention(enc.food_attention, o, s, foods)]
    ctx.append(_reference_attention(enc.other_attention, o, s, others))
    return F.relu(torch.cat(ctx) @ enc.out.weight[o] + enc.out.bias[o])


def _lin(layer: StackedLinear, o: int, x: Tensor) -> Tensor:
    return x @ layer.weight[o] + layer.bias[o]


def test_attention_policy_matches_reference() -> None:
    policy = _networks("attention_policy")
    obs = _obs()
    foods, others = entity_features(obs)
    logits = policy(obs, torch.arange(N_AGENTS))
    for o in range(N_AGENTS):
        for m in range(SAMPLES):
            h = _reference_encoder(policy.encoder, o, obs.self_[m, o], foods[m, o], others[m, o])
            torch.testing.assert_close(logits[o, m], _lin(policy.head, o, h), atol=TOL, rtol=TOL)


def test_attention_critic_matches_eqs_12_to_15() -> None:
    """Q_i = F2([F1(h_ii), v_i]), v_i = sum_{j != i} alpha_ij h_ij, alpha = softmax_j((W_h h_ii)^T (W_l h_ij))."""
    critic = _networks("attention_critic")
    obs, actions = _obs(), _actions((SAMPLES, N_AGENTS))
    foods, others = entity_features(obs)
    q = critic(obs, actions, torch.arange(N_AGENTS))
    for i in range(N_AGENTS):
        for m in range(SAMPLES):
            h = torch.stack([
                _reference_encoder(critic.encoder, i, torch.cat([obs.self_[m, j], actions[m, j]]),
                                   foods[m, j], others[m, j])
                for j in range(N_AGENTS)
            ])  # fmt: skip
            beta = _lin(critic.w_l, i, h) @ _lin(critic.w_h, i, h[i])  # eq. 15, both biases kept
            others_j = [j for j in range(N_AGENTS) if j != i]
            alpha = torch.softmax(beta[others_j], 0)  # eq. 14
            v = (alpha.unsqueeze(1) * h[others_j]).sum(0)  # eq. 13
            hidden = F.relu(_lin(critic.f2a, i, torch.cat([F.relu(_lin(critic.f1, i, h[i])), v])))
            torch.testing.assert_close(q[i, m], _lin(critic.f2b, i, hidden)[0], atol=TOL, rtol=TOL)


@pytest.mark.parametrize("n_agents", [2, 9])
def test_attention_critic_any_agent_count(n_agents: int) -> None:
    """One critic (no N-dependent weight) on games of different N; owner o may act as any agent."""
    critic = AttentionCritic(3, HIDDEN, HEADS, generator=_init())
    obs, actions = _obs(n_agents, 5), _actions((SAMPLES, n_agents))
    owner_agents = torch.tensor([1, 0, 1])
    q = critic(obs, actions, owner_agents)
    assert q.shape == (3, SAMPLES) and bool(torch.isfinite(q).all())
    for o in range(3):
        q_o = owner_slice(critic, [o])(obs, actions, owner_agents[o : o + 1])
        torch.testing.assert_close(q_o[0], q[o], atol=TOL, rtol=TOL)


def test_food_relation_features() -> None:
    """Each food's nearest-other-agent distance and the margin, against a brute-force loop; N = 1 has none."""
    obs = _obs()
    foods, _ = entity_features(obs, food_relations=True)
    assert foods.shape == (SAMPLES, N_AGENTS, N_FOODS, 5)
    for m in range(SAMPLES):
        for i in range(N_AGENTS):
            for l in range(N_FOODS):
                food = obs.foods[m, i, l]
                nearest = min((food - obs.others[m, i, k, :2]).norm() for k in range(N_AGENTS - 1))
                torch.testing.assert_close(foods[m, i, l, 3], nearest)
                torch.testing.assert_close(foods[m, i, l, 4], food.norm() - nearest)
    alone, _ = entity_features(_obs(1, 2), food_relations=True)
    assert bool(torch.isfinite(alone).all()) and alone.shape[-1] == 5


@pytest.mark.parametrize("n_agents", [1, 2, 6])
def test_rich_networks_any_agent_count(n_agents: int) -> None:
    """With food relations and entity embeddings the networks still have no weight that depends on N or L."""
    critic = AttentionCritic(3, HIDDEN, HEADS, food_relations=True, entity_embed=8, generator=_init())
    policy = AttentionPolicy(3, HIDDEN, HEADS, food_relations=True, entity_embed=8, generator=_init())
    obs, actions = _obs(n_agents, 5), _actions((SAMPLES, n_agents))
    owner_agents = torch.tensor([0, 0, 0]) if n_agents == 1 else torch.tensor([1, 0, 1])
    q, logits = critic(obs, actions, owner_agents), policy(obs, owner_agents)
    assert q.shape == (3, SAMPLES) and logits.shape == (3, SAMPLES, 5)
    assert bool(torch.isfinite(q).all()) and bool(torch.isfinite(logits).all())
    for o in range(3):
        q_o = owner_slice(critic, [o])(obs, actions, owner_agents[o : o + 1])
        torch.testing.assert_close(q_o[0], q[o], atol=TOL, rtol=TOL)


def _backward_nodes(output: Tensor) -> set[str]:
    """The names of every autograd node ``output`` depends on."""
    seen, names, stack = set(), set(), [output.grad_fn]
    while stack:
        node = stack.pop()
        if node is None or node in seen:
            continue
        seen.add(node)
        names.add(type(node).__name__)
        stack.extend(next_node for next_node, _ in node.next_functions)
    return names


@pytest.mark.parametrize("kind", ["attention_policy", "attention_critic", "rich_policy", "rich_critic"])
def test_no_in_place_op_on_a_view_in_the_backward_graph(kind: str) -> None:
    """The attention networks relu their layers in place on the layers' own outputs, never on a reshaped view of
    them: autograd would then copy the whole gradient twice (CopySlices), ~2 % of an update's op time at N = 12."""
    net = _networks(kind)
    for own_actions in (None, _actions((N_AGENTS, SAMPLES, 5)) if "critic" in kind else None):
        names = _backward_nodes(_run(net, torch.arange(N_AGENTS), own_actions).sum())
        assert "CopySlices" not in names and "ReluBackward0" in names


def test_attend_shares_one_entity_set_among_consecutive_queries() -> None:
    """K consecutive queries over one [O, S, E, F] entity set (the critic's candidate own tokens) attend exactly
    as over K copies of it; a query count that does not split over the sets is refused."""
    g = torch.Generator().manual_seed(0)
    owners, sets, k, entities, features, heads = 2, 3, 5, 4, 6, 2
    q = torch.randn(owners, sets * k, heads * features, generator=g)
    x = torch.randn(owners, sets, entities, features, generator=g)
    copies = x.repeat_interleave(k, dim=1)  # [O, S * K, E, F]
    torch.testing.assert_close(attend(q, x, heads), attend(q, copies, heads))
    with pytest.raises(ValueError, match="do not split evenly"):
        attend(q[:, :-1], x, heads)


@pytest.mark.parametrize(
    ("width", "dtype"), [(4, torch.float32), (2, torch.float32), (4, torch.bfloat16), (3, torch.float32)]
)
def test_permute_runs_moves_the_bits_of_values_and_gradients_unchanged(width: int, dtype: torch.dtype) -> None:
    """``permute_runs`` is ``permute(...).contiguous()`` bit for bit, forward and backward, whether its rows are
    moved as 16- or 8-byte elements (4 or 2 fp32, 4 bf16) or, 12 bytes, as they are; any bit pattern (NaNs,
    subnormals) survives; a gradient whose rows are not aligned (sliced from a wider one) takes the same path."""
    g = torch.Generator().manual_seed(0)
    bits = torch.randint(-(2**15), 2**15, (3, 7, 5, width * 2 if dtype == torch.float32 else width), generator=g)
    x = bits.to(torch.int16).view(dtype)  # every bit pattern, NaNs and subnormals included
    dims = (1, 2, 0, 3)
    assert torch.equal(permute_runs(x, dims).view(torch.int16), x.permute(dims).contiguous().view(torch.int16))
    x = torch.randn(3, 7, 5, width, generator=g).to(dtype).requires_grad_(True)
    wide = torch.randn(7, 5, 3, width + 1, generator=g).to(dtype)  # the gradient: a slice of it, misaligned rows
    grads = []
    for fn in (permute_runs, lambda t, d: t.permute(d).contiguous()):
        x.grad = None
        y = fn(x, dims)
        assert y.is_contiguous() and y.shape == (7, 5, 3, width)
        y.backward(wide[..., :width])
        grads.append(x.grad.clone())
    assert torch.equal(grads[0].view(torch.int16), grads[1].view(torch.int16))
    with pytest.raises(ValueError, match="keeps the last dimension last"):
        permute_runs(x, (3, 1, 2, 0))


def test_single_agent_game_has_no_other_context() -> None:
    critic, policy = (
        AttentionCritic(1, HIDDEN, HEADS, generator=_init()),
        AttentionPolicy(1, HIDDEN, HEADS, generator=_init()),
    )
    obs = _obs(1, 2)
    assert critic(obs, _actions((SAMPLES, 1)), torch.tensor([0])).shape == (1, SAMPLES)
    assert policy(obs, torch.tensor([0])).shape == (1, SAMPLES, 5)


def test_observed_computes_the_features_once_and_checks_their_width() -> None:
    """Networks read an ``Observed`` (features computed once per batch, as the learner's update does) exactly as
    the raw observation; one built for the other food-feature width is refused."""
    obs, actions = _obs(), _actions((SAMPLES, N_AGENTS))
    owners = torch.arange(N_AGENTS)
    for kind in ("rich_policy", "rich_critic", "attention_critic"):
        net = _networks(kind)
        seen = observed(obs, net.food_relations)
        assert isinstance(seen, Observed) and observed(seen, net.food_relations) is seen
        args = () if "policy" in kind else (actions,)
        torch.testing.assert_close(net(seen, *args, owners), net(obs, *args, owners), atol=0, rtol=0)
    # one owner (as the per-agent loop plays): a raw observation gives its features for that agent alone
    policy = _networks("rich_policy")
    single, me = owner_slice(policy, [2]), torch.tensor([2])
    seen = observed(obs, policy.food_relations)
    torch.testing.assert_close(single(obs, me), single(seen, me), atol=0, rtol=0)
    torch.testing.assert_close(single(obs, me)[0], policy(obs, owners)[2])
    with pytest.raises(ValueError, match="food_relations=False"):
        _networks("attention_policy")(observed(obs, True), owners)


def test_owner_slice_copies() -> None:
    policy = _networks("attention_policy")
    single = owner_slice(policy, [2])
    with torch.no_grad():
        next(single.parameters()).add_(1.0)
    assert not torch.equal(next(single.parameters())[0], next(policy.parameters())[2])
    assert all(p.shape[0] == 1 for p in single.parameters())


def test_epsilon_actions_replace_a_share_of_rows_by_uniform_one_hot_actions() -> None:
    """epsilon 0 returns the input without a draw; epsilon 1 a one-hot action per row, every action drawn;
    0.3 replaces ~30 % of rows (20,000 rows: 0.3 +- 0.015 is ~4.6 standard deviations) and leaves the rest."""
    soft = torch.softmax(torch.randn(4000, 5, 5, generator=torch.Generator().manual_seed(1)), -1)
    rng = torch.Generator().manual_seed(7)
    before = rng.get_state()
    assert epsilon_actions(soft, 0.0, rng) is soft and torch.equal(rng.get_state(), before)
    every = epsilon_actions(soft, 1.0, rng)
    assert torch.equal(every.sum(-1), torch.ones(4000, 5)) and set(every.unique().tolist()) == {0.0, 1.0}
    assert (torch.bincount(every.argmax(-1).flatten(), minlength=5) > 3000).all()
    mixed = epsilon_actions(soft, 0.3, torch.Generator().manual_seed(3))
    changed = (mixed != soft).any(-1)
    assert abs(changed.float().mean().item() - 0.3) < 0.015
    assert torch.equal(mixed[~changed], soft[~changed]) and set(mixed[changed].unique().tolist()) <= {0.0, 1.0}
    assert torch.equal(mixed, epsilon_actions(soft, 0.3, torch.Generator().manual_seed(3)))  # the generator decides
