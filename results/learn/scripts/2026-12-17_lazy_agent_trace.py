"""When does an agent go lazy? Train one bench-learn individual from scratch (N agents, sigma 3, the learning-rate
schedule of BUDGET updates, as bench learn --updates BUDGET) and print, every 640 episodes, per agent: its true
validation reward (sampled policy), how often it ends an episode of the mode policy on a food and at a wall, and
its mean probability of 'no force' at the episode's end.

usage: python THIS.py SEED N UPDATES BUDGET [OUT.pt] [k=v ...]   (OUT.pt: the checkpoint at the end)
"""

import sys

import torch

from edpc_ray.bench.learn import VALIDATION_SEED, parse_overrides, with_decay
from edpc_ray.config import IndividualConfig, LearnerConfig
from edpc_ray.envs.food_collection import FoodCollection, GameConfig
from edpc_ray.individual import Individual

torch.set_num_threads(1)
seed, n, updates, budget = (int(x) for x in sys.argv[1:5])
rest = sys.argv[5:]
out = rest.pop(0) if rest and rest[0].endswith(".pt") else None
over = parse_overrides(rest)
ind = Individual(GameConfig(n_agents=n, noise_rate=3.0), with_decay(LearnerConfig(**over), budget, over),
                 IndividualConfig(n_envs=32), seed=seed)  # fmt: skip
rand = ind.validate(256, "true", "random", seed=VALIDATION_SEED).mean()
scr = ind.validate(256, "true", "scripted", seed=VALIDATION_SEED).mean()


def end_state() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    games = FoodCollection(ind.game, 256, seed=VALIDATION_SEED, device=ind.device, check=False)
    obs = games.reset()
    for _ in range(games.config.episode_length):
        obs = games.step(ind.learner.mode_actions(obs)).obs
    st = games.state
    on = (torch.cdist(st.agent_pos, st.food_pos) < 0.08).any(2).float().mean(0)
    wall = (st.agent_pos.abs() > 0.98).any(-1).float().mean(0)
    with torch.no_grad():
        noop = torch.softmax(ind.learner.policy(obs, ind.learner.owner_agents).float(), -1)[..., 0].mean(1)
    return on, wall, noop


def fmt(x: torch.Tensor | list[float], digits: int = 2) -> str:
    return " ".join(f"{float(v):.{digits}f}" for v in x)


while ind.updates < updates:
    ind.train(640)
    per = ind.validate(256, "true", "learned", seed=VALIDATION_SEED)
    on, wall, noop = end_state()
    print(f"{ind.updates:>6} fraction {(per.mean() - rand) / (scr - rand):.2f} | per-agent reward {fmt(per, 1)} | "
          f"ends on a food {fmt(on)} | at a wall {fmt(wall)} | p(no force) {fmt(noop)}", flush=True)  # fmt: skip
if out:
    torch.save(ind.checkpoint(), out)
