"""Process-wide settings, made once by whoever owns the process (the individual actor, the bench CLI).

Libraries (the learner, an ``Individual``) never change process state: a unit test or a notebook that builds
one keeps its allocator as it was.
"""

from __future__ import annotations

import ctypes
import sys

import torch

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc mallopt parameters
_allocator_tuned = False


def keep_freed_memory() -> bool:
    """Let glibc keep large freed blocks for reuse instead of unmapping them (process-wide, once).

    The update allocates activations of tens to hundreds of MB; glibc serves blocks above its mmap threshold
    (at most 32 MB by default) with fresh mmaps, so every one is page-faulted in again: ~1.3x on a whole
    update at N = 12, batch 1024. Memory stays at the peak of an update instead of returning to the OS.
    Returns whether the setting was applied (glibc only).
    """
    global _allocator_tuned
    if _allocator_tuned or not sys.platform.startswith("linux"):
        return _allocator_tuned
    try:
        libc = ctypes.CDLL("libc.so.6")
        ok = libc.mallopt(_M_MMAP_THRESHOLD, 2**31 - 1) == 1 and libc.mallopt(_M_TRIM_THRESHOLD, 2**31 - 1) == 1
    except (OSError, AttributeError):
        ok = False
    _allocator_tuned = ok
    return ok


def prepare_process(device: torch.device | str) -> bool:
    """The settings of a process whose learner updates on ``device``: on a CPU, ``keep_freed_memory``.

    Returns whether the allocator is tuned (False on a GPU device, where the update's memory is the GPU's).
    """
    return torch.device(device).type == "cpu" and keep_freed_memory()
