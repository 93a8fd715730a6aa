"""``bench learn`` with ``dtype=bfloat16`` but the critics (Q and the nature actor, ``AttentionCritic``) computed
in fp32 under the autocast: only the policy in bf16. Tests whether bf16's learning deficit comes from the critics.

    PYTHONPATH=. python results/learn/scripts/2026-12-25_bf16_critic_fp32.py --agents 3 --sigmas 3 --seed 2 \
        --set dtype=bfloat16
"""

from __future__ import annotations

import sys

import torch

from edpc_ray.bench import learn
from edpc_ray.nets import AttentionCritic

_forward = AttentionCritic.forward


def _float(x: object) -> object:
    if isinstance(x, torch.Tensor) and x.is_floating_point():
        return x.float()
    if isinstance(x, tuple) and hasattr(x, "_fields"):  # EntityObs / Observed
        return type(x)(*(_float(t) for t in x))
    return x


def fp32_forward(self: AttentionCritic, *args: object, **kwargs: object) -> torch.Tensor:
    with torch.autocast("cpu", enabled=False):
        return _forward(self, *map(_float, args), **{k: _float(v) for k, v in kwargs.items()})


if __name__ == "__main__":
    AttentionCritic.forward = fp32_forward  # type: ignore[method-assign]
    print("critics (AttentionCritic) in fp32 under the autocast; the policy in the learner's dtype", flush=True)
    sys.exit(learn.main())
