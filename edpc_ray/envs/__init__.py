"""The food-collection game: batched core, reward uncertainty, PettingZoo view.

The names below load on first use (PEP 562), so importing a light submodule, such as ``edpc_ray.envs.obs`` (the
observation types the networks read), does not load the engine.
"""

from __future__ import annotations

import importlib

_HOMES = {
    "EntityObs": "edpc_ray.envs.obs",
    "FoodCollection": "edpc_ray.envs.core.engine",
    "GameConfig": "edpc_ray.envs.core.config",
    "GameState": "edpc_ray.envs.core.engine",
    "RewardNoise": "edpc_ray.envs.uncertainty",
    "StepOutput": "edpc_ray.envs.core.engine",
}
__all__ = sorted(_HOMES)


def __getattr__(name: str) -> object:
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(_HOMES[name]), name)


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
