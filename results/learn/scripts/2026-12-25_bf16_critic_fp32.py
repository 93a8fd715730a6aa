"""``bench learn`` with ``dtype=bfloat16`` but the critics (Q and the nature actor, ``AttentionCritic``) computed
in fp32 under the autocast: only the policy in bf16. Tests whether bf16's learning deficit comes from the critics.

    PYTHONPATH=. python results/learn/scripts/2026-12-25_bf16_critic_fp32.py --agents 3 --sigmas 3 --seed 2 \
        --set dtype=bfloat16

``--fp32-part policy`` (added later that day, for N = 12): the policy (``AttentionPolicy``) in fp32 instead, the
critics in bf16. One process (``--seed``, not ``--seeds``: a spawned worker would not see the patch).
"""

from __future__ import annotations

import sys

import torch

from edpc_ray.bench import learn
from edpc_ray.nets import AttentionCritic, AttentionPolicy


def _float(x: object) -> object:
    if isinstance(x, torch.Tensor) and x.is_floating_point():
        return x.float()
    if isinstance(x, tuple) and hasattr(x, "_fields"):  # EntityObs / Observed
        return type(x)(*(_float(t) for t in x))
    return x


def fp32(cls: type) -> None:
    """``cls.forward`` computed in fp32 under the autocast."""
    forward = cls.forward

    def fp32_forward(self: torch.nn.Module, *args: object, **kwargs: object) -> torch.Tensor:
        with torch.autocast("cpu", enabled=False):
            return forward(self, *map(_float, args), **{k: _float(v) for k, v in kwargs.items()})

    cls.forward = fp32_forward


if __name__ == "__main__":
    part = "critic"
    if "--fp32-part" in sys.argv:
        i = sys.argv.index("--fp32-part")
        part = sys.argv[i + 1]
        del sys.argv[i : i + 2]
    if part not in ("critic", "policy"):
        raise SystemExit(f"--fp32-part: critic or policy, got {part!r}")
    fp32(AttentionCritic if part == "critic" else AttentionPolicy)
    other = "the policy" if part == "critic" else "the critics"
    print(f"{part} (Attention{part.title()}) in fp32 under the autocast; {other} in the learner's dtype", flush=True)
    sys.exit(learn.main())
