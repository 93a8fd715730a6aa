"""RA-MADDPG (paper section III) for a whole agent set at once, and its variants as flags.

- ``maddpg``: MLP networks, the critic learns from the received reward;
- ``r_maddpg``: MLP networks + nature actor (critic target y = Nat(s, a) + gamma Q'(s', pi'(o')));
- ``a_maddpg``: attention networks, no nature (EPC's learner);
- ``ra_maddpg``: attention networks + nature actor.

One update step updates every agent's nature actor, critic and actor; each agent's networks are slices of stacked
tensors, the losses are summed over agents (their parameters are disjoint, so each agent gets exactly its own
gradient), and gradient clipping is per agent.

The critic target's reward comes from the online nature actor, as eq. 11 writes it (``nature_reward="online"``,
the prediction made for the nature's own loss, before its step): the nature is a regression without
bootstrapping, so it needs no target network for stability, and a Polyak-lagged Nat' (option ``"target"``)
delays the reward signal reaching the critic by ~1/tau updates (with lr_nature 1e-3, ra_maddpg had not taken
off after 2,300 updates at N = 3 where a_maddpg had after 800). Nat' is still kept and updated, as every agent
carries all its networks and targets.
"""

from __future__ import annotations

import contextlib
import functools
import platform
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor, nn

from edpc_ray.config import LearnerConfig
from edpc_ray.envs.food_collection import N_ACTIONS, EntityObs
from edpc_ray.nets import build_networks, gumbel_noise, gumbel_softmax, observed
from edpc_ray.process import prepare_process
from edpc_ray.replay import Batch

ROLES = ("policy", "critic", "nature")
CPUINFO = Path("/proc/cpuinfo")
NATIVE_BF16_FLAGS = ("avx512_bf16", "amx_bf16")  # either runs bf16 matmuls in hardware


@functools.cache
def cpu_flags(cpuinfo: Path = CPUINFO) -> frozenset[str]:
    """The CPU's feature flags from /proc/cpuinfo (empty where there is none, e.g. macOS)."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return frozenset()
    for line in text.splitlines():
        if line.startswith(("flags", "Features")):
            return frozenset(line.partition(":")[2].split())
    return frozenset()


@functools.cache
def cpu_model(cpuinfo: Path = CPUINFO) -> str:
    try:
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def native_bf16(device: torch.device, flags: frozenset[str] | None = None) -> bool:
    """Whether ``device`` runs bf16 matmuls natively: CUDA (compute capability >= 8.0: Ampere's bf16 tensor
    cores), or a CPU with avx512_bf16 or AMX. Without them the CPU emulates bf16, ~100x slower than fp32."""
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.get_device_capability(device)[0] >= 8
    if device.type != "cpu":
        return False
    flags = cpu_flags() if flags is None else flags
    return any(f in flags for f in NATIVE_BF16_FLAGS)


def resolve_dtype(dtype: str, device: torch.device, flags: frozenset[str] | None = None) -> str:
    """``learner.dtype`` -> "float32" or "bfloat16". "auto" is bf16 on CUDA where it is native (compute capability
    >= 8) and fp32 on every CPU, native bf16 or not: measured on a CPU with avx512_bf16 (2026-12-24, AMD EPYC),
    bf16 learned worse (``bench learn`` at N = 3, sigma = 3: 0.74 +- 0.025 over 8 runs against 0.80 +- 0.01 over 4
    fp32 runs on the same CPU, 3 of the 8 below each of 16 fp32 runs on two CPUs) for 1.06-1.35x the update rate
    at the learner's shapes. Since two precision fixes (2026-12-25: ``nets.agent_attention`` and the Gumbel noise in
    fp32) bf16 learns as fp32 does at every ``bench learn`` cell (10 runs at N = 3, 6 and sigma = 0, 3, paired
    final +0.00 +- 0.01); at N = 12 three seed pairs (runs P1-P3) differ by -0.06 / -0.10 / +0.04 on the final,
    -0.04 +- 0.04, no clear difference. The reason left is speed: at the learner's shapes bf16 is 0.95x / 1.10x /
    1.36x fp32 at N = 3 / 6 / 12 there. ``flags`` (/proc/cpuinfo's) do not change a CPU's answer: fp32 whatever its
    units."""
    if dtype == "auto":
        return "bfloat16" if device.type == "cuda" and native_bf16(device, flags) else "float32"
    return dtype


def make_adam(params: Iterable[nn.Parameter], lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel (one op per parameter instead of ~10; same update rule)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):  # a device or dtype without a fused kernel
        return torch.optim.Adam(params, lr=lr)


@dataclass(frozen=True)
class UpdateStats:
    critic_loss: float
    actor_loss: float
    nature_loss: float  # nan without a nature actor
    q_mean: float
    nature_mean: float  # mean predicted reward r^ (nan without a nature actor)


def lr_scale(updates: int, start: int, length: int, final: float) -> float:
    """The learning-rate multiplier after ``updates`` updates of a stage: 1 until ``start``, then linear down to
    ``final`` over ``length`` updates, and ``final`` after that; always 1 when ``length`` is 0 (constant rates)."""
    if length <= 0 or updates <= start:
        return 1.0
    return max(final, 1.0 - (1.0 - final) * (updates - start) / length)


def policy_entropy(logits: Tensor) -> Tensor:
    """Entropy (nats) of softmax(logits) over the last dimension. Its gradient on an action's logit is
    -p (log p + H): it fades with p, but as p log p, far slower than the Q gradient's p."""
    logp = torch.log_softmax(logits, -1)
    return -(logp.exp() * logp).sum(-1)


BETA_RANGE = (1e-4, 10.0)  # where entropy_target's adaptive beta stays


def adapt_beta(beta: Tensor, entropy: Tensor, target: float, rate: float) -> Tensor:
    """SAC's temperature step, per agent: beta grows while the policy's entropy is below ``target`` and shrinks
    above it (log beta += rate x (target - entropy)), within BETA_RANGE."""
    return (beta.log() + rate * (target - entropy)).exp().clamp(*BETA_RANGE)


def actor_due(updates: int, warmup: int, delay: int) -> bool:
    """Whether the update made after ``updates`` updates of a stage steps the policy: not in the first ``warmup``
    (the critic learns first), then once every ``delay`` updates (TD3's delayed policy update)."""
    return updates >= warmup and (updates - warmup) % delay == 0


def polyak_update(online: nn.Module, target: nn.Module, tau: float) -> None:
    """target <- (1 - tau) target + tau online."""
    with torch.no_grad():
        torch._foreach_lerp_(list(target.parameters()), list(online.parameters()), tau)


def clip_grad_norm_per_agent(params: list[nn.Parameter], max_norm: float) -> Tensor:
    """Clip each agent's gradient (slice k of every stacked parameter) to norm ``max_norm``; returns norms [O].

    Agent k's norm is over slice k of every gradient (as ``clip_grad_norm_`` on agent k's networks alone);
    gradients of agents below ``max_norm`` are left exactly as they are.
    """
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return torch.zeros(0)
    norms = torch.cat([g.flatten(1) for g in grads], 1).norm(dim=1)  # [O]
    scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)  # exactly 1 for agents within the norm
    if bool((scale < 1.0).any()):
        for g in grads:
            g.mul_(scale.view(-1, *([1] * (g.dim() - 1))))
    return norms


class AgentSetLearner(nn.Module):
    """The networks of an agent set (online and target) and their optimisers.

    ``generator`` (on ``device``) draws the actions and the update's Gumbel noise; ``init_generator`` (CPU) draws
    the initial weights, once, here.
    """

    def __init__(
        self, config: LearnerConfig, n_agents: int, n_foods: int, generator: torch.Generator, device: torch.device,
        *, init_generator: torch.Generator,
    ) -> None:  # fmt: skip
        super().__init__()
        prepare_process(device)  # the allocator (once per process; CPU only)
        self.config, self.n_agents, self.n_foods = config, n_agents, n_foods
        self.generator, self.device = generator, device
        self.dtype = resolve_dtype(config.dtype, device)  # what the update's autocast runs in
        self.policy, self.critic, nature = build_networks(
            config.attention, n_agents, n_agents, n_foods, config.hidden,
            food_relations=config.food_relations, entity_embed=config.entity_embed,
            critic_entity_embed=config.entity_embed if config.entity_embed_critic else 0, generator=init_generator,
        )  # fmt: skip
        self.nature = nature if config.nature else None
        self.policy_target, self.critic_target, self.nature_target = (
            _frozen_copy(m) if m is not None else None for m in (self.policy, self.critic, self.nature)
        )
        self.to(device)
        self.owner_agents = torch.arange(n_agents, device=device)
        self.optimizers = {
            "policy": make_adam(self.policy.parameters(), config.lr_actor),
            "critic": make_adam(self.critic.parameters(), config.lr_critic),
        }
        if self.nature is not None:
            self.optimizers["nature"] = make_adam(self.nature.parameters(), config.lr_nature)
        self.entropy_beta = self.initial_beta()

    def initial_beta(self) -> Tensor:
        """Each agent's entropy weight at the start of a stage: ``entropy_bonus`` ([N], on the device)."""
        return torch.full((self.n_agents,), self.config.entropy_bonus, device=self.device)

    def base_lr(self, role: str) -> float:
        return {"policy": self.config.lr_actor, "critic": self.config.lr_critic, "nature": self.config.lr_nature}[role]

    def set_lr_scale(self, scale: float) -> None:
        """Every optimiser's learning rate = its configured rate x ``scale`` (the schedule of ``lr_scale``)."""
        for role, optimizer in self.optimizers.items():
            for group in optimizer.param_groups:
                group["lr"] = self.base_lr(role) * scale

    def roles(self) -> Iterator[tuple[str, nn.Module, nn.Module]]:
        """(role, online, target) of every network this variant has."""
        for role in ROLES:
            online = getattr(self, role)
            if online is not None:
                yield role, online, getattr(self, f"{role}_target")

    @torch.no_grad()
    def act(self, obs: EntityObs, generator: torch.Generator | None = None, noise: Tensor | None = None) -> Tensor:
        """Actions [B, N, 5] for obs with leading [B, N]: a Gumbel-softmax sample of each agent's policy, with
        fresh noise, or softmax(logits + ``noise``) for given Gumbel noise [N, B, 5] (``exploration_noise``)."""
        logits = self.policy(obs, self.owner_agents)  # [N, B, 5]
        if noise is None:
            actions = gumbel_softmax(logits, self.generator if generator is None else generator)
        else:
            actions = torch.softmax(logits + noise, -1)
        return actions.transpose(0, 1)

    @torch.no_grad()
    def mode_actions(self, obs: EntityObs) -> Tensor:
        """Actions [B, N, 5] for obs with leading [B, N]: each agent's most probable action, one-hot (the policy
        played deterministically; ``act`` samples it, as MADDPG trains and evaluates)."""
        logits = self.policy(obs, self.owner_agents)  # [N, B, 5]
        return nn.functional.one_hot(logits.argmax(-1), N_ACTIONS).to(logits.dtype).transpose(0, 1)

    @torch.no_grad()
    def action_distribution(self, obs: EntityObs) -> tuple[Tensor, Tensor]:
        """For obs with leading [B, N]: each agent's mean entropy (nats) of softmax(logits), [N] (ln 5 = uniform,
        0 = always one action), and its mean probability of each action, [N, 5]. An action whose probability
        stays near 0 everywhere is dead: its logit gradient is proportional to that probability, so it does not
        come back. (A larger ``logit_penalty`` delays the saturation; measured, it did not revive a dead action.)"""
        logp = torch.log_softmax(self.policy(obs, self.owner_agents).float(), -1)  # [N, B, 5]
        p = logp.exp()
        return -(p * logp).sum(-1).mean(1), p.mean(1)

    def exploration_noise(self, batch_size: int) -> Tensor:
        """Gumbel noise [N, B, 5] from the learner's generator, for ``act(..., noise=)`` over several steps."""
        return gumbel_noise((self.n_agents, batch_size, N_ACTIONS), self.generator, self.device)

    def _autocast(self) -> contextlib.AbstractContextManager:
        if self.dtype == "bfloat16":
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def update(self, batch: Batch, actor: bool = True) -> UpdateStats:
        """One step of nature, critic and (when ``actor``) the policy, for all agents (eqs. 8-11), then the target
        networks. Without the policy's step its loss is nan."""
        nature_loss = nature_mean = float("nan")
        batch = self.observed(batch)
        later, discount = self.chain_terms(batch)  # before the nature's step, as its r^ for step t is
        reward = batch.reward.transpose(0, 1)  # [N, M], the received (noisy) reward
        if self.nature is not None:
            r_hat, nature_loss = self.nature_step(batch)
            nature_mean = r_hat.mean().item()
            if self.config.nature_reward == "target":
                with torch.no_grad(), self._autocast():
                    r_hat = self.nature_target(batch.obs, batch.actions, self.owner_agents).float()
            reward = r_hat  # eq. 11: the nature actor's reward replaces the received one
        y = self.critic_target_value(batch, reward + later, discount)
        cfg = self.config
        shared = actor and cfg.actor_gradient != "gumbel" and cfg.actor_values == "before_critic_step"
        q_mean, critic_loss, q_all = self.critic_step(batch, y, own_action_values=shared)
        actor_loss = self.actor_step(batch, q_all) if actor else float("nan")
        for _, online, target in self.roles():
            polyak_update(online, target, self.config.tau)
        return UpdateStats(critic_loss, actor_loss, nature_loss, q_mean, nature_mean)

    def observed(self, batch: Batch) -> Batch:
        """``batch`` with every observation's entity features computed once (``nets.observed``), for the
        attention networks, which read each of them several times per update; MLP variants read it as it is."""
        if not self.config.attention:
            return batch
        fr = self.config.food_relations
        chain = batch.chain
        if chain is not None:
            chain = chain._replace(obs=observed(chain.obs, fr))
        return batch._replace(obs=observed(batch.obs, fr), next_obs=observed(batch.next_obs, fr), chain=chain)

    def nature_step(self, batch: Batch) -> tuple[Tensor, float]:
        """Eq. 8: Nat_i fits the received reward, pushed down by lambda: MSE(r^, r~) + lambda mean(r^).

        The minimiser for a fixed (s, a) is r^ = E[r~ | s, a] - lambda / 2. Returns r^ [N, M] (detached, before
        the step) and the loss per agent.
        """
        reward = batch.reward.transpose(0, 1)
        with self._autocast():
            r_hat = self.nature(batch.obs, batch.actions, self.owner_agents).float()
        loss = (r_hat - reward).square().mean(1).sum() + self.config.nature_lambda * r_hat.mean(1).sum()
        self._step("nature", loss)
        return r_hat.detach(), loss.item() / self.n_agents

    @torch.no_grad()
    def chain_terms(self, batch: Batch) -> tuple[Tensor | float, Tensor | float]:
        """An n-step ``Chain``'s part of the critic target: (sum_{k >= 1} gamma^k r_{t+k} over the chain [N, M],
        gamma^steps [M], the bootstrap's discount); without a chain, (0, gamma). The chain's rewards are what the
        critic's reward is at step t: the nature actor's prediction (eq. 11; Nat' with ``nature_reward="target"``)
        for the variants with one, the received reward otherwise."""
        gamma, chain = self.config.gamma, batch.chain
        if chain is None:
            return 0.0, gamma
        m, k = chain.mask.shape
        if self.nature is not None:
            nature = self.nature_target if self.config.nature_reward == "target" else self.nature
            with self._autocast():
                later = nature(chain.obs, chain.actions, self.owner_agents).float().view(self.n_agents, m, k)
        else:
            later = chain.reward.permute(2, 0, 1)  # [N, M, K]
        weights = chain.mask * gamma ** torch.arange(1, k + 1, device=chain.mask.device, dtype=chain.mask.dtype)
        return (later * weights).sum(-1), gamma ** chain.steps.to(weights.dtype)

    @torch.no_grad()
    def critic_target_value(self, batch: Batch, reward: Tensor, discount: Tensor | float | None = None) -> Tensor:
        """Eq. 11: y = r + gamma Q'_i(s', pi'(o')) [N, M], with r the nature's reward or the received one; an
        n-step return passes its summed reward and gamma^steps [M] as ``discount``. With ``bootstrap`` greedy or
        double, agent i's own a'_i is the one-hot action of the highest Q'_i (picked by Q_i for double) against
        the others' pi'(o'_j): Q then values a deviation followed through, not one step of it undone by pi_i."""
        bootstrap = self.config.bootstrap
        with self._autocast():
            next_actions = gumbel_softmax(self.policy_target(batch.next_obs, self.owner_agents), self.generator)
            others = next_actions.transpose(0, 1)  # [M, N, 5]: every agent's pi'; the own one replaced below
            if bootstrap == "policy":
                next_q = self.critic_target(batch.next_obs, others, self.owner_agents)
            else:  # the own next action: the best one-hot action, a best response to the others' pi'
                values = self.critic_target.own_action_values(batch.next_obs, others, self.owner_agents).float()
                if bootstrap == "greedy":
                    next_q = values.amax(-1)
                else:  # double: chosen by the online critic, valued by the target one
                    best = self.critic.own_action_values(batch.next_obs, others, self.owner_agents).argmax(-1)
                    next_q = values.gather(-1, best.unsqueeze(-1)).squeeze(-1)
        return reward + (self.config.gamma if discount is None else discount) * next_q.float()

    def critic_step(
        self, batch: Batch, y: Tensor, own_action_values: bool = False
    ) -> tuple[float, float, Tensor | None]:
        """Eq. 10: minimise (y - Q_i(s, a))^2, summed over agents. Returns (mean Q, loss per agent, and with
        ``own_action_values`` Q_i at each one-hot own action [N, M, 5] from the critic before its step, the
        greedy / expected actor's input, computed in the same forward pass; else None)."""
        q_all = None
        with self._autocast():
            if own_action_values:
                q, q_all = self.critic.values_and_own_action_values(batch.obs, batch.actions, self.owner_agents)
                q_all = q_all.float()
            else:
                q = self.critic(batch.obs, batch.actions, self.owner_agents)
            q = q.float()
        loss = (q - y).square().mean(1).sum()
        self._step("critic", loss)
        return q.detach().mean().item(), loss.item() / self.n_agents, q_all

    def actor_step(self, batch: Batch, q_all: Tensor | None = None) -> float:
        """Eq. 9: ascend Q_i(s, a_1..pi_i(o_i)..a_N) (only agent i's own action from its current policy), with
        the critic frozen, plus the logit penalty and minus ``entropy_bonus`` x the policy's entropy. Returns the
        loss per agent. ``q_all`` [N, M, 5]: Q_i at each one-hot own action, given by the critic step
        (``actor_values="before_critic_step"``); None: the critic computes it now.

        ``actor_gradient="gumbel"`` (MADDPG) evaluates Q at a Gumbel-softmax sample of pi_i and differentiates
        through the critic; ``"expected"`` ascends E_{a ~ pi_i}[Q_i(.., e_a, ..)] = sum_a pi_i(a|o_i) Q_i(.., e_a, ..)
        exactly, over the 5 one-hot own actions: a gradient with no sampling noise that compares all 5 actions
        instead of following dQ/da at one sample (the critic is only evaluated, never differentiated); ``"greedy"``
        descends the cross-entropy -log pi_i(a*|o_i) towards a* = the one-hot own action of the highest
        Q_i(.., e_a, ..) (policy iteration's greedy improvement, distilled): its gradient per logit is pi - e_a*,
        which does not vanish when the softmax saturates on a worse action, where the other two's (through pi_a)
        does."""
        cfg = self.config
        self.critic.requires_grad_(False)
        try:
            with self._autocast():
                logits = self.policy(batch.obs, self.owner_agents)  # [N, M, 5]
                if cfg.actor_gradient != "gumbel":
                    if q_all is None:  # Q at each one-hot own action: constants for the policy's gradient
                        with torch.no_grad():
                            q_all = self.critic.own_action_values(batch.obs, batch.actions, self.owner_agents)
                        q_all = q_all.float()
                    if cfg.actor_gradient == "expected":
                        q = (torch.softmax(logits.float(), -1) * q_all).sum(-1)  # [N, M]
                    else:  # greedy: q is the log-likelihood of the best action, so -q is the cross-entropy
                        q = torch.log_softmax(logits.float(), -1).gather(-1, q_all.argmax(-1, keepdim=True))[..., 0]
                else:
                    own_actions = gumbel_softmax(logits, self.generator)
                    q = self.critic(batch.obs, batch.actions, self.owner_agents, own_actions=own_actions).float()
            loss = -q.mean(1).sum() + cfg.logit_penalty * logits.float().square().mean((1, 2)).sum()
            if cfg.entropy_bonus:
                entropy = policy_entropy(logits.float()).mean(1)  # [N]
                loss = loss - (self.entropy_beta * entropy).sum()
        finally:
            self.critic.requires_grad_(True)
        self._step("policy", loss)
        if cfg.entropy_target:
            self.entropy_beta = adapt_beta(self.entropy_beta, entropy.detach(), cfg.entropy_target, cfg.entropy_rate)
        return loss.item() / self.n_agents

    def _step(self, role: str, loss: Tensor) -> None:
        optimizer = self.optimizers[role]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        clip_grad_norm_per_agent(list(getattr(self, role).parameters()), self.config.grad_clip)
        optimizer.step()

    # Agents as genes: every tensor of every network has the agent on dimension 0.

    def agent_state(self, k: int) -> dict[str, Tensor]:
        """All of agent k's networks and targets, as CPU tensors keyed ``role/param`` and ``role_target/param``."""
        return {key: p.detach()[k].to("cpu", copy=True) for key, p in self._named_stacked().items()}

    def load_agent_states(self, states: list[dict[str, Tensor]]) -> None:
        """Replace every agent's networks by ``states`` (one dict per agent, as from ``agent_state``).

        Optimiser moments restart (a new stage is a new game); replay is not touched.
        """
        if len(states) != self.n_agents:
            raise ValueError(f"load_agents needs {self.n_agents} agent dicts for this set, got {len(states)}")
        expected = {k: v.shape[1:] for k, v in self._named_stacked().items()}
        for i, state in enumerate(states):
            missing, extra = sorted(set(expected) - set(state)), sorted(set(state) - set(expected))
            if missing or extra:
                raise ValueError(
                    f"agent dict {i} does not fit a {self.config.variant} agent set: "
                    f"missing keys {missing[:5]}, unexpected keys {extra[:5]}"
                )
            for key, shape in expected.items():
                if tuple(state[key].shape) != tuple(shape):
                    raise ValueError(
                        f"agent dict {i}: {key} has shape {list(state[key].shape)}, this set needs {list(shape)} "
                        "(MLP networks exist only for a fixed number of agents; hidden sizes must match)"
                    )
        with torch.no_grad():
            for key, p in self._named_stacked().items():
                p.copy_(torch.stack([s[key] for s in states]).to(p.device, p.dtype))
        for role in self.optimizers:
            self.optimizers[role] = make_adam(getattr(self, role).parameters(), self.base_lr(role))
        self.entropy_beta = self.initial_beta()

    @torch.no_grad()
    def copy_agent(self, src: int, dst: int) -> None:
        """Make agent ``dst`` a copy of agent ``src`` mid-training: networks, targets, their Adam moments and the
        entropy weight. The other agents, the optimisers' step counts and the replay are untouched."""
        for k in (src, dst):
            if not 0 <= k < self.n_agents:
                raise IndexError(f"agent index {k} out of range for a set of {self.n_agents}")
        for p in self._named_stacked().values():
            p[dst] = p[src]
        for optimizer in self.optimizers.values():
            for state in optimizer.state.values():
                for key in ("exp_avg", "exp_avg_sq"):
                    if key in state:
                        state[key][dst] = state[key][src]
        self.entropy_beta[dst] = self.entropy_beta[src]

    def _named_stacked(self) -> dict[str, nn.Parameter]:
        out: dict[str, nn.Parameter] = {}
        for role, online, target in self.roles():
            for prefix, module in ((role, online), (f"{role}_target", target)):
                for name, p in module.named_parameters():
                    out[f"{prefix}/{name}"] = p
        return out


def _frozen_copy(module: nn.Module) -> nn.Module:
    import copy

    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target
