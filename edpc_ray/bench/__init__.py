"""Benchmarks against the references, each printing ratios measured in the same run.

``python -m edpc_ray.bench <name> [args]`` runs ``edpc_ray.bench.<name>.main(argv) -> int``; the
subcommands are ``env`` (the game core vs. mpe2), ``learner``, ``learn`` (learning curves), ``train`` and
``population``. A subcommand is
its own module, imported only when asked for, so a missing one fails alone and with a clear message.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import torch

from edpc_ray.learner import cpu_flags, cpu_model

SUBCOMMANDS = ("env", "learner", "learn", "train", "population")


def machine_header(name: str, threads: int | None = None) -> str:
    """The first line of every benchmark: the CPU (model, cores, native bf16), torch and its threads.

    Figures from machines with different CPUs are not comparable; this line says which one produced them.
    """
    threads = torch.get_num_threads() if threads is None else threads
    flags = cpu_flags()
    bf16 = ", ".join(f for f in ("avx512_bf16", "amx_bf16", "amx_tile") if f in flags) or "none"
    return (
        f"edpc_ray bench {name}: CPU {cpu_model()}, {os.cpu_count()} cores, bf16 units: {bf16}; "
        f"torch {torch.__version__} ({torch.backends.cpu.get_cpu_capability()}), {threads} "
        "torch thread(s)"
    )


def best_rate(step: Callable[[], None], seconds: float, repeats: int) -> float:
    """Best over ``repeats`` of calls/s over >= ``seconds`` (at least one call), after one warm-up call."""
    step()
    best = 0.0
    for _ in range(repeats):
        calls, start = 0, time.perf_counter()
        while True:
            step()
            calls += 1
            elapsed = time.perf_counter() - start
            if elapsed >= seconds:
                break
        best = max(best, calls / elapsed)
    return best
