# Reproduction, N = 6 rows of Table I (issue 10): stages 3 -> 6, records in results/repro/ (report --results).
# The paper's structure, reduced schedule. As the paper (section V-B): K = 3, T_m = 25 validation episodes
# (noisy rewards), mu = 0.25, alpha = 3, theta = 2, EPC's top-2 parents, T_o = 1e4 noise-free test episodes (all
# code defaults); sigma in {1, 2, 3, 6} per run; the baselines (MADDPG, R-MADDPG: one system per seed, K = 1)
# train at N = 6 for the sum of the stages' episodes, as the paper gives them the curriculum's total.
# Differs from the paper:
# - stages 3 -> 6 instead of 3 -> 6 -> 12: the paper reads its N = 6 row off a 6-agent system; we train that
#   system as its own run (the issue: "N = 6 rows come from 3 -> 6 runs").
# - stage_episodes: [12800, 3200] per individual, not the paper's [1e5, 5e4]: ~3,200 updates at N = 3 (past the
#   learner's takeoff at ~1,500) and ~800 at N = 6; sized from the bare `train` as it was then (configs/
#   quickstart.yaml had the same stage 1 and half this stage 2: 5 min 13 s for K = 3 on 2 cores, 2026-12-16, Xeon
#   with AVX-512 + AMX), so that
#   one sigma (4 algorithms x 3 seeds) takes about an hour on 2 cores. The baselines train 16,000 episodes at N = 6.
# - learner: the learning test's settings (tests/test_learning.py: hidden 32, batch 256, 2,048-transition
#   warm-up, lr actor 3e-3 / nature 1e-2), which learn within this budget; the paper does not give them. They are
#   the code's defaults since 2026-12-16 (before: hidden 64, batch 1024, 25,600-transition warm-up, which would
#   spend the reduced stages warming up); pinned here, with gamma and the entity keys, so the records stay reproducible.
# - one update of all agents per 100 collected transitions (the paper: "updated every 10^3 episode").
# Fill Table I's N = 6 rows for one sigma (here 3), then all four; existing records are skipped, so the same
# command resumes a partly filled table on any machine (run from the repository root; commit results/repro/):
#   python -m edpc_ray.main sweep --config configs/repro/n6.yaml --grid algorithm=maddpg,r_maddpg,epc,edpc --grid env.noise_rate=3 --seeds 3
#   python -m edpc_ray.main sweep --config configs/repro/n6.yaml --grid algorithm=maddpg,r_maddpg,epc,edpc --grid env.noise_rate=1,2,3,6 --seeds 3
#   python -m edpc_ray.main report --results results/repro
name: repro
results_dir: results
env:
  noise_rate: 3.0
curriculum:
  stage_agents: [3, 6]
  stage_episodes: [12800, 3200]
learner:
  hidden: 32
  batch_size: 256
  warmup_transitions: 2048
  lr_actor: 3.0e-3
  lr_nature: 1.0e-2
  # dtype: every record was made with `auto` on the AMX Xeon, which then picked bf16; `auto` is fp32 on every CPU
  # since 2026-12-24 (README, Learning), so a rerun trains in fp32 unless given --set learner.dtype=bfloat16
  # (fast only on a CPU with AMX or avx512_bf16; emulated, ~100x slower, elsewhere)
  # the learner every record in results/repro/ was made with (the defaults have changed since: README, Learning)
  gamma: 0.95
  food_relations: false
  entity_embed: 0
  # MADDPG's actor and critic target, and the critic's embedding flag (the defaults until 2026-12-19)
  actor_gradient: gumbel
  bootstrap: policy
  entity_embed_critic: true
  # MADDPG's exploration, Gumbel noise alone (the default until 2026-12-22)
  exploration_epsilon: 0.0
  # no idle agent copied within a set (the default until 2026-12-22)
  idle_repair_every: 0
  # the replay of every record (the default until 2026-12-24; no stage of this schedule fills it, so 2.5M runs the same)
  replay_capacity: 1000000
