"""Per-agent networks of an agent set, stacked: every weight has a leading owner dimension O.

All agents' networks run as one batched computation (``baddbmm`` over owners), there is no parameter sharing
across agents (agents are genes), and the attention networks have no weight whose shape depends on N or L, so an
agent taken from a 3-agent set acts unchanged in a 12-agent set.

Shapes: O owners (one per agent of the set), M samples, N agents in the game, L foods, H hidden, A = 5 actions.
Entity attention (EPC's policy; the f_i of eqs. 12-15): a query from the self embedding scores each entity; keys
and values are linear in the entity's features, which carry the entity's distance so that the query can prefer
near or far ones (score = q . [dx, dy, |d|]); a few heads. Linear keys let the score be computed on the
2-5-dim features instead of H-dim embeddings, which keeps the critic's all-owners-times-all-agents encoding cheap.

Where the time goes (one CPU thread): the critic encodes O x M x N (o_j, a_j) tokens; per token the 3H -> H
output layer of the encoder is ~70 % of the multiply-adds. The layouts below keep the rest cheap: the food and
agent queries are one matmul, the entity attention of shared entities puts owners x heads on the innermost axis
(softmax over a strided axis vectorises, a softmax over 3-23 innermost entries does not), eq. 15's bilinear score
is a dot product with W_l^T W_h h_ii (no H x H layer per token), the actor update encodes only each owner's
own token with gradients, the 5 candidate own tokens of a sample (Q at each one-hot own action) attend over one
copy of its entities, and an update computes each observation batch's entity features once (``Observed``).
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Callable, Sequence
from typing import NamedTuple, TypeVar

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from edpc_ray.envs.obs import FOOD_DIM, N_ACTIONS, OTHER_DIM, SELF_DIM, EntityObs, flat_obs_dim, flatten_obs

FOOD_FEATURES = FOOD_DIM + 1  # relative position and distance
FOOD_RELATION_FEATURES = FOOD_FEATURES + 2  # ... and the nearest other agent's distance to it, and the margin
NO_OTHER_DISTANCE = 3.0  # "nearest other agent" when there is none: farther than any two points of the world
OTHER_FEATURES = OTHER_DIM + 1  # relative position, velocity and distance
DEFAULT_HEADS = 4
# A layer with at most this many inputs takes its bias as one more input row: baddbmm first copies the broadcast
# bias into its (large) output, a whole extra pass, where a ones column on a narrow input costs little.
FOLD_BIAS_MAX_IN = 32


class StackedLinear(nn.Module):
    """O independent linear layers: weight [O, in, out], bias [O, out]; each slice initialised like nn.Linear.

    The initial weights (then the biases) are drawn from ``generator``, a CPU generator: every network of this
    module takes one and passes it down, drawing in construction order, so no weight depends on global RNG state.
    """

    def __init__(
        self, owners: int, in_features: int, out_features: int, *, generator: torch.Generator,
        input_grid: tuple[int, int] | None = None, output_grid: tuple[int, int] | None = None,
    ) -> None:  # fmt: skip
        super().__init__()
        bound = 1.0 / math.sqrt(in_features)
        weight = torch.empty(owners, in_features, out_features).uniform_(-bound, bound, generator=generator)
        self.weight = nn.Parameter(weight)
        self.bias = nn.Parameter(torch.empty(owners, out_features).uniform_(-bound, bound, generator=generator))
        # a grid (a, b): the weight's rows (input_grid) or columns and bias (output_grid) are indexed (i, j), i < a,
        # j < b, while the input arrives, or the output leaves, indexed (j, i). Attention's query and value
        # layers: their weights are per head, (head, feature), and attention runs feature-major (``attend``); the
        # layer reorders its small weight at use instead of a copy of the large activations
        for name, grid, size in (("input_grid", input_grid, in_features), ("output_grid", output_grid, out_features)):
            if grid is not None and grid[0] * grid[1] != size:
                raise ValueError(f"{name} {grid} does not cover the layer's {size} features")
        self.input_grid, self.output_grid = input_grid, output_grid

    def forward(self, x: Tensor, relu: bool = False) -> Tensor:
        """x [O, M, in] -> [O, M, out], or [O, ..., in] of any middle shape; ``relu``: relu(x W + b)."""
        shape = x.shape
        y = _relu_base(self._matmul(x if x.dim() == 3 else x.reshape(shape[0], -1, shape[-1])), relu)
        return y if x.dim() == 3 else y.reshape(*shape[:-1], -1)

    def shared(self, x: Tensor, relu: bool = False) -> Tensor:
        """x [..., in], the same input for every owner -> [O, ..., out]; ``relu``: relu(x W + b).

        The input is broadcast over owners (stride 0): the output comes out owner-major, with no transpose copy
        of the (large) output as a wide [in, O * out] matmul would need.
        """
        owners = self.weight.shape[0]
        y = _relu_base(self._matmul(x.reshape(1, -1, x.shape[-1]), owners), relu)
        return y.reshape(owners, *x.shape[:-1], -1)

    def _matmul(self, flat: Tensor, owners: int | None = None) -> Tensor:
        """[O, M, in] (or [1, M, in] broadcast to ``owners``) -> [O, M, out]; a narrow input takes the bias as
        the weight row of a ones column (no broadcast copy of the bias into the output first)."""
        if flat.shape[-1] <= FOLD_BIAS_MAX_IN:
            x = _with_ones(flat)  # before the broadcast: one ones column, not one per owner
            return torch.bmm(x if owners is None else x.expand(owners, -1, -1), self._weight_with_bias())
        x = flat if owners is None else flat.expand(owners, -1, -1)
        return torch.baddbmm(self.used_bias().unsqueeze(1), x, self.used_weight())

    def used_weight(self) -> Tensor:
        """[O, in, out] in the order the input arrives and the output leaves (``input_grid``, ``output_grid``)."""
        w = self.weight if self.input_grid is None else _swap_grid(self.weight, 1, self.input_grid)
        return w if self.output_grid is None else _swap_grid(w, 2, self.output_grid)

    def used_bias(self) -> Tensor:
        """[O, out] in the order the output leaves."""
        return self.bias if self.output_grid is None else _swap_grid(self.bias, 1, self.output_grid)

    def _weight_with_bias(self) -> Tensor:
        """[O, in + 1, out]: the bias as the weight row of a constant-1 input."""
        return torch.cat([self.used_weight(), self.used_bias().unsqueeze(1)], 1)


def _swap_grid(t: Tensor, dim: int, grid: tuple[int, int]) -> Tensor:
    """``t`` with dimension ``dim`` (of size a * b for ``grid`` (a, b)) indexed (i, j) reindexed (j, i)."""
    return t.unflatten(dim, grid).transpose(dim, dim + 1).flatten(dim, dim + 1)


def _relu_base(y: Tensor, relu: bool) -> Tensor:
    """relu in place on a layer's output before any reshape: in place on a view of it instead, autograd would copy
    the whole gradient twice in the backward pass (CopySlices: a clone, then a copy into the slice)."""
    return F.relu(y, inplace=True) if relu else y


def _with_ones(x: Tensor) -> Tensor:
    """[..., in] -> [..., in + 1] with a last column of ones (the input of ``_weight_with_bias``)."""
    return torch.cat([x, x.new_ones(*x.shape[:-1], 1)], -1)


def entity_features(obs: EntityObs, food_relations: bool = False) -> tuple[Tensor, Tensor]:
    """Foods [..., L, 3 or 5] and other agents [..., N-1, 5] with their distance appended.

    With ``food_relations`` each food also carries d_other, the distance from the nearest other agent to it,
    and the margin |d| - d_other (negative: the observer is the nearest agent to that food). A score linear in
    these features can then prefer "the food nobody else is closer to", which linear keys over position and
    distance alone cannot express. Both are functions of o_i and invariant to N (a min over the others).
    """
    dist = obs.foods.norm(dim=-1, keepdim=True)  # [..., L, 1]
    parts = [obs.foods, dist]
    if food_relations:
        rel = obs.others[..., :2]  # [..., N-1, 2]
        if rel.shape[-2] == 0:
            nearest = torch.full_like(dist, NO_OTHER_DISTANCE)
        else:  # other k to food l: food_l - other_k, both relative to the observer
            nearest = (obs.foods.unsqueeze(-3) - rel.unsqueeze(-2)).norm(dim=-1).amin(-2).unsqueeze(-1)
        parts += [nearest, dist - nearest]
    foods = torch.cat(parts, -1)
    others = torch.cat([obs.others, obs.others[..., :2].norm(dim=-1, keepdim=True)], -1)
    return foods, others


class Observed(NamedTuple):
    """An observation as the attention networks read it: its entities' features (``entity_features``) computed.

    Leading [M, N] (every agent's observation), or [O, M] (each owner's own, ``_per_owner``). An update reads
    each observation batch in several networks; ``observed`` once per batch spares each of them the features'
    distances (at N = 12 with food relations, the [M, N, N-1, L] other-to-food distances).
    """

    self_: Tensor  # [..., 4]
    foods: Tensor  # [..., L, 3 or 5]
    others: Tensor  # [..., N-1, 5]


def observed(obs: EntityObs | Observed, food_relations: bool) -> Observed:
    """``obs`` with its entity features; an ``Observed`` is returned as it is (its food width is checked)."""
    if isinstance(obs, Observed):
        if obs.foods.shape[-1] != _food_features(food_relations):
            raise ValueError(
                f"an Observed with {obs.foods.shape[-1]} food features, the network reads "
                f"{_food_features(food_relations)} (food_relations={food_relations})"
            )
        return obs
    return Observed(obs.self_, *entity_features(obs, food_relations))


# a tensor whose last dimension is this many bytes long is permuted as one element per row of that dimension
_RUN_DTYPES = {16: torch.complex128, 8: torch.int64}


def _permute_copy(x: Tensor, dims: tuple[int, ...]) -> Tensor:
    """``x.permute(dims).contiguous()`` for ``dims`` that keep the last dimension last; the rows of that dimension
    (the heads of ``attend``, 4 fp32 values: 16 bytes) are moved as single 16- or 8-byte elements, the bits
    unchanged. torch's copy of a permutation whose contiguous runs are 4 elements long loops per element:
    [12, 12288, 5, 4] fp32 took 3.0 ms against 1.2 as 16-byte elements (AMD EPYC, one thread)."""
    unit = _RUN_DTYPES.get(x.shape[-1] * x.element_size())
    if unit is None:
        return x.permute(dims).contiguous()
    n = x.shape[-1]
    if x.stride(-1) != 1 or x.storage_offset() % n or any(st % n for st in x.stride()[:-1]):
        # rows not aligned to whole elements (a gradient sliced from a wider one, the ones column of a folded
        # bias): a contiguous copy first, whose contiguous runs are longer, then the permutation
        x = x.contiguous()
    return x.view(unit).permute(dims).contiguous().view(x.dtype)


class _PermuteRuns(torch.autograd.Function):
    """``_permute_copy`` with its gradient (the inverse permutation of the output's gradient, the same way)."""

    @staticmethod
    def forward(ctx: torch.autograd.function.FunctionCtx, x: Tensor, dims: tuple[int, ...]) -> Tensor:
        ctx.inverse = tuple(sorted(range(len(dims)), key=dims.__getitem__))  # type: ignore[attr-defined]
        return _permute_copy(x, dims)

    @staticmethod
    def backward(ctx: torch.autograd.function.FunctionCtx, grad: Tensor) -> tuple[Tensor, None]:
        return _permute_copy(grad, ctx.inverse), None  # type: ignore[attr-defined]


def permute_runs(x: Tensor, dims: tuple[int, ...]) -> Tensor:
    """``x.permute(dims)`` copied to a contiguous tensor, for ``dims`` that keep the last dimension last: bitwise
    the same values and gradients, moving each row of the last dimension as one element where it is 8 or 16
    bytes long (``_permute_copy``)."""
    if dims[-1] != x.dim() - 1:
        raise ValueError(f"permute_runs keeps the last dimension last, got dims {dims} for {x.dim()} dimensions")
    return _PermuteRuns.apply(x, dims)


_F = TypeVar("_F", bound=Callable[..., Tensor])


def fp32_under_autocast(fn: _F) -> _F:
    """``fn`` run in fp32, with every floating tensor argument cast to fp32 and the autocast off, when called under
    an autocast with a lower-precision first floating tensor argument; called as it is otherwise (bitwise fp32)."""

    @functools.wraps(fn)
    def wrapped(*args: object) -> Tensor:
        first = next(a for a in args if isinstance(a, Tensor) and a.is_floating_point())
        if first.dtype == torch.float32 or not torch.is_autocast_enabled(first.device.type):
            return fn(*args)
        with torch.autocast(first.device.type, enabled=False):
            return fn(*(a.float() if isinstance(a, Tensor) and a.is_floating_point() else a for a in args))

    return wrapped  # type: ignore[return-value]


@fp32_under_autocast
def attend(q: Tensor, entities: Tensor, heads: int) -> Tensor:
    """Softmax attention pooling of entity features, the core of ``EntityAttention``.

    Args:
        q: [O, S, F * heads] queries, feature-major ([..., f * heads + h] is q_h[f]; S any number of flattened
            samples).
        entities: [S, E, F] seen by every owner, or [O, S, E, F] each owner its own; or [O, S / K, E, F] for
            K consecutive queries per entity set (the critic's K candidate own actions of one sample see the
            same entities: they are scored as K x heads queries, with no copy of the entities per candidate).
    Returns:
        [O, S, F * heads], feature-major: [..., f * heads + h] = sum_e softmax_e(q_h . x_e / sqrt F) x_e[f]
        (zeros when E = 0). Feature-major because the layouts the scores and the pooling need (owners x heads
        innermost) keep the heads innermost too: a head-major q or result is a copy that reads every element from
        its own cache line, ~4x slower than one of runs of heads (8 against 2 ms for the critic's [12, 12288, 20]
        at N = 12, AMD EPYC, one thread), and in the backward pass again. The owner <-> sample transposes move
        each run of heads as one element (``permute_runs``): at N = 12, hidden 64, batch 1024 that made the update
        1.05x faster in fp32 and 1.12x in bf16 (AMD EPYC with avx512_bf16, one thread, interleaved).

    Runs in fp32 even under a bf16 autocast: its matmuls are batches of [E x F] @ [F x O*heads] with F = 3-5,
    too small for bf16 units, and a bf16 softmax over them costs conversions (measured slower, N = 12).
    """
    owners, samples = q.shape[:2]
    n_entities, features = entities.shape[-2:]
    if n_entities == 0:
        return q.new_zeros(q.shape)
    x = entities.reshape(-1, n_entities, features)
    scaled = x * (1.0 / math.sqrt(features))
    q4 = q.reshape(owners, samples, features, heads)
    if entities.dim() == 3:  # shared: [S, E, F] x [S, F, O*heads], owners x heads innermost
        keys = permute_runs(q4, (1, 2, 0, 3)).view(samples, features, owners * heads)
        weights = torch.softmax(torch.bmm(scaled, keys), 1)  # [S, E, O*heads]
        pooled = torch.bmm(x.transpose(1, 2), weights)  # [S, F, O*heads]
        return permute_runs(pooled.view(samples, features, owners, heads), (2, 0, 1, 3)).view(q.shape)
    sets = entities.shape[1]  # entity sets per owner: S, or S / K with K queries each
    if samples % sets:
        raise ValueError(f"attend: {samples} queries per owner do not split evenly over {sets} entity sets")
    k = samples // sets  # queries per entity set
    per_set = q4.reshape(owners * sets, k, features, heads)  # [O*S, K, F, heads]
    keys = (permute_runs(per_set, (0, 2, 1, 3)) if k > 1 else per_set).reshape(owners * sets, features, k * heads)
    weights = torch.softmax(torch.bmm(scaled, keys), 1)  # [O*S, E, K*heads]
    pooled = torch.bmm(x.transpose(1, 2), weights).view(-1, features, k, heads)  # [O*S, F, K, heads]
    return (permute_runs(pooled, (0, 2, 1, 3)) if k > 1 else pooled).view(q.shape)


class EntityAttention(nn.Module):
    """Multi-head attention of a query embedding over a set of entities with linear keys and values.

    score_e = q_h . x_e / sqrt(F) for entity features x_e (keys linear in x_e: their bias cancels in the
    softmax), context = relu(W_v [sum_e alpha_he x_e]_h): attention computed in the F-dim feature space.
    """

    def __init__(
        self, owners: int, hidden: int, features: int, heads: int, embed: int = 0, *, generator: torch.Generator
    ) -> None:
        super().__init__()
        self.heads = heads
        # embed > 0: keys and values are relu(W_e x + b_e) of width embed (EPC's entity embedding) instead of x
        self.embed = StackedLinear(owners, features, embed, generator=generator) if embed else None
        self.features = embed or features  # the width attention runs in
        # weights per head, (head, feature); the queries leave, and the pooled features arrive, feature-major
        grid = (heads, self.features)
        self.query = StackedLinear(owners, hidden, heads * self.features, generator=generator, output_grid=grid)
        self.value = StackedLinear(owners, heads * self.features, hidden, generator=generator, input_grid=grid)

    def keys(self, entities: Tensor) -> Tensor:
        """[S, E, F] (shared) or [O, S, E, F] -> what attention scores and pools: the features themselves, or
        each owner's embedding of them [O, S, E, embed]."""
        if self.embed is None:
            return entities
        if entities.dim() == 3:
            return self.embed.shared(entities, relu=True)
        return self.embed(entities, relu=True)

    def forward(self, embedding: Tensor, entities: Tensor) -> Tensor:
        """embedding [O, *S, H]; entities [O, *S, E, F] (each owner its own) or [*S, E, F] (seen by every
        owner) -> context [O, *S, H] (zeros when E = 0)."""
        if entities.shape[-2] == 0:
            return embedding.new_zeros(embedding.shape)
        flat = embedding.reshape(embedding.shape[0], -1, embedding.shape[-1])
        pooled = attend(self.query(flat), self.keys(_flat_entities(entities, embedding.dim())), self.heads)
        return F.relu(self.value(pooled)).reshape(embedding.shape)

    @property
    def width(self) -> int:
        return self.heads * self.features


def _flat_entities(entities: Tensor, embedding_dim: int) -> Tensor:
    """[*S, E, F] -> [S, E, F] (shared) or [O, *S, E, F] -> [O, S, E, F]."""
    if entities.dim() == embedding_dim:  # shared: one fewer leading dim than [O, *S, E, F]
        return entities.reshape(-1, *entities.shape[-2:])
    return entities.reshape(entities.shape[0], -1, *entities.shape[-2:])


class ObsEncoder(nn.Module):
    """Encodes an observation (plus, for critics, an action) to [self, food context, other context] -> H."""

    def __init__(
        self, owners: int, hidden: int, heads: int, extra: int = 0, food_features: int = FOOD_FEATURES,
        entity_embed: int = 0, *, generator: torch.Generator,
    ) -> None:  # fmt: skip
        super().__init__()
        self.self_embed = StackedLinear(owners, SELF_DIM + extra, hidden, generator=generator)
        self.food_attention = EntityAttention(owners, hidden, food_features, heads, entity_embed, generator=generator)
        self.other_attention = EntityAttention(owners, hidden, OTHER_FEATURES, heads, entity_embed,
                                               generator=generator)  # fmt: skip
        self.out = StackedLinear(owners, 3 * hidden, hidden, generator=generator)

    def forward(self, self_in: Tensor, foods: Tensor, others: Tensor) -> Tensor:
        """Each owner its own input: self_in [O, *S, 4 + extra], foods [O, *S, L, 3], others [O, *S, N-1, 5]."""
        return self.encode(self.self_embed(self_in, relu=True), foods, others)

    def encode(self, self_embedding: Tensor, foods: Tensor, others: Tensor) -> Tensor:
        """From the self embedding relu(self_embed(.)) [O, *S, H]; entities [O, *S, E, F] or shared [*S, E, F]
        -> [O, *S, H]."""
        owners, hidden = self_embedding.shape[0], self_embedding.shape[-1]
        s = self_embedding.reshape(owners, -1, hidden)  # [O, S, H]
        fa, oa = self.food_attention, self.other_attention
        # both attentions' queries in one matmul: [O, S, heads * (3 + 5)]
        q = torch.baddbmm(
            torch.cat([fa.query.used_bias(), oa.query.used_bias()], -1).unsqueeze(1),
            s, torch.cat([fa.query.used_weight(), oa.query.used_weight()], -1),
        )  # fmt: skip
        # the 3H -> H output layer on [s, food context, other context] as three H -> H products accumulated in
        # place: no [O, S, 3H] concatenation is written, and its gradient needs no split
        w = self.out.weight
        out = torch.baddbmm(self.out.bias.unsqueeze(1), s, w[:, :hidden])
        for k, (attention, q_part, entities) in enumerate(
            ((fa, q[..., : fa.width], foods), (oa, q[..., fa.width :], others)), 1
        ):
            if entities.shape[-2] == 0:  # a game of one agent has no others: a zero context adds nothing
                continue
            pooled = attend(q_part, attention.keys(_flat_entities(entities, self_embedding.dim())), attention.heads)
            context = attention.value(pooled, relu=True)  # autocast does not cover in-place ops:
            out.baddbmm_(context.to(out.dtype), w[:, k * hidden : (k + 1) * hidden].to(out.dtype))  # cast here
        return F.relu(out, inplace=True).reshape(self_embedding.shape)


def _food_features(food_relations: bool) -> int:
    return FOOD_RELATION_FEATURES if food_relations else FOOD_FEATURES


def _per_owner(obs: EntityObs | Observed, owner_agents: Tensor) -> EntityObs | Observed:
    """[M, N, ...] observations -> [O, M, ...] of each owner's own agent (of the same type)."""
    return type(obs)(*(x.index_select(1, owner_agents).transpose(0, 1) for x in obs))


class AttentionPolicy(nn.Module):
    """pi_i(o_i): entity attention over the foods and other agents in o_i, then a head to 5 logits."""

    def __init__(
        self, owners: int, hidden: int = 64, heads: int = DEFAULT_HEADS, food_relations: bool = False,
        entity_embed: int = 0, *, generator: torch.Generator,
    ) -> None:  # fmt: skip
        super().__init__()
        self.food_relations = food_relations
        self.encoder = ObsEncoder(owners, hidden, heads, food_features=_food_features(food_relations),
                                  entity_embed=entity_embed, generator=generator)  # fmt: skip
        self.head = StackedLinear(owners, hidden, N_ACTIONS, generator=generator)

    def forward(self, obs: EntityObs | Observed, owner_agents: Tensor) -> Tensor:
        """obs with leading [M, N] -> logits [O, M, 5] of owner o acting as agent owner_agents[o]."""
        if isinstance(obs, Observed):
            own = _per_owner(observed(obs, self.food_relations), owner_agents)  # (its food width checked)
        else:  # each owner's own observation first: the features of agents no owner plays are never computed
            own = observed(_per_owner(obs, owner_agents), self.food_relations)
        return self.head(self.encoder(own.self_, own.foods, own.others))


class Critic(nn.Module):
    """What both critics share: Q_i at every one-hot own action, through ``forward``'s own_actions."""

    def own_action_values(self, obs: EntityObs | Observed, actions: Tensor, owner_agents: Tensor) -> Tensor:
        """Q_i with owner o's own action replaced by each of the 5 one-hot actions: [O, M, 5] (the input of
        ``actor_gradient="expected"``): ``forward`` with own_actions [O, M, 5, 5], the 5 candidates per sample."""
        return self(obs, actions, owner_agents, own_actions=_one_hot_candidates(actions, len(owner_agents)))

    def values_and_own_action_values(
        self, obs: EntityObs | Observed, actions: Tensor, owner_agents: Tensor
    ) -> tuple[Tensor, Tensor]:
        """(Q_i(s, a) [O, M], as ``forward``, and ``own_action_values`` [O, M, 5] without a gradient), the same
        values from the same weights (the critic step's Q and the greedy actor's input). Here computed apart;
        ``AttentionCritic`` encodes every agent's token once for both."""
        q = self(obs, actions, owner_agents)
        with torch.no_grad():
            return q, self.own_action_values(obs, actions, owner_agents)


def _one_hot_candidates(actions: Tensor, owners: int) -> Tensor:
    """The 5 one-hot own actions as K = 5 candidates per sample: [O, M, 5, 5] (a view)."""
    eye = torch.eye(N_ACTIONS, device=actions.device, dtype=actions.dtype)
    return eye.expand(owners, actions.shape[0], -1, -1)


def _own_tokens(h: Tensor, owner_agents: Tensor) -> Tensor:
    """h [O, M, N, H] -> [O, M, H], owner o's own agent's token h[o, :, owner_agents[o]], selected as rows of the
    flat h: index_select's backward adds whole rows into the gradient, where gather's scatter_add goes element by
    element (~3x the cost at N = 12, batch 1024, hidden 64: 6-12 against 20-22 ms, AMD EPYC, one thread)."""
    owners, m, n, hidden = h.shape
    device = h.device
    rows = torch.arange(owners, device=device).unsqueeze(1) * (m * n) + owner_agents.unsqueeze(1)
    rows = (rows + torch.arange(m, device=device) * n).view(-1)  # [O * M]: row (o, m, owner_agents[o])
    return h.reshape(-1, hidden).index_select(0, rows).view(owners, m, hidden)


def _per_candidate(x: Tensor, k: int) -> Tensor:
    """[O, M, ...] -> [O, M, k, ...], the same for each of k candidate own actions (a view)."""
    return x.unsqueeze(2).expand(x.shape[0], x.shape[1], k, *x.shape[2:])


class AttentionCritic(Critic):
    """Q_i or Nat_i over all agents' (o_j, a_j), eqs. 12-15.

    h_ij = f_i([o_j, a_j]); beta_ij = h_ii^T W_h^T W_l h_ij; alpha = softmax over j != i;
    v_i = sum_j alpha_ij h_ij; output F2([F1(h_ii), v_i]) with F1 one layer, F2 two layers.
    """

    def __init__(
        self, owners: int, hidden: int = 64, heads: int = DEFAULT_HEADS, food_relations: bool = False,
        entity_embed: int = 0, *, generator: torch.Generator,
    ) -> None:  # fmt: skip
        super().__init__()
        self.food_relations = food_relations
        self.encoder = ObsEncoder(owners, hidden, heads, extra=N_ACTIONS, food_features=_food_features(food_relations),
                                  entity_embed=entity_embed, generator=generator)  # fmt: skip

        def layer(in_features: int, out_features: int) -> StackedLinear:
            return StackedLinear(owners, in_features, out_features, generator=generator)

        self.w_h, self.w_l, self.f1 = layer(hidden, hidden), layer(hidden, hidden), layer(hidden, hidden)
        self.f2a, self.f2b = layer(2 * hidden, hidden), layer(hidden, 1)

    def forward(
        self, obs: EntityObs | Observed, actions: Tensor, owner_agents: Tensor, own_actions: Tensor | None = None
    ) -> Tensor:
        """obs [M, N, ...], actions [M, N, 5] -> [O, M].

        own_actions [O, M, 5], if given, replaces owner o's own action (agent owner_agents[o]) in its input:
        the MADDPG actor update, where only agent i's action comes from its current policy. Then only the own
        token h_ii depends on own_actions (eq. 13 sums over j != i), so it is encoded separately, and the
        others' tokens are encoded without an autograd graph unless a critic parameter requires a gradient.
        own_actions [O, M, K, 5] are K candidates per sample -> [O, M, K]: the others' tokens are encoded once.
        """
        obs = observed(obs, self.food_relations)
        track = own_actions is None or any(p.requires_grad for p in self.parameters())
        with torch.set_grad_enabled(torch.is_grad_enabled() and track):
            h = self._tokens(obs, actions)  # [O, M, N, H]
        if own_actions is None:
            return self.head(h, _own_tokens(h, owner_agents), owner_agents)
        return self.head(h, self._own_action_tokens(obs, own_actions, owner_agents), owner_agents)

    def values_and_own_action_values(
        self, obs: EntityObs | Observed, actions: Tensor, owner_agents: Tensor
    ) -> tuple[Tensor, Tensor]:
        """``Critic.values_and_own_action_values`` from one encoding of every agent's token h_ij: Q_i(s, a) and
        Q_i at each one-hot own action differ only in the own token (eq. 13 sums over j != i), so the second
        re-encodes just the 5 candidate own tokens per sample. Bitwise what ``forward`` and ``own_action_values``
        return, with one full encoding of the O x M x N tokens fewer."""
        obs = observed(obs, self.food_relations)
        h = self._tokens(obs, actions)
        q = self.head(h, _own_tokens(h, owner_agents), owner_agents)
        with torch.no_grad():
            candidates = _one_hot_candidates(actions, len(owner_agents))
            q_all = self.head(h.detach(), self._own_action_tokens(obs, candidates, owner_agents), owner_agents)
        return q, q_all

    def _tokens(self, obs: Observed, actions: Tensor) -> Tensor:
        """h_ij = f_i([o_j, a_j]) of every agent j as each owner i encodes it: [O, M, N, H]."""
        enc = self.encoder
        self_in = torch.cat([obs.self_, actions], -1)  # [M, N, 9]
        return enc.encode(enc.self_embed.shared(self_in, relu=True), obs.foods, obs.others)

    def _own_action_tokens(self, obs: Observed, own_actions: Tensor, owner_agents: Tensor) -> Tensor:
        """Owner o's own token with its action replaced: own_actions [O, M, 5] -> [O, M, H], or K candidates
        per sample [O, M, K, 5] -> [O, M, K, H]."""
        enc, own = self.encoder, _per_owner(obs, owner_agents)
        if own_actions.dim() == 4:  # K candidates: K own tokens per sample, [O, M, K, H]
            owners, m, k = own_actions.shape[:3]
            self_in = torch.cat([_per_candidate(own.self_, k), own_actions], -1).view(owners, m * k, -1)
            # the K tokens of a sample see the same entities: attention scores them as K x heads queries
            return enc(self_in, own.foods, own.others).view(owners, m, k, -1)
        return enc(torch.cat([own.self_, own_actions], -1), own.foods, own.others)

    def head(self, h: Tensor, h_own: Tensor, owner_agents: Tensor) -> Tensor:
        """Eqs. 12-15 from the encodings h [O, M, N, H] of every agent and h_own [O, M, H] of i -> [O, M]; or
        h_own [O, M, K, H] (K candidate own tokens per sample, scored against the same others) -> [O, M, K]."""
        owners, _, n, hidden = h.shape
        if n == 1:
            return self._output(h_own, torch.zeros_like(h_own))
        # eq. 15: beta_ij = (W_l h_ij + b_l) . u_i with u_i = W_h h_ii + b_h, i.e. h_ij . (W_l^T u_i) plus
        # b_l . u_i, which is the same for every j and cancels in the softmax of eq. 14
        u = self.w_h(h_own)  # [O, M, H] or [O, M, K, H]
        g = torch.bmm(u.reshape(owners, -1, hidden), self.w_l.weight.transpose(1, 2)).view(u.shape)
        v = agent_attention(h, g, F.one_hot(owner_agents, n).bool())
        return self._output(h_own, v.to(h_own.dtype))

    def _output(self, h_own: Tensor, v: Tensor) -> Tensor:
        """Eq. 12: F2([F1(h_ii), v_i]) -> the last dimension squeezed away."""
        out = F.relu(self.f2a(torch.cat([F.relu(self.f1(h_own)), v], -1)))
        return value_output(self.f2b, out)


@fp32_under_autocast
def agent_attention(h: Tensor, g: Tensor, is_own: Tensor) -> Tensor:
    """Eqs. 13-14: v_i = sum_{j != i} softmax_j(h_ij . g_i) h_ij, with g_i = W_l^T (W_h h_ii + b_h).

    Args:
        h: [O, M, N, H], every agent's encoding as each owner sees it.
        g: [O, M, H], or [O, M, K, H] for K candidate own tokens per sample (scored against the same h).
        is_own: [O, N], True at owner o's own agent (left out of the softmax).
    Returns:
        v [O, M, H] or [O, M, K, H] (fp32 under a bf16 autocast).

    Runs in fp32 even under a bf16 autocast: the softmax's backward takes differences of the products
    dv_i . h_ij, which are alike across j (one encoder encodes every agent), and bf16's 8 significant bits
    cancel them away: W_h's gradient came out 6x too large, at a cosine of 0.28 to fp32's (N = 3, 620 updates).
    """
    owners, m, n, hidden = h.shape
    if g.dim() == 4:  # K own tokens per sample: scores [O*M, N, K] in one bmm
        k = g.shape[2]
        flat = h.reshape(owners * m, n, hidden)
        scores = torch.bmm(flat, g.reshape(owners * m, k, hidden).transpose(1, 2)).view(owners, m, n, k)
        alpha = torch.softmax(scores.masked_fill(is_own.view(owners, 1, n, 1), float("-inf")), 2)  # over j != i
        return torch.bmm(alpha.view(owners * m, n, k).transpose(1, 2), flat).view(owners, m, k, hidden)
    # broadcast products, not batched 1 x H matvecs: as bmm, their backward is a batch of outer products,
    # 2-3x slower at N = 6-24 (2026-12-22, AMD EPYC, one thread; forward and backward)
    scores = (h * g.unsqueeze(2)).sum(-1)  # [O, M, N]
    alpha = torch.softmax(scores.masked_fill(is_own.view(owners, 1, n), float("-inf")), -1)  # eq. 14, over j != i
    return (alpha.unsqueeze(-1) * h).sum(2)  # eq. 13


class MLPPolicy(nn.Module):
    """MADDPG's policy over the flat observation; its input size fixes N and L."""

    def __init__(self, owners: int, obs_dim: int, hidden: int = 64, *, generator: torch.Generator) -> None:
        super().__init__()
        self.l1 = StackedLinear(owners, obs_dim, hidden, generator=generator)
        self.l2 = StackedLinear(owners, hidden, hidden, generator=generator)
        self.l3 = StackedLinear(owners, hidden, N_ACTIONS, generator=generator)

    def forward(self, obs: EntityObs, owner_agents: Tensor) -> Tensor:
        """obs with leading [M, N] -> logits [O, M, 5]."""
        x = flatten_obs(_per_owner(obs, owner_agents))
        return self.l3(F.relu(self.l2(F.relu(self.l1(x)))))


class MLPCritic(Critic):
    """MADDPG's centralised critic over the concatenation of all observations and actions (fixed N)."""

    def __init__(
        self, owners: int, n_agents: int, obs_dim: int, hidden: int = 64, *, generator: torch.Generator
    ) -> None:
        super().__init__()
        self.obs_dim = obs_dim
        self.l1 = StackedLinear(owners, n_agents * (obs_dim + N_ACTIONS), hidden, generator=generator)
        self.l2 = StackedLinear(owners, hidden, hidden, generator=generator)
        self.l3 = StackedLinear(owners, hidden, 1, generator=generator)

    def forward(
        self, obs: EntityObs, actions: Tensor, owner_agents: Tensor, own_actions: Tensor | None = None
    ) -> Tensor:
        """obs [M, N, ...], actions [M, N, 5] -> [O, M]; own_actions [O, M, 5] or [O, M, K, 5] as in
        ``AttentionCritic``."""
        m, n = actions.shape[:2]
        x = torch.cat([flatten_obs(obs).reshape(m, -1), actions.reshape(m, -1)], -1)
        pre = self.l1.shared(x)  # [O, M, H]
        if own_actions is not None:  # swap owner o's action block: first layer is linear in it
            w = self.l1.weight[:, n * self.obs_dim :].unflatten(1, (n, N_ACTIONS))  # [O, N, 5, H]
            w_own = w[torch.arange(len(owner_agents), device=w.device), owner_agents]  # [O, 5, H]
            taken = actions.index_select(1, owner_agents).transpose(0, 1)
            if own_actions.dim() == 4:  # K candidates per sample -> pre [O, M, K, H]
                pre = pre.unsqueeze(2) + torch.matmul(own_actions - taken.unsqueeze(2), w_own.unsqueeze(1))
            else:
                pre = pre + torch.bmm(own_actions - taken, w_own)
        return value_output(self.l3, F.relu(self.l2(F.relu(pre))))


@fp32_under_autocast
def value_output(layer: StackedLinear, x: Tensor) -> Tensor:
    """A critic's (or nature actor's) last layer H -> 1, the last dimension squeezed away; in fp32 under a bf16
    autocast. Its output is what the best-response target and the greedy actor compare across the 5 own actions
    and what the critic regresses on, while bf16 keeps 8 significant bits (steps of 0.125 at Q = 20), coarse for
    values that one step of the game changes by little. The layer is ~1 / (3 H) of the critic's multiply-adds."""
    return layer(x).squeeze(-1)


def build_networks(
    attention: bool, owners: int, n_agents: int, n_foods: int, hidden: int, heads: int = DEFAULT_HEADS,
    food_relations: bool = False, entity_embed: int = 0, critic_entity_embed: int | None = None, *,
    generator: torch.Generator,
) -> tuple[nn.Module, nn.Module, nn.Module]:  # fmt: skip
    """(policy, critic, nature) for one agent set, initialised from ``generator`` in that order; nature has the
    critic's architecture (eq. 12). ``critic_entity_embed`` is the critic's and nature's embedding width
    (default: ``entity_embed``, the policy's)."""
    if attention:
        critic_embed = entity_embed if critic_entity_embed is None else critic_entity_embed
        return (
            AttentionPolicy(owners, hidden, heads, food_relations, entity_embed, generator=generator),
            AttentionCritic(owners, hidden, heads, food_relations, critic_embed, generator=generator),
            AttentionCritic(owners, hidden, heads, food_relations, critic_embed, generator=generator),
        )
    obs_dim = flat_obs_dim(n_agents, n_foods)
    return (
        MLPPolicy(owners, obs_dim, hidden, generator=generator),
        MLPCritic(owners, n_agents, obs_dim, hidden, generator=generator),
        MLPCritic(owners, n_agents, obs_dim, hidden, generator=generator),
    )


def owner_slice(module: nn.Module, owners: Sequence[int]) -> nn.Module:
    """A copy of ``module`` holding only the networks of ``owners`` (those slices of every stacked parameter).

    ``owner_slice(policy, [k])`` is agent k's policy on its own, as a 1-owner network of the same class.
    """
    index = torch.as_tensor(list(owners), dtype=torch.long)
    sliced = copy.deepcopy(module)
    with torch.no_grad():
        for p in sliced.parameters():
            p.data = p.data.index_select(0, index.to(p.device)).clone()
    return sliced


def gumbel_softmax(logits: Tensor, generator: torch.Generator | None, temperature: float = 1.0) -> Tensor:
    """Soft Gumbel-softmax sample (MADDPG's action for discrete MPE), drawn from an explicit generator; in fp32
    whatever the logits' dtype. Noise drawn in bf16 would be a coarse Gumbel: bf16's uniform draws are multiples of
    2^-8 near 1, so the noise never exceeds -log(-log(1 - 2^-8)) = 5.5 and takes a few values near it."""
    gumbel = gumbel_noise(logits.shape, generator, logits.device)
    return torch.softmax((logits.float() + gumbel) / temperature, -1)


def epsilon_actions(actions: Tensor, epsilon: float, generator: torch.Generator | None) -> Tensor:
    """``actions`` [..., 5] with each row replaced, with probability ``epsilon`` independently, by a uniformly drawn
    one-hot action (epsilon-greedy exploration on top of the policy's sample); ``epsilon`` 0 draws nothing."""
    if epsilon <= 0:
        return actions
    lead = actions.shape[:-1]
    explore = torch.rand(lead, generator=generator, device=actions.device) < epsilon
    pick = torch.randint(N_ACTIONS, lead, generator=generator, device=actions.device)
    one_hot = nn.functional.one_hot(pick, N_ACTIONS).to(actions.dtype)
    return torch.where(explore.unsqueeze(-1), one_hot, actions)


def gumbel_noise(
    shape: Sequence[int], generator: torch.Generator | None, device: torch.device, dtype: torch.dtype = torch.float32
) -> Tensor:
    """Standard Gumbel noise -log(-log U), U ~ U(0, 1), clamped away from the logs' poles."""
    u = torch.rand(tuple(shape), generator=generator, device=device, dtype=dtype)
    return -torch.log((-torch.log(u.clamp(1e-10, 1.0))).clamp_min(1e-10))
