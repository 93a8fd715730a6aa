"""Reward-guided mutation on a stalled set: load a bench-learn checkpoint, rank its agents by true validation reward,
replace the K worst by copies of the best (Algorithm 2's operation on those agents), train on, score.

usage: python THIS.py SEED N IN.pt BUDGET MORE K [k=v ...]
  (BUDGET: the learning-rate schedule's budget the checkpoint trained under; MORE: updates to train after the copy)
"""

import sys

import torch

from edpc_ray.bench.learn import VALIDATION_SEED, parse_overrides, with_decay
from edpc_ray.config import IndividualConfig, LearnerConfig
from edpc_ray.envs.food_collection import GameConfig
from edpc_ray.individual import Individual

torch.set_num_threads(1)
seed, n, path = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
budget, more, k_worst = (int(x) for x in sys.argv[4:7])
over = parse_overrides(sys.argv[7:])
ind = Individual(GameConfig(n_agents=n, noise_rate=3.0), with_decay(LearnerConfig(**over), budget, over),
                 IndividualConfig(n_envs=32), seed=seed)  # fmt: skip
ind.restore(torch.load(path, weights_only=False))
rand = ind.validate(256, "true", "random", seed=VALIDATION_SEED).mean()
scr = ind.validate(256, "true", "scripted", seed=VALIDATION_SEED).mean()


def report(tag: str) -> torch.Tensor:
    per = ind.validate(256, "true", "learned", seed=VALIDATION_SEED)
    mode = ind.validate(256, "true", "mode", seed=VALIDATION_SEED).mean()
    noisy = ind.validate(25, "noisy")  # what EDPC's controller sees (T_m = 25, noisy rewards)
    print(f"{tag}: updates {ind.updates} per-agent true {[round(float(x), 1) for x in per]} fraction "
          f"{(per.mean() - rand) / (scr - rand):.2f} mode {(mode - rand) / (scr - rand):.2f}; T_m=25 noisy "
          f"per-agent {[round(float(x), 1) for x in noisy]}", flush=True)  # fmt: skip
    return torch.as_tensor(per)


order = report("before").argsort()
best = int(order[-1])
agents = [ind.agent_weights(k) for k in range(n)]
for worst in order[:k_worst].tolist():
    print(f"mutation: agent {worst} <- copy of agent {best}")
    agents[worst] = {name: t.clone() for name, t in agents[best].items()}
ind.load_agents(agents)
report("after the copy")
target = ind.updates + more
while ind.updates < target:
    ind.train(640)
    report("trained on")
