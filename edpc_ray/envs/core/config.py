"""The game's options (section ``env`` of the run config)."""

from __future__ import annotations

import numbers
from dataclasses import dataclass

from edpc_ray.envs.core.world import EPISODE_LENGTH
from edpc_ray.envs.obs import flat_obs_dim
from edpc_ray.envs.uncertainty import RewardNoise

COLLISION_PENALTIES = ("paper", "epc")


@dataclass(frozen=True, kw_only=True)
class GameConfig:
    """The game's options (section ``env`` of the run config)."""

    n_agents: int = 3  # N
    n_foods: int | None = None  # L; None means L = N
    episode_length: int = EPISODE_LENGTH
    collision_penalty: str = "paper"  # "paper": -6/N per contact; "epc": EPC's code, -3/N
    occupancy_bonus: bool = False  # EPC's extra reward 10 - 2t/26 when every food is occupied
    noise_rate: float = 0.0  # sigma of the reward uncertainty
    truncation: float = 2.0  # theta of the reward uncertainty

    def __post_init__(self) -> None:
        check_int("env.n_agents", self.n_agents, 1)
        if self.n_foods is not None:
            check_int("env.n_foods", self.n_foods, 1)
        check_int("env.episode_length", self.episode_length, 1)
        if self.collision_penalty not in COLLISION_PENALTIES:
            raise ValueError(
                f"env.collision_penalty must be one of {COLLISION_PENALTIES}, got {self.collision_penalty!r}"
            )
        if not isinstance(self.occupancy_bonus, bool):
            raise ValueError(f"env.occupancy_bonus must be true or false, got {self.occupancy_bonus!r}")
        RewardNoise(self.noise_rate, self.truncation)  # validates both

    @property
    def foods(self) -> int:
        return self.n_agents if self.n_foods is None else self.n_foods

    @property
    def collision_reward(self) -> float:
        """Reward per contact for each agent of a colliding pair."""
        return (-6.0 if self.collision_penalty == "paper" else -3.0) / self.n_agents

    @property
    def obs_dim(self) -> int:
        return flat_obs_dim(self.n_agents, self.foods)

    def with_agents(self, n_agents: int) -> GameConfig:
        """The same game for another population size (L follows N unless fixed)."""
        return GameConfig(**{**self.__dict__, "n_agents": n_agents})


def check_int(name: str, value: object, minimum: int) -> None:
    """Raise ValueError naming ``name`` unless ``value`` is an integer (not a bool) >= ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
