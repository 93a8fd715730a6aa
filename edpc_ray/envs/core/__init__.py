"""The batched food-collection game core, in layers (each imports only those above it):

- ``world``: the game's numbers; ``config``: GameConfig (the ``env`` options);
- ``geometry``: pairwise relative positions and distances, once per step (the speed tricks live here);
- ``physics``: MPE's soft contact and integration; ``rewards``: occupancy, collision and distance terms;
- ``engine``: GameState, reset, observe, and FoodCollection (B games in lockstep with reward noise).

The observation types the networks read are in ``edpc_ray.envs.obs``; ``edpc_ray.envs.food_collection``
re-exports the public names of all of these; ``edpc_ray.envs.reference`` is the plain step they are tested against.
"""
