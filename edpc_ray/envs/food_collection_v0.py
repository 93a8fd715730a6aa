"""``food_collection_v0``: the food-collection game for PettingZoo users (the implementation is ``pettingzoo_env``).

    from edpc_ray.envs import food_collection_v0

    env = food_collection_v0.parallel_env(n_agents=6, noise_rate=1.0, max_cycles=25, render_mode="rgb_array")
    aec = food_collection_v0.env(n_agents=6)  # AEC view, order-enforced; raw_env() without the wrapper

Options: GameConfig's fields (``n_agents``, ``n_foods``, ``episode_length`` or ``max_cycles``, ``noise_rate``,
``truncation``, ``collision_penalty``, ``occupancy_bonus``) or ``config=GameConfig(...)``, plus ``action_type``
("continuous" Box(0, 1, (5,)) or "discrete" Discrete(5)), ``render_mode`` (None, "human", "rgb_array"), ``seed``.
"""

from edpc_ray.envs.pettingzoo_env import env, parallel_env, raw_env

__all__ = ["env", "parallel_env", "raw_env"]
