"""Where bf16 autocast moves the learner's decisions: Q at the 5 own actions, fp32 against bf16.

Trains one N = 3, sigma = 3 individual on today's defaults in fp32 (``--updates``), then, on replay batches,
compares the online critic's and the target critic's Q at each one-hot own action (what the greedy actor and the
greedy bootstrap take the argmax / max of) computed in fp32 and under a bf16 autocast, with parts of the networks
forced back to fp32. Prints, per variant: mean |dQ|, the share of samples whose argmax action differs, the mean
bias of max_a Q (bf16 - fp32), and the policy's argmax disagreement.

    PYTHONPATH=. python results/learn/scripts/2026-12-25_bf16_precision.py --updates 6000

``--agents 12 --both`` (added later that day): the same at N = 12, the Q table and then the gradient comparison of
``--parts`` on one trained individual.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from collections.abc import Callable, Iterator

import torch

from edpc_ray.config import IndividualConfig, LearnerConfig
from edpc_ray.envs.food_collection import GameConfig
from edpc_ray.individual import Individual
from edpc_ray.nets import AttentionCritic, EntityAttention, ObsEncoder, StackedLinear


def _float(x: object) -> object:
    return x.float() if isinstance(x, torch.Tensor) and x.is_floating_point() else x


def _fp32(fn: Callable) -> Callable:
    def wrapped(*args: object, **kwargs: object) -> object:
        with torch.autocast("cpu", enabled=False):
            return fn(*map(_float, args), **{k: _float(v) for k, v in kwargs.items()})

    return wrapped


@contextlib.contextmanager
def patched(modules: list[torch.nn.Module], part: str) -> Iterator[None]:
    """Run ``part`` of every attention network in ``modules`` in fp32 under the autocast."""
    saved: list[tuple[object, str]] = []

    def patch(obj: object, name: str) -> None:
        saved.append((obj, name))
        setattr(obj, name, _fp32(getattr(obj, name)))

    parts = part.split("+")
    for net in modules:
        for m in net.modules():
            if "inputs" in parts and isinstance(m, ObsEncoder):
                patch(m.self_embed, "forward")
                patch(m.self_embed, "shared")
            if "inputs" in parts and isinstance(m, EntityAttention) and m.embed is not None:
                patch(m.embed, "forward")
                patch(m.embed, "shared")
            if "encoder" in parts and isinstance(m, ObsEncoder):
                patch(m, "encode")
            if "head" in parts and isinstance(m, AttentionCritic):
                patch(m, "head")
            if "value" in parts and isinstance(m, EntityAttention):
                patch(m.value, "forward")
            if "policy_head" in parts and isinstance(m, StackedLinear) and m.weight.shape[-1] == 5:
                patch(m, "forward")
    try:
        yield
    finally:
        for obj, name in reversed(saved):
            delattr(obj, name)  # the instance attribute shadowed the class method


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--updates", type=int, default=6000)
    parser.add_argument("--batches", type=int, default=8)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--gradients", action="store_true", help="the gradient comparison only")
    parser.add_argument("--parts", nargs="+", default=["none"], help="with --gradients: fp32 parts to compare")
    parser.add_argument("--agents", type=int, default=3)
    parser.add_argument("--both", action="store_true", help="the Q table, then the gradient comparison")
    args = parser.parse_args()
    torch.set_num_threads(1)
    learner = LearnerConfig(replay_capacity=2_500_000, dtype="float32")
    game = GameConfig(n_agents=args.agents, noise_rate=3.0)
    ind = Individual(game, learner, IndividualConfig(n_envs=32), seed=args.seed)
    start = time.perf_counter()
    while ind.updates < args.updates:
        ind.train(640)
    print(f"trained {ind.updates} updates in fp32, {time.perf_counter() - start:.0f} s", flush=True)
    if args.gradients:
        for part in args.parts:
            print(f"fp32 part under the autocast: {part}")
            gradient_report(ind, part=part)
        return
    lrn = ind.learner
    batches = [lrn.observed(ind.replay.sample(1024)) for _ in range(args.batches)]

    def values(critic: torch.nn.Module, obs: object, actions: torch.Tensor, bf16: bool) -> torch.Tensor:
        ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
        with torch.no_grad(), ctx:
            return critic.own_action_values(obs, actions, lrn.owner_agents).float()

    def logits(bf16: bool, obs: object) -> torch.Tensor:
        ctx = torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
        with torch.no_grad(), ctx:
            return lrn.policy(obs, lrn.owner_agents).float()

    def target_actions(b: object) -> torch.Tensor:  # fp32 next actions, one fixed draw per batch
        with torch.no_grad():
            logit = lrn.policy_target(b.next_obs, lrn.owner_agents)
            return torch.softmax(logit, -1).transpose(0, 1)

    next_actions = [target_actions(b) for b in batches]
    ref = [values(lrn.critic, b.obs, b.actions, False) for b in batches]
    ref_t = [values(lrn.critic_target, b.next_obs, a, False) for b, a in zip(batches, next_actions, strict=True)]
    ref_p = [logits(False, b.obs) for b in batches]
    gaps = torch.cat([q.topk(2, -1).values.diff(dim=-1).abs().flatten() for q in ref])
    spread = torch.cat([q.flatten() for q in ref])
    print(
        f"fp32 Q: mean {spread.mean():.2f}, std {spread.std():.2f}; gap best - second: median "
        f"{gaps.median():.3f}, 10th percentile {gaps.quantile(0.1):.4f}"
    )
    print(
        f"{'variant (fp32 part)':<22} {'|dQ| mean':>10} {'argmax differs':>15} {'max bias':>9} "
        f"{'target |dQ|':>12} {'target max bias':>16} {'policy argmax differs':>22}"
    )
    for part in (
        "none (all bf16)",
        "inputs",
        "value",
        "head",
        "encoder",
        "policy_head",
        "inputs+encoder",
        "inputs+head",
        "inputs+encoder+head",
    ):
        with patched([lrn.critic, lrn.critic_target, lrn.policy], part):
            got = [values(lrn.critic, b.obs, b.actions, True) for b in batches]
            got_t = [values(lrn.critic_target, b.next_obs, a, True) for b, a in zip(batches, next_actions, strict=True)]
            got_p = [logits(True, b.obs) for b in batches]
        dq = torch.cat([(x - y).abs().flatten() for x, y in zip(got, ref, strict=True)]).mean()
        flip = (
            torch.cat([(x.argmax(-1) != y.argmax(-1)).flatten() for x, y in zip(got, ref, strict=True)]).float().mean()
        )
        bias = torch.cat([(x.amax(-1) - y.amax(-1)).flatten() for x, y in zip(got, ref, strict=True)]).mean()
        dq_t = torch.cat([(x - y).abs().flatten() for x, y in zip(got_t, ref_t, strict=True)]).mean()
        bias_t = torch.cat([(x.amax(-1) - y.amax(-1)).flatten() for x, y in zip(got_t, ref_t, strict=True)]).mean()
        flip_p = (
            torch.cat([(x.argmax(-1) != y.argmax(-1)).flatten() for x, y in zip(got_p, ref_p, strict=True)])
            .float()
            .mean()
        )
        print(
            f"{part:<22} {dq:>10.4f} {flip:>15.2%} {bias:>+9.4f} {dq_t:>12.4f} {bias_t:>+16.4f} {flip_p:>22.2%}",
            flush=True,
        )
    if args.both:
        for part in args.parts:
            print(f"fp32 part under the autocast: {part}")
            gradient_report(ind, part=part)


def gradient_report(ind: Individual, batches: int = 4, part: str = "none") -> None:
    """Per parameter of the critic (critic loss) and of the policy (actor loss): the cosine between the bf16 and the
    fp32 gradient on the same batches and targets, and |g_bf16| / |g_fp32|."""
    lrn = ind.learner
    rows: dict[str, list[tuple[float, float]]] = {}
    for _ in range(batches):
        b = lrn.observed(ind.replay.sample(lrn.config.batch_size))
        with torch.no_grad():
            r_hat = lrn.nature(b.obs, b.actions, lrn.owner_agents).float()
            y = lrn.critic_target_value(b, r_hat, lrn.config.gamma)  # fp32 (dtype is fp32 here)
            q_all = lrn.critic.own_action_values(b.obs, b.actions, lrn.owner_agents).float()
        best = q_all.argmax(-1, keepdim=True)  # a* in fp32 for both: the policy's own rounding only
        grads = {}
        for dtype in ("float32", "bfloat16"):
            lrn.dtype = dtype
            for net in (lrn.critic, lrn.policy):
                net.zero_grad(set_to_none=True)
            with lrn._autocast(), patched([lrn.critic, lrn.policy], part):
                q = lrn.critic(b.obs, b.actions, lrn.owner_agents).float()
            (q - y).square().mean(1).sum().backward()
            lrn.critic.requires_grad_(False)
            with lrn._autocast(), patched([lrn.critic, lrn.policy], part):
                logits = lrn.policy(b.obs, lrn.owner_agents)
                lp = torch.log_softmax(logits.float(), -1).gather(-1, best)[..., 0]
            (-lp.mean(1).sum()).backward()
            lrn.critic.requires_grad_(True)
            grads[dtype] = {
                f"{role}/{n}": p.grad.detach().clone()
                for role, net in (("critic", lrn.critic), ("policy", lrn.policy))
                for n, p in net.named_parameters()
                if p.grad is not None
            }
        lrn.dtype = "float32"
        for key, g32 in grads["float32"].items():
            g16 = grads["bfloat16"][key]
            cos = torch.nn.functional.cosine_similarity(g16.flatten(), g32.flatten(), 0).item()
            rows.setdefault(key, []).append((cos, (g16.norm() / g32.norm().clamp_min(1e-30)).item()))
    print(f"{'parameter':<45} {'cosine':>7} {'norm ratio':>10}")
    for key, vals in rows.items():
        cos = sum(v[0] for v in vals) / len(vals)
        ratio = sum(v[1] for v in vals) / len(vals)
        print(f"{key:<45} {cos:>7.4f} {ratio:>10.4f}")


if __name__ == "__main__":
    main()
