"""Where one stacked update's time goes, op by op (issue 9, bf16 against fp32).

Times every aten op of ``AgentSetLearner.update`` (forward, backward and optimiser) as it runs, with a
``TorchDispatchMode`` that wraps each call in ``perf_counter`` (CPU ops are synchronous), and prints the total per
op name and output dtype, and the largest single calls with their shapes. ``torch.profiler`` doubled this machine's
op times; a dispatch mode costs a few microseconds per op (~1-2 % of an update at N = 12).

    PYTHONPATH=. python results/learn/scripts/2026-12-25_op_times.py --agents 12 --dtype bfloat16 --updates 3
"""

from __future__ import annotations

import argparse
import collections
import time

import torch
from torch.utils._python_dispatch import TorchDispatchMode

from edpc_ray.bench import machine_header
from edpc_ray.bench.learner import synthetic_batch
from edpc_ray.config import LearnerConfig
from edpc_ray.learner import AgentSetLearner


def _dtype(out: object) -> str:
    if isinstance(out, torch.Tensor):
        return str(out.dtype).removeprefix("torch.")
    if isinstance(out, (tuple, list)) and out and isinstance(out[0], torch.Tensor):
        return str(out[0].dtype).removeprefix("torch.")
    return "-"


def _shapes(args: tuple) -> str:
    return " ".join("x".join(map(str, a.shape)) for a in args if isinstance(a, torch.Tensor))


class OpTimes(TorchDispatchMode):
    def __init__(self) -> None:
        super().__init__()
        self.total: collections.Counter[tuple[str, str]] = collections.Counter()
        self.calls: collections.Counter[tuple[str, str]] = collections.Counter()
        self.by_shape: collections.Counter[tuple[str, str, str]] = collections.Counter()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        start = time.perf_counter()
        out = func(*args, **(kwargs or {}))
        dt = time.perf_counter() - start
        key = (str(func.overloadpacket.__name__), _dtype(out))
        self.total[key] += dt
        self.calls[key] += 1
        self.by_shape[(*key, _shapes(args))] += dt
        return out


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--agents", type=int, default=12)
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--dtype", default="float32", choices=["float32", "bfloat16"])
    parser.add_argument("--updates", type=int, default=3, help="timed updates (after 2 warm-up ones)")
    parser.add_argument("--top", type=int, default=30)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(machine_header("op times"))
    cfg = LearnerConfig(hidden=args.hidden, batch_size=args.batch, dtype=args.dtype)  # as ``bench learner``
    n = args.agents
    batch = synthetic_batch(n, n, args.batch)
    learner = AgentSetLearner(cfg, n, n, torch.Generator().manual_seed(0), torch.device("cpu"),
                              init_generator=torch.Generator().manual_seed(1))  # fmt: skip
    for _ in range(2):
        learner.update(batch)
    walls = []
    for _ in range(args.updates):
        start = time.perf_counter()
        learner.update(batch)
        walls.append(time.perf_counter() - start)
    mode = OpTimes()
    start = time.perf_counter()
    with mode:
        for _ in range(args.updates):
            learner.update(batch)
    wall = (time.perf_counter() - start) / args.updates
    total = sum(mode.total.values()) / args.updates
    print(f"N={n} batch {args.batch} hidden {args.hidden} dtype {args.dtype}: update {min(walls):.3f} s "
          f"(min of {args.updates}, no mode); under the mode {wall:.3f} s, of it {total:.3f} s in ops")  # fmt: skip
    print(f"{'op':<28} {'dtype':<9} {'calls':>6} {'ms/update':>10} {'share':>6}")
    for (name, dt), t in mode.total.most_common(args.top):
        print(f"{name:<28} {dt:<9} {mode.calls[name, dt] / args.updates:>6.0f} {1e3 * t / args.updates:>10.1f} "
              f"{100 * t / args.updates / total:>5.1f}%")  # fmt: skip
    print("by op, output dtype and input shapes (ms per update):")
    for (name, dty, shapes), t in mode.by_shape.most_common(args.top):
        print(f"  {1e3 * t / args.updates:7.1f} {name:<24} {dty:<9} {shapes}")


if __name__ == "__main__":
    main()
