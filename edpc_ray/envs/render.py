"""Numpy drawing of one food-collection game: agents, foods, and which foods are occupied.

The drawing is numpy only; ``HumanWindow`` (the PettingZoo "human" render mode) shows the frames with pygame,
imported only when a window is opened (``pip install edpc_ray[render]``; headless: ``SDL_VIDEODRIVER=dummy``).

Colours follow the paper's Fig. 2: agents are green discs, foods black crosses. An occupied food is drawn in
orange with a ring at the occupancy radius; agents in contact with another agent are drawn red.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from edpc_ray.envs.food_collection import AGENT_RADIUS, FOOD_RADIUS, OCCUPANCY_DIST, WORLD_BOUND

BACKGROUND = (255, 255, 255)
BORDER = (120, 120, 120)
AGENT = (60, 170, 60)
AGENT_IN_CONTACT = (210, 50, 50)
FOOD = (20, 20, 20)
FOOD_OCCUPIED = (240, 140, 0)


def draw_frame(
    agent_pos: np.ndarray,
    food_pos: np.ndarray,
    occupied: np.ndarray,
    in_contact: np.ndarray | None = None,
    size: int = 400,
) -> np.ndarray:
    """An RGB image [size, size, 3] uint8 of the world [-1, 1]^2 (y up).

    Args:
        agent_pos: Shape (N, 2). food_pos: Shape (L, 2). occupied: Shape (L,) bool.
        in_contact: Shape (N,) bool, agents touching another agent (drawn red); None: none.
    """
    if size < 16:
        raise ValueError(f"size must be >= 16 pixels, got {size}")
    agent_pos, food_pos = np.asarray(agent_pos, np.float64), np.asarray(food_pos, np.float64)
    occupied = np.asarray(occupied, bool)
    in_contact = np.zeros(len(agent_pos), bool) if in_contact is None else np.asarray(in_contact, bool)
    scale = size / (2 * WORLD_BOUND)  # pixels per world unit
    centres = (np.arange(size) + 0.5) / scale - WORLD_BOUND
    x, y = centres[None, None, :], -centres[None, :, None]  # [1, H, W] world coordinates of pixel centres
    image = np.empty((size, size, 3), np.uint8)
    image[:] = BACKGROUND
    edge = max(1, size // 200)
    image[:edge], image[-edge:], image[:, :edge], image[:, -edge:] = BORDER, BORDER, BORDER, BORDER

    def offsets(pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return x - pos[:, 0, None, None], y - pos[:, 1, None, None]  # [K, H, W] each

    fx, fy = offsets(food_pos)
    line = 1.5 / scale
    half = max(FOOD_RADIUS, 4 / scale)
    cross = (np.abs(np.abs(fx) - np.abs(fy)) < line) & (np.maximum(np.abs(fx), np.abs(fy)) < half)
    ring = np.abs(np.hypot(fx, fy) - OCCUPANCY_DIST) < line / 1.5
    image[(cross | ring)[occupied].any(0)] = FOOD_OCCUPIED
    image[cross[~occupied].any(0)] = FOOD

    ax, ay = offsets(agent_pos)
    disc = np.hypot(ax, ay) < max(AGENT_RADIUS, 2 / scale)
    image[disc[~in_contact].any(0)] = AGENT
    image[disc[in_contact].any(0)] = AGENT_IN_CONTACT
    return image


def frame_strip(frames: list[np.ndarray], gap: int = 4) -> np.ndarray:
    """Frames [H, W, 3] side by side with a white gap, for a one-file picture of an episode."""
    if not frames:
        raise ValueError("frame_strip needs at least one frame")
    height = frames[0].shape[0]
    spacer = np.full((height, gap, 3), 255, np.uint8)
    parts: list[np.ndarray] = []
    for frame in frames:
        parts += [frame, spacer]
    return np.concatenate(parts[:-1], axis=1)


class HumanWindow:
    """A pygame window that shows RGB frames at a given rate (as mpe2's "human" mode)."""

    def __init__(self, width: int, height: int, title: str) -> None:
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        try:
            import pygame
        except ImportError as err:
            raise ImportError(
                'render_mode="human" needs pygame: pip install "edpc_ray[render]" (or use render_mode="rgb_array")'
            ) from err
        self._pygame: Any = pygame
        pygame.display.init()
        try:
            self.screen = pygame.display.set_mode((width, height))
        except pygame.error as err:
            pygame.display.quit()
            raise RuntimeError(
                f"render_mode='human' could not open a window ({err}); without a display use "
                "render_mode='rgb_array', or SDL_VIDEODRIVER=dummy for a window that shows nothing"
            ) from err
        pygame.display.set_caption(title)
        self.clock = pygame.time.Clock()

    def show(self, frame: np.ndarray, fps: float) -> None:
        """Draw frame [H, W, 3] uint8 and wait so that frames come at most ``fps`` per second."""
        pygame = self._pygame
        pygame.surfarray.blit_array(self.screen, np.ascontiguousarray(frame.transpose(1, 0, 2)))
        pygame.event.pump()  # keeps the window responsive
        pygame.display.flip()
        self.clock.tick(fps)

    def close(self) -> None:
        self._pygame.display.quit()
