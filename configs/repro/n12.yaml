# Reproduction, N = 12 rows of Table I and Table II (issue 10): stages 3 -> 6 -> 12, records in results/repro/.
# The paper's structure, reduced schedule: as configs/repro/n6.yaml (K = 3, T_m = 25 noisy, mu = 0.25,
# alpha = 3, theta = 2, top-2 for EPC, T_o = 1e4; the baselines train at N = 12 for the sum of the stages'
# episodes), with the paper's three stages.
# Differs from the paper:
# - stage_episodes: [12800, 3200, 3200] per individual, not the paper's [1e5, 5e4, 5e4]: n6.yaml's two stages
#   and a third of ~800 updates at N = 12. Sized from measured cost (2026-12-16, Xeon with AVX-512 + AMX, 2
#   cores, `python -m edpc_ray.bench learner --agents 3 6 12 --batch 256 --hidden 32 --dtypes bfloat16`: 22.2 /
#   9.2 / 3.3 updates/s at N = 3 / 6 / 12 on one thread, machine loaded): an N = 12 update costs ~2.8x an N = 6
#   one, so the third stage takes ~5 min for K = 3 on 2 cores and an EDPC run ~11 min; the column (4 algorithms
#   x 3 seeds, baselines 19,200 episodes at N = 12) ~80 min on a quiet machine.
# - learner: the learning test's settings (see n6.yaml); one update per 100 transitions.
# Table I's N = 12 rows at sigma = 3, then Table II at sigma = 3 (its EDPC row is Table I's EDPC record; the
# paper's Table II is at N = 12); existing records are skipped:
#   python -m edpc_ray.main sweep --config configs/repro/n12.yaml --grid algorithm=maddpg,r_maddpg,epc,edpc --grid env.noise_rate=3 --seeds 3
#   python -m edpc_ray.main sweep --config configs/repro/n12.yaml --grid algorithm=ra_epc,ra_epc_mutation,edpc --grid env.noise_rate=3 --seeds 3
#   python -m edpc_ray.main report --results results/repro
name: repro
results_dir: results
env:
  noise_rate: 3.0
curriculum:
  stage_agents: [3, 6, 12]
  stage_episodes: [12800, 3200, 3200]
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
