"""Process-wide settings: made once per process, by whoever owns it (the individual actor, the bench CLI) and by
the first ``AgentSetLearner`` built on a CPU, so a script or notebook that builds one updates as fast as an actor.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import platform

import torch

M_TRIM_THRESHOLD, M_MMAP_MAX = -1, -4  # glibc's mallopt parameters (malloc.h)


@functools.cache
def keep_freed_memory() -> bool:
    """Make glibc's malloc keep freed memory for reuse instead of handing it back to the kernel (process-wide).

    An update at N = 12 allocates and frees dozens of [O, M * N, H] activations of ~40 MB. glibc serves blocks
    that large with mmap and unmaps them on free, so the kernel page-faults and zeroes every page again at the
    next allocation: 10^5-10^6 page faults per update (measured, /proc/self/stat), and an out-of-place relu of
    [12, 12288, 64] fp32 took 17 ms against 1.7 ms in place. With mmap and trimming off, the heap keeps the
    blocks: 0-16,000 page faults per update after the second (N = 12, hidden 64, batch 1024; 2026-12-24). The
    cost: the process keeps its peak heap. Returns whether it applied (False without glibc); runs once per process.
    """
    name = ctypes.util.find_library("c")
    if platform.system() != "Linux" or not name:
        return False
    try:
        libc = ctypes.CDLL(name)
        return bool(libc.mallopt(M_MMAP_MAX, 0)) and bool(libc.mallopt(M_TRIM_THRESHOLD, 2**31 - 1))
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False


def prepare_process(device: torch.device | str) -> bool:
    """The settings of a process whose learner updates on ``device``: on a CPU, ``keep_freed_memory``.

    Returns whether the allocator is tuned (False on a GPU device, where the update's memory is the GPU's).
    """
    return torch.device(device).type == "cpu" and keep_freed_memory()
