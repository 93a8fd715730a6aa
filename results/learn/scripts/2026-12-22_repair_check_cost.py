"""What one idle-agent repair check costs against the 1,000 updates between checks (one thread, default learner).

usage: python THIS.py
"""

import time

import torch

from edpc_ray.config import IndividualConfig, LearnerConfig
from edpc_ray.envs.food_collection import GameConfig
from edpc_ray.individual import Individual

torch.set_num_threads(1)
for n in (3, 6, 12):
    ind = Individual(GameConfig(n_agents=n, noise_rate=3.0), LearnerConfig(), IndividualConfig(n_envs=32), seed=0)
    ind.train(32 * 12)  # past the warm-up
    start = time.perf_counter()
    report = ind.train(32 * 4)
    per_update = (time.perf_counter() - start) / report.updates
    start = time.perf_counter()
    ind.repair_idle(seed=1)
    check = time.perf_counter() - start
    share = 100 * check / (1000 * per_update)
    print(f"N={n}: one check {check:.2f} s, 1000 updates {1000 * per_update:.0f} s -> {share:.2f} %")
