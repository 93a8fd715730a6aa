"""Batched food-collection game (EPC's ``food_collect`` scenario) as torch tensors: the public names in one place.

B games x N agents x L foods advance in lockstep on any device; the game core (``edpc_ray.envs.core``) is the
single source of truth for the dynamics, rewards and observations (the PettingZoo view, replay and learner call
it). Numbers follow DESIGN.md "The game"; where the paper's text and EPC's code differ the paper is the default,
EPC an option. Shapes: ``agent_pos``/``agent_vel`` [B, N, 2], ``food_pos`` [B, L, 2], actions [B, N, 5],
rewards [B, N].

Where each name lives: observation types in ``edpc_ray.envs.obs``; numbers in ``core.world``; GameConfig in
``core.config``; contact and integration in ``core.physics``; reward terms in ``core.rewards``; state, reset,
step and observations in ``core.engine``. ``edpc_ray.envs.reference`` is a plain, slow step the core is tested
against bit for bit.
"""

from __future__ import annotations

from edpc_ray.envs.core.config import COLLISION_PENALTIES, GameConfig
from edpc_ray.envs.core.engine import (
    FoodCollection,
    GameState,
    StepOutput,
    check_actions,
    observe,
    other_agent_index,
    reset_state,
)
from edpc_ray.envs.core.geometry import exact_cdist as _cdist
from edpc_ray.envs.core.physics import action_force, contact_forces, physics_step
from edpc_ray.envs.core.rewards import RewardTerms, reward_terms, rewards
from edpc_ray.envs.core.world import (
    AGENT_ACCEL,
    AGENT_MASS,
    AGENT_RADIUS,
    AGENT_START,
    COLLISION_DIST,
    CONTACT_CUTOFF,
    CONTACT_FORCE,
    CONTACT_MARGIN,
    DAMPING,
    DT,
    EPISODE_LENGTH,
    FOOD_RADIUS,
    FOOD_START,
    MAX_SPEED,
    OCCUPANCY_DIST,
    WORLD_BOUND,
)
from edpc_ray.envs.obs import (
    FOOD_DIM,
    N_ACTIONS,
    OTHER_DIM,
    SELF_DIM,
    EntityObs,
    flat_obs_dim,
    flatten_obs,
    unflatten_obs,
)

__all__ = [
    "AGENT_ACCEL",
    "AGENT_MASS",
    "AGENT_RADIUS",
    "AGENT_START",
    "COLLISION_DIST",
    "COLLISION_PENALTIES",
    "CONTACT_CUTOFF",
    "CONTACT_FORCE",
    "CONTACT_MARGIN",
    "DAMPING",
    "DT",
    "EPISODE_LENGTH",
    "FOOD_DIM",
    "FOOD_RADIUS",
    "FOOD_START",
    "MAX_SPEED",
    "N_ACTIONS",
    "OCCUPANCY_DIST",
    "OTHER_DIM",
    "SELF_DIM",
    "WORLD_BOUND",
    "EntityObs",
    "FoodCollection",
    "GameConfig",
    "GameState",
    "RewardTerms",
    "StepOutput",
    "_cdist",
    "action_force",
    "check_actions",
    "contact_forces",
    "flat_obs_dim",
    "flatten_obs",
    "observe",
    "other_agent_index",
    "physics_step",
    "reset_state",
    "reward_terms",
    "rewards",
    "unflatten_obs",
]
