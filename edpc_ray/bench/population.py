"""``python -m edpc_ray.bench population``: parallel efficiency of K individual actors, and weight shipping.

Wall time of one smoke-sized stage (the same episodes per individual) with K = 1, 2, 3 individuals on a local
2-CPU Ray cluster; speedup = K * T_1 / T_K, efficiency = speedup / min(K, cores). Then the time the controller's
stage boundary spends shipping per-agent weights actor to actor (object refs), against the same stage start
without weights, measured in the same run.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m edpc_ray.bench population", description=__doc__)
    parser.add_argument("--episodes", type=int, default=256, help="training episodes per individual")
    parser.add_argument("--cpus", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=5, help="stage boundaries timed")
    parser.add_argument("--quick", action="store_true", help="tiny sizes (a smoke check of the benchmark)")
    args = parser.parse_args(argv)
    if args.quick:
        args.episodes, args.repeats = 32, 1

    import ray

    from edpc_ray.actors import IndividualActor
    from edpc_ray.config import load_config
    from edpc_ray.storage import Storage

    config = load_config(None, [
        "learner.hidden=32", "learner.batch_size=128", "learner.warmup_transitions=512", "individual.n_envs=16",
        "learner.replay_capacity=50000",
    ])  # fmt: skip
    import tempfile

    from edpc_ray.bench import machine_header

    print(machine_header("population", threads=1) + f" per individual actor; Ray cluster of {args.cpus} CPUs")
    ray.init(address="local", num_cpus=args.cpus, include_dashboard=False, log_to_driver=False)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            storage = Storage(tmp)
            times = {}
            print(f"one stage of {args.episodes} episodes per individual (N=3), {args.cpus} CPUs")
            print(f"{'K':>3} {'wall s':>8} {'speedup':>8} {'efficiency':>10}")
            for k in (1, 2, 3):
                cpus = min(1.0, args.cpus / k)
                actors = [
                    IndividualActor.options(num_cpus=cpus).remote(config.to_dict(), storage.child(f"k{k}").uri, i)
                    for i in range(k)
                ]
                ray.get([a.start_stage.remote(0, 3, i) for i, a in enumerate(actors)])
                ray.get([a.train.remote(16) for a in actors])  # warm up (imports, first allocation)
                start = time.perf_counter()
                ray.get([a.train.remote(args.episodes) for a in actors])
                times[k] = time.perf_counter() - start
                speedup = k * times[1] / times[k]
                print(f"{k:>3} {times[k]:8.2f} {speedup:8.2f} {speedup / min(k, args.cpus):10.2f}")
                if k == 3:
                    agent = ray.get(actors[0].agent_weights.remote(0))
                    mbytes = sum(v.nbytes for v in agent.values()) / 2**20
                    ship, plain = _shipping(ray, actors, args.repeats)
                for a in actors:
                    ray.kill(a)
            print(f"\nstage boundary, K=3 children of 6 agents ({mbytes:.2f} MiB per agent): "
                  f"{np.median(ship) * 1e3:.0f} ms with weights shipped, "
                  f"{np.median(plain) * 1e3:.0f} ms for the same stage start without weights "
                  f"-> shipping {np.median(ship) * 1e3 - np.median(plain) * 1e3:.0f} ms per stage")  # fmt: skip
    finally:
        ray.shutdown()
    return 0


def _shipping(ray, actors, repeats: int) -> tuple[list[float], list[float]]:
    """Median-able times of a stage boundary: 18 agent dicts requested from parents, delivered to children."""
    ship, plain = [], []
    for r in range(repeats):
        start = time.perf_counter()
        refs = [actors[(c + j) % 3].agent_weights.remote(j % 3) for c in range(3) for j in range(6)]
        ray.get([a.start_stage.remote(1, 6, 100 + r, *refs[6 * c : 6 * c + 6]) for c, a in enumerate(actors)])
        ship.append(time.perf_counter() - start)
        start = time.perf_counter()
        ray.get([a.start_stage.remote(1, 6, 100 + r) for a in actors])
        plain.append(time.perf_counter() - start)
        ray.get([a.start_stage.remote(0, 3, c) for c, a in enumerate(actors)])  # back to 3-agent parents
    return ship, plain
