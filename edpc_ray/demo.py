"""``python -m edpc_ray.demo``: a few food-collection episodes with a reference policy, and a picture.

Plays ``--episodes`` games at once on the batched core with the scripted policy (steer to a greedily assigned
food) or uniform random actions, writes a PNG strip of game 0 (steps 0, 8, 16, 24; green agents, black foods,
orange = occupied, red = in contact) and prints one line of numbers.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from edpc_ray.envs.food_collection import FoodCollection, GameConfig, GameState, reward_terms
from edpc_ray.envs.render import draw_frame, frame_strip
from edpc_ray.policies import scripted_actions, uniform_actions
from edpc_ray.rollout import Episode, Policy
from edpc_ray.seeding import derive_seed, torch_generator

POLICIES = ("scripted", "random")
FRAME_STEPS = (0, 8, 16, 24)


def _frame(state: GameState) -> object:
    terms = reward_terms(state.agent_pos[0], state.food_pos[0])
    return draw_frame(
        state.agent_pos[0].numpy(),
        state.food_pos[0].numpy(),
        terms.occupied.numpy(),
        (terms.contacts > 0).numpy(),
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m edpc_ray.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--policy", choices=POLICIES, default="scripted")
    parser.add_argument("--agents", type=int, default=6, help="N (and N foods)")
    parser.add_argument("--episodes", type=int, default=8, help="games played at once")
    parser.add_argument("--noise-rate", type=float, default=1.0, help="sigma of the reward noise")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "edpc_ray_demo.png")
    args = parser.parse_args(argv)
    try:
        config = GameConfig(n_agents=args.agents, noise_rate=args.noise_rate)
        games = FoodCollection(config, args.episodes, seed=args.seed)
    except ValueError as err:
        parser.error(str(err))
    rng = torch_generator(derive_seed(args.seed, "demo_policy"))
    n, b = config.n_agents, games.batch_size
    policy: Policy = (lambda obs, state: scripted_actions(state)) if args.policy == "scripted" else (
        lambda obs, state: uniform_actions(b, n, rng, games.device))  # fmt: skip
    episode = Episode(games, policy, reset=False)  # the games as built: the strip starts from their state
    frames, start = [_frame(games.state)], time.perf_counter()
    states = [step.next_state for step in episode]
    playing = time.perf_counter() - start  # the policy's actions and the game steps
    occupied = collisions = 0.0
    for state in states:
        terms = reward_terms(state.agent_pos, state.food_pos)
        occupied += terms.occupied.sum().item() / b  # foods occupied per game, summed over steps
        collisions += terms.contacts.sum().item() / 2 / b  # colliding pairs per game, summed over steps
        if state.step in FRAME_STEPS:
            frames.append(_frame(state))
    import matplotlib.image  # only the demo needs it

    args.out.parent.mkdir(parents=True, exist_ok=True)
    matplotlib.image.imsave(args.out, frame_strip(frames))
    print(f"wrote {os.path.abspath(args.out)}")
    steps, mean_return = config.episode_length, episode.true_reward.mean().item()
    print(
        f"policy={args.policy} N={n} episodes={b}: mean true episode reward {mean_return:.3f} | "
        f"occupied foods {occupied / steps:.2f} of {config.foods} (mean per step) | "
        f"collisions {collisions:.2f} per episode (pair-steps) | env-steps/s {b * steps / playing:,.0f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
