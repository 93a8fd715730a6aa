"""``python -m edpc_ray.bench learner``: updates/s of the stacked RA-MADDPG update against a per-agent loop.

The stacked update (``AgentSetLearner.update``) runs every agent's nature, critic and actor step as one batched
computation. The reference is the same networks run the way public MADDPG code runs them: N separate 1-owner
networks (``owner_slice`` of the stacked ones, so the same layers and kernels), each agent updated in turn, and,
as in openai/maddpg's ``MADDPGAgentTrainer.update``, each agent's update evaluates every agent's target policy for
its own critic target. Both run on the same replay batch, on one thread, measured in the same run.

GFLOP/s counts the matmul FLOPs of one update (``torch.utils.flop_counter.FlopCounterMode``) over its time;
it is compared with the peak of one big square matmul measured in the same run (fp32 and bf16).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import NamedTuple

import torch
from torch import Tensor, nn
from torch.nn import functional as F
from torch.utils.flop_counter import FlopCounterMode

from edpc_ray.bench import best_rate, machine_header
from edpc_ray.config import LearnerConfig
from edpc_ray.envs.food_collection import observe
from edpc_ray.learner import (
    AgentSetLearner,
    clip_grad_norm_per_agent,
    cpu_flags,
    make_adam,
    native_bf16,
    policy_entropy,
    polyak_update,
)
from edpc_ray.nets import gumbel_softmax, owner_slice
from edpc_ray.replay import Batch

DEFAULT_AGENTS = (3, 6, 12, 24)
TARGET_AGENTS, TARGET_RATIO = 12, 3.0
# the learner issue's share of the fp32 matmul peak: 40 % on a CPU with AVX-512 (wide units expose the time spent
# outside matmuls), 60 % on one without
TARGET_PEAK_AVX512, TARGET_PEAK_OTHER = 0.40, 0.60


def target_peak_fraction(flags: frozenset[str] | None = None) -> float:
    """The peak-share target for this CPU (``flags`` from /proc/cpuinfo; read here when None)."""
    return TARGET_PEAK_AVX512 if "avx512f" in (cpu_flags() if flags is None else flags) else TARGET_PEAK_OTHER


class Row(NamedTuple):
    n_agents: int
    batch_size: int
    dtype: str  # what the stacked update's autocast ran in (the loop reference is always fp32)
    stacked_updates_per_s: float
    loop_updates_per_s: float
    stacked_gflop: float  # matmul GFLOP of one stacked update
    loop_gflop: float  # of one per-agent-loop update (it also evaluates N target policies per agent)
    matmul_share: float  # of one stacked update's op time, in matmuls (torch.profiler); the rest is elementwise

    @property
    def ratio(self) -> float:
        return self.stacked_updates_per_s / self.loop_updates_per_s

    @property
    def gflops(self) -> float:
        return self.stacked_gflop * self.stacked_updates_per_s

    @property
    def matmul_gflops(self) -> float:
        """The rate of the update's own matmul kernels: its GFLOP over its time in matmuls alone, the rate the
        whole update would reach if every op outside matmuls took no time (an upper bound: the profiler's
        per-op overhead falls mostly on the many small ops outside, so the share in matmuls reads low)."""
        return self.gflops / self.matmul_share if self.matmul_share > 0 else float("nan")


def synthetic_batch(n_agents: int, n_foods: int, batch_size: int, seed: int = 0) -> Batch:
    """A replay-like batch of random game states (observations derive from states, as in ``Replay``)."""
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(batch_size, n_agents, 2, generator=g) * 2 - 1
    vel = torch.randn(batch_size, n_agents, 2, generator=g)
    food = torch.rand(batch_size, n_foods, 2, generator=g) * 1.8 - 0.9
    actions = torch.softmax(torch.randn(batch_size, n_agents, 5, generator=g), -1)
    reward = torch.randn(batch_size, n_agents, generator=g)
    next_pos = (pos + 0.1 * vel).clamp(-1, 1)
    return Batch(observe(pos, vel, food), actions, reward, observe(next_pos, vel, food))


class PerAgentLoop:
    """The reference: agent i's networks as separate 1-owner modules, updated one agent after another.

    Same losses as ``AgentSetLearner.update`` (eqs. 8-11, per-agent clipping, Polyak targets), the structure of
    public MADDPG code: for agent i, target actions of all N agents from their N target policies, then i's
    nature, critic and actor steps, then i's targets.
    """

    def __init__(self, stacked: AgentSetLearner) -> None:
        self.config, self.n_agents, self.generator = stacked.config, stacked.n_agents, stacked.generator
        self.agents: list[dict[str, nn.Module | None]] = []
        self.optimizers: list[dict[str, torch.optim.Optimizer]] = []
        lrs = {"policy": self.config.lr_actor, "critic": self.config.lr_critic, "nature": self.config.lr_nature}
        for k in range(self.n_agents):
            nets: dict[str, nn.Module | None] = {}
            for role, online, target in stacked.roles():
                nets[role], nets[f"{role}_target"] = owner_slice(online, [k]), owner_slice(target, [k])
            nets.setdefault("nature", None)
            self.agents.append(nets)
            self.optimizers.append({role: make_adam(nets[role].parameters(), lrs[role])  # type: ignore[union-attr]
                                    for role in ("policy", "critic", "nature") if nets[role] is not None})  # fmt: skip

    def update(self, batch: Batch) -> None:
        cfg = self.config
        for i, nets in enumerate(self.agents):
            me = torch.tensor([i])
            reward = batch.reward[:, i].unsqueeze(0)  # [1, M]
            with torch.no_grad():
                next_actions = torch.stack([
                    gumbel_softmax(self.agents[j]["policy_target"](batch.next_obs, torch.tensor([j]))[0],
                                   self.generator)
                    for j in range(self.n_agents)
                ], 1)  # fmt: skip
            nature = nets["nature"]
            if nature is not None:
                r_hat = nature(batch.obs, batch.actions, me)
                loss = (r_hat - reward).square().mean() + cfg.nature_lambda * r_hat.mean()
                self._step(i, "nature", loss)
                reward = r_hat.detach()
                if cfg.nature_reward == "target":
                    with torch.no_grad():
                        reward = nets["nature_target"](batch.obs, batch.actions, me)
            with torch.no_grad():
                if cfg.bootstrap == "policy":
                    next_q = nets["critic_target"](batch.next_obs, next_actions, me)
                else:
                    values = nets["critic_target"].own_action_values(batch.next_obs, next_actions, me)
                    pick = values if cfg.bootstrap == "greedy" else nets["critic"].own_action_values(
                        batch.next_obs, next_actions, me)  # fmt: skip
                    next_q = values.gather(-1, pick.argmax(-1, keepdim=True)).squeeze(-1)
                y = reward + cfg.gamma * next_q
            critic = nets["critic"]
            q_all = None
            if cfg.actor_gradient != "gumbel" and cfg.actor_values == "before_critic_step":
                with torch.no_grad():  # the actor's values from the critic the critic loss sees
                    q_all = critic.own_action_values(batch.obs, batch.actions, me)
            q = critic(batch.obs, batch.actions, me)
            self._step(i, "critic", (q - y).square().mean())
            critic.requires_grad_(False)
            logits = nets["policy"](batch.obs, me)
            if cfg.actor_gradient != "gumbel":
                if q_all is None:
                    with torch.no_grad():
                        q_all = critic.own_action_values(batch.obs, batch.actions, me)
                if cfg.actor_gradient == "expected":
                    q_pi = (torch.softmax(logits, -1) * q_all).sum(-1)
                else:
                    q_pi = -F.cross_entropy(logits[0], q_all[0].argmax(-1), reduction="none")[None]
            else:
                q_pi = critic(batch.obs, batch.actions, me, own_actions=gumbel_softmax(logits, self.generator))
            critic.requires_grad_(True)
            loss = -q_pi.mean() + cfg.logit_penalty * logits.square().mean()
            if cfg.entropy_bonus:
                loss = loss - cfg.entropy_bonus * policy_entropy(logits).mean()
            self._step(i, "policy", loss)
            for role in ("policy", "critic", "nature"):
                if nets[role] is not None:
                    polyak_update(nets[role], nets[f"{role}_target"], cfg.tau)

    def _step(self, i: int, role: str, loss: Tensor) -> None:
        optimizer = self.optimizers[i][role]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        clip_grad_norm_per_agent(list(self.agents[i][role].parameters()), self.config.grad_clip)  # type: ignore
        optimizer.step()


def matmul_peak(size: int, dtype: torch.dtype, repeats: int = 3) -> float:
    """GFLOP/s of one [size, size] x [size, size] matmul (best of ``repeats``)."""
    a, b = torch.randn(size, size).to(dtype), torch.randn(size, size).to(dtype)
    a @ b
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - start)
    return 2 * size**3 / best / 1e9


def _baddbmm_flop(self_shape: torch.Size, a_shape: torch.Size, b_shape: torch.Size, **_: object) -> int:
    """Multiply-adds x 2 of C += A @ B for A [b, m, k], B [b, k, n] (torch's formula for baddbmm)."""
    batch, m, k = a_shape
    return 2 * batch * m * k * b_shape[-1]


MATMUL_OPS = frozenset({"aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::baddbmm_"})


def matmul_share(step: Callable[[], None]) -> float:
    """Fraction of one call's op time (self CPU time, ``torch.profiler``) spent in matmul kernels; a baddbmm's
    broadcast copy of its bias counts as outside, as it is (an ``aten::copy_`` below it)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        step()
    events = prof.key_averages()
    total = sum(e.self_cpu_time_total for e in events)
    return sum(e.self_cpu_time_total for e in events if e.key in MATMUL_OPS) / total if total else float("nan")


def count_gflop(step: Callable[[], None]) -> float:
    """Matmul GFLOP of one call of ``step``; the in-place ``baddbmm_`` (the encoder's accumulated output layer)
    counts like ``baddbmm``, which torch's counter alone would skip."""
    inplace = {torch.ops.aten.baddbmm_: _baddbmm_flop}
    with FlopCounterMode(display=False, custom_mapping=inplace) as counter:
        step()
    return counter.get_total_flops() / 1e9


def measure(
    n_agents: int, batch_size: int, configs: list[LearnerConfig], seconds: float, repeats: int, loop: bool = True
) -> list[Row]:
    """Updates/s of the stacked update in each config's dtype and (``loop``) of the fp32 per-agent loop.

    The candidates are timed interleaved (one timed stretch of each per repeat, the best kept), so that a change
    in the load of a shared machine hits all of them alike rather than whichever happened to run then.
    """
    batch = synthetic_batch(n_agents, n_agents, batch_size)
    learners = [AgentSetLearner(c, n_agents, n_agents, torch.Generator().manual_seed(0), torch.device("cpu"),
                                init_generator=torch.Generator().manual_seed(1)) for c in configs]  # fmt: skip
    steps: list[Callable[[], None]] = [lambda x=x: x.update(batch) for x in learners]
    if loop:
        reference = PerAgentLoop(learners[0])
        steps.append(lambda: reference.update(batch))
    gflop = [count_gflop(step) for step in steps]
    shares = [matmul_share(step) for step in steps[: len(learners)]]
    rates = [0.0] * len(steps)
    for _ in range(repeats):
        for k, step in enumerate(steps):
            rates[k] = max(rates[k], best_rate(step, seconds, 1))
    loop_rate, loop_gflop = (rates[-1], gflop[-1]) if loop else (float("nan"), float("nan"))
    return [Row(n_agents, batch_size, x.dtype, rates[k], loop_rate, gflop[k], loop_gflop, shares[k])
            for k, x in enumerate(learners)]  # fmt: skip


def format_table(rows: list[Row], peak_fp32: float, peak_bf16: float) -> str:
    lines = [f"{'N':>3} {'batch':>5} {'dtype':>8} {'stacked upd/s':>13} {'loop upd/s':>10} {'ratio':>6} "
             f"{'GFLOP/upd':>9} {'loop GFLOP':>10} {'GFLOP/s':>7} {'% fp32 peak':>11} {'% bf16 peak':>11} "
             f"{'in matmuls':>10}"]  # fmt: skip
    for r in rows:
        lines.append(
            f"{r.n_agents:>3} {r.batch_size:>5} {r.dtype:>8} {r.stacked_updates_per_s:>13.3f} "
            f"{r.loop_updates_per_s:>10.3f} "
            f"{r.ratio:>5.2f}x {r.stacked_gflop:>9.2f} {r.loop_gflop:>10.2f} {r.gflops:>7.1f} "
            f"{100 * r.gflops / peak_fp32:>10.0f}% {100 * r.gflops / peak_bf16:>10.0f}% "
            f"{100 * r.matmul_share:>9.0f}%"
        )
    return "\n".join(lines)


def bf16_summary(rows: list[Row]) -> str | None:
    """The bf16/fp32 update-rate ratio at each N measured in both."""
    by = {(r.n_agents, r.dtype): r for r in rows}
    both = sorted(n for n in {r.n_agents for r in rows} if (n, "bfloat16") in by and (n, "float32") in by)
    ratios = [f"N={n}: {by[n, 'bfloat16'].stacked_updates_per_s / by[n, 'float32'].stacked_updates_per_s:.2f}x"
              for n in both]  # fmt: skip
    if not ratios:
        return None
    native = "native" if native_bf16(torch.device("cpu")) else "NOT native (emulated)"
    return f"bf16 / fp32 stacked updates/s (bf16 is {native} on this CPU): " + ", ".join(ratios)


def target_summary(rows: list[Row], peak_fp32: float, flags: frozenset[str] | None = None) -> str | None:
    """The N = 12 fp32 row against the targets: the loop ratio, and the peak share for this CPU's kind
    (``target_peak_fraction``: with or without AVX-512)."""
    hits = [r for r in rows if r.n_agents == TARGET_AGENTS and r.dtype == "float32"]
    if not hits:
        return None
    r = hits[0]
    target = target_peak_fraction(flags)
    ratio_ok, peak_ok = r.ratio >= TARGET_RATIO, r.gflops >= target * peak_fp32
    kind = "with" if target == TARGET_PEAK_AVX512 else "without"
    ceiling = r.matmul_gflops / peak_fp32
    return (
        f"targets at N={TARGET_AGENTS}, batch {r.batch_size}: {r.ratio:.2f}x the per-agent loop (target "
        f"{TARGET_RATIO:.0f}x: {'met' if ratio_ok else 'MISSED'}), {100 * r.gflops / peak_fp32:.0f}% of the fp32 "
        f"matmul peak (target on a CPU {kind} AVX-512 {100 * target:.0f}%: {'met' if peak_ok else 'MISSED'})\n"
        f"ceiling: the update's matmul kernels alone run at {r.matmul_gflops:.1f} GFLOP/s = {100 * ceiling:.0f}% "
        f"of the peak, what the update would reach with no time outside matmuls "
        f"({100 * (1 - r.matmul_share):.0f}% of its op time now); the target is "
        + (f"within that ceiling: it needs {100 * target / ceiling:.0f}% of the op time in matmuls, "
           f"{100 * r.matmul_share:.0f}% now" if ceiling >= target else "ABOVE that ceiling")
    )  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m edpc_ray.bench learner", description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, nargs="+", default=list(DEFAULT_AGENTS), help="values of N")
    parser.add_argument("--batch", type=int, default=1024, help="replay batch per update")
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--variant", default="ra_maddpg", help="maddpg | r_maddpg | a_maddpg | ra_maddpg")
    parser.add_argument("--seconds", type=float, default=2.0, help="minimum timed seconds per repeat")
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats (interleaved); the best is reported")
    parser.add_argument("--dtypes", nargs="+", choices=["float32", "bfloat16"],
                        help="autocast dtypes of the stacked update (the per-agent loop runs in fp32; default: "
                        "both where bf16 is native, float32 alone where it is emulated, ~100x slower)")  # fmt: skip
    parser.add_argument("--no-loop", action="store_true", help="skip the per-agent-loop reference")
    parser.add_argument("--quick", action="store_true", help="smoke run: tiny sizes, seconds")
    args = parser.parse_args(argv)
    if args.quick:
        args.agents, args.batch, args.hidden, args.seconds, args.repeats = [2, 3], 32, 16, 0.05, 1
    native = native_bf16(torch.device("cpu"))
    if args.dtypes is None:
        args.dtypes = ["float32", "bfloat16"] if native else ["float32"]
        if not native:
            print("bf16 is emulated on this CPU (no avx512_bf16 / amx_bf16): timing fp32 only "
                  "(--dtypes float32 bfloat16 times it anyway)", flush=True)  # fmt: skip
    if min(args.agents) < 1 or args.batch < 1:
        parser.error("--agents and --batch values must be >= 1")
    configs = [LearnerConfig(variant=args.variant, hidden=args.hidden, batch_size=args.batch, dtype=d)
               for d in args.dtypes]  # fmt: skip
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the targets are per thread
    try:
        peak_size = 256 if args.quick else 2048
        # the fp32 peak is measured before and after the rows and the higher kept: on a shared machine a
        # stretch of load during one measurement would otherwise lower the peak and inflate every share
        peak_before = matmul_peak(peak_size, torch.float32, repeats=5)
        peak_bf16 = matmul_peak(peak_size // 2, torch.bfloat16, repeats=1 if args.quick else 2)
        rows = []
        for n in args.agents:
            rows += measure(n, args.batch, configs, args.seconds, args.repeats, loop=not args.no_loop)
            print(f"  measured N={n}", flush=True)
        peak_after = matmul_peak(peak_size, torch.float32, repeats=5)
        peak_fp32 = max(peak_before, peak_after)
    finally:
        torch.set_num_threads(threads)
    print(machine_header("learner", threads=1))
    print(f"{args.variant}, hidden {args.hidden}, stacked update in {'/'.join(args.dtypes)} autocast, per-agent "
          f"loop in fp32; best of {args.repeats} x >= {args.seconds} s; matmul peak "
          f"fp32 {peak_fp32:.1f} GFLOP/s (the higher of {peak_before:.1f} before and {peak_after:.1f} after the "
          f"rows), bf16 {peak_bf16:.1f} GFLOP/s")  # fmt: skip
    print(format_table(rows, peak_fp32, peak_bf16))
    for summary in (target_summary(rows, peak_fp32), bf16_summary(rows)):
        if summary:
            print(summary)
    return 0
