"""Updates/s with ``learner.actor_values`` before_critic_step (one critic pass serves the critic loss and the
greedy actor) against after_critic_step (a second pass after the critic's step), in fp32 and bf16, timed
interleaved in one process (``bench.learner.measure``), one thread.

    PYTHONPATH=. python results/learn/scripts/2026-12-25_actor_values_speed.py --agents 12 --hidden 64 --batch 1024
"""

from __future__ import annotations

import argparse

import torch

from edpc_ray.bench import machine_header
from edpc_ray.bench.learner import measure
from edpc_ray.config import LearnerConfig


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--agents", type=int, nargs="+", default=[12])
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--dtypes", nargs="+", default=["float32", "bfloat16"])
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--repeats", type=int, default=4)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(machine_header("learner", threads=1))
    orders = ("after_critic_step", "before_critic_step")
    for n in args.agents:
        configs = [LearnerConfig(hidden=args.hidden, batch_size=args.batch, dtype=d, actor_values=v)
                   for d in args.dtypes for v in orders]  # fmt: skip
        rows = measure(n, args.batch, configs, args.seconds, args.repeats, loop=False)
        rates = {(c.dtype, c.actor_values): r.stacked_updates_per_s for c, r in zip(configs, rows, strict=True)}
        for d in args.dtypes:
            after, before = rates[(d, orders[0])], rates[(d, orders[1])]
            print(
                f"N={n} hidden {args.hidden} batch {args.batch} {d}: after_critic_step {after:.3f} updates/s, "
                f"before_critic_step {before:.3f} ({before / after:.3f}x)"
            )
        if len(args.dtypes) == 2:
            for v in orders:
                print(f"  {v}: bf16 / fp32 = {rates[(args.dtypes[1], v)] / rates[(args.dtypes[0], v)]:.2f}x")


if __name__ == "__main__":
    main()
