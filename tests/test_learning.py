"""Learning tests: RA-MADDPG agents beat the random policy by a clear margin on a small CPU budget.

Settings (N = 3, L = 3, one thread): hidden 32, batch 256, one update of all agents per 100 collected
transitions after a 2,048-transition warm-up, 32 parallel games, lr actor 3e-3 / critic 1e-2 / nature 1e-2,
the critic's target reward from the online nature actor (eq. 11), other learner settings at their defaults
(gamma 0.95, tau 0.01, lambda 1, clip 0.5). Training stops as soon as a 128-episode validation passes
random + 30 (past the takeoff, so that the final 256-episode validation is not read at the edge of the bar), or
after the episode budget; the budget is in episodes, not seconds, so the same seed gives the same run.
The two noise rates train at once in two worker processes of one thread each, so on 2 cores the pair takes
the time of one.

Measured on the 2-core development machine (one thread; CPU seconds of the test process): over seeds 1-4 a
128-episode validation first passed random + 20 after 1,100-1,900 updates (59-106 s) at sigma = 0 and after
1,100-1,740 updates (61-98 s) at sigma = 3. The tests (seed 1) stop at random + 30: sigma = 0 went from -13.6 to
+20.8 (256 validation episodes) in 1,580 updates, 82 s; sigma = 3 from -13.6 to +21.2 in 1,740 updates, 90 s.
With bf16 autocast (what ``dtype="auto"`` picked on a CPU with avx512_bf16/AMX until 2026-12-24; fp32 on every CPU
since), seed 1 on the AVX-512 + AMX machine
(2026-12-16): sigma = 0 passed random + 30 after 1,420 updates (69 CPU s), sigma = 3 after 1,580 (79 CPU s).
The budget of 12,800 episodes (3,180 updates, ~170 s) leaves room for a slower seed. The default lr_actor 1e-3
learned too, ~400 updates later (sigma = 3, one seed); lr_nature 1e-3 with the Polyak-lagged Nat' in the critic target
(``nature_reward="target"``) had not taken off after ~1,000 updates.

Margin: the random policy (uniform Box(0, 1) actions) scores about -14 per agent per episode at N = 3, with a
per-episode std of ~8 (mean over the 3 agents) and a std of ~0.65 between 256-episode means; an untrained
policy scores about the same (-13). The bar is random + 20 (about +6, i.e. agents that reliably move to and
sit on foods part of the time): 30 standard deviations of random's 256-episode mean, so a policy that has
not learned cannot pass it by chance. The scripted heuristic (greedy assignment + damped steering) scores
about +107 and is printed for reference only.
"""

from __future__ import annotations

import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor

import pytest

from edpc_ray.config import MADDPG_UPDATE, IndividualConfig, LearnerConfig
from edpc_ray.envs.food_collection import GameConfig
from edpc_ray.individual import Individual

LEARNER = LearnerConfig(
    variant="ra_maddpg", hidden=32, batch_size=256, update_every=100, warmup_transitions=2048,
    lr_actor=3e-3, lr_critic=1e-2, lr_nature=1e-2, nature_reward="online",
    **MADDPG_UPDATE,  # the update measured below (the defaults then), not today's defaults
)  # fmt: skip
N_ENVS = 32
MARGIN = 20.0  # over the random policy's mean true episode reward per agent (see the module docstring)
STOP_MARGIN = 30.0  # training stops once a validation passes random + this (past the takeoff, not at the bar)
MAX_EPISODES = 12_800  # 3,180 updates
CHUNK_EPISODES = 640  # train this much between validations
VALIDATION_EPISODES = 128
FINAL_EPISODES = 256


def learn(sigma: float, seed: int, learner: LearnerConfig = LEARNER, n_agents: int = 3) -> dict[str, float]:
    """Train until validation (true reward) beats random + STOP_MARGIN or the budget is spent; final numbers."""
    ind = Individual(GameConfig(n_agents=n_agents, noise_rate=sigma), learner, IndividualConfig(n_envs=N_ENVS),
                     seed=seed)  # fmt: skip
    random = float(ind.validate(FINAL_EPISODES, rewards="true", policy="random").mean())
    scripted = float(ind.validate(FINAL_EPISODES, rewards="true", policy="scripted").mean())
    before = float(ind.validate(FINAL_EPISODES, rewards="true").mean())
    start = time.process_time()
    while ind.episodes_done < MAX_EPISODES:
        ind.train(CHUNK_EPISODES)
        if ind.validate(VALIDATION_EPISODES, rewards="true").mean() > random + STOP_MARGIN:
            break
    after = float(ind.validate(FINAL_EPISODES, rewards="true").mean())
    result = {"random": random, "scripted": scripted, "before": before, "after": after,
              "updates": ind.updates, "episodes": ind.episodes_done, "cpu_s": time.process_time() - start}  # fmt: skip
    return result


SIGMAS = (0.0, 3.0)


def _learn_one_thread(sigma: float, seed: int) -> dict[str, float]:
    """``learn`` in a worker process with one torch thread, as in the individual actors."""
    import torch

    torch.set_num_threads(1)
    return learn(sigma, seed)


@pytest.fixture(scope="module")
def learned() -> dict[float, dict[str, float]]:
    """Both noise rates trained at once, one process each (the two runs are independent and single-threaded, so on
    2 cores the pair takes the time of one)."""
    context = multiprocessing.get_context("spawn")  # no fork of a process that has imported torch
    with ProcessPoolExecutor(max_workers=len(SIGMAS), mp_context=context) as pool:
        futures = {sigma: pool.submit(_learn_one_thread, sigma, 1) for sigma in SIGMAS}
        results = {sigma: future.result() for sigma, future in futures.items()}
    for sigma, result in results.items():
        print(f"sigma={sigma} seed=1: " + ", ".join(f"{k} {v:.1f}" for k, v in result.items()))
    return results


@pytest.mark.slow
@pytest.mark.parametrize("sigma", SIGMAS)
def test_ra_maddpg_beats_random(sigma: float, learned: dict[float, dict[str, float]]) -> None:
    result = learned[sigma]
    assert result["after"] > result["random"] + MARGIN, result
