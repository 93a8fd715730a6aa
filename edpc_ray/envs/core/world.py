"""The game's numbers (DESIGN.md "The game", from EPC's ``food_collect`` scenario and MPE's core)."""

from __future__ import annotations

WORLD_BOUND = 1.0  # positions clamped to [-1, 1]^2
DT = 0.1
DAMPING = 0.25
CONTACT_FORCE = 100.0  # MPE soft contact
CONTACT_MARGIN = 1e-3
AGENT_RADIUS = 0.05
AGENT_MASS = 1.0
AGENT_ACCEL = 4.0
MAX_SPEED = 4.0
FOOD_RADIUS = 0.03
AGENT_START = 1.0  # U(-1, 1)^2
FOOD_START = 0.9  # U(-0.9, 0.9)^2
OCCUPANCY_DIST = 0.08  # EPC food_collect: agent radius + food radius
COLLISION_DIST = 0.10  # two agent radii
EPISODE_LENGTH = 25
# Pairs farther apart than this feel no contact force: softplus(-(d - 0.1) / 1e-3) * 1e-3 is below 1e-60 there
# (exactly 0 in float32, which underflows past d = 0.204), so only closer pairs are evaluated.
CONTACT_CUTOFF = 0.25
