# Table I's N = 6 column at sigma = 3 (and Table II's N = 6 rows) with today's learner defaults: the greedy setting,
# epsilon-greedy exploration and the idle-agent repair (README, Learning), on configs/repro/n6.yaml's reduced
# schedule, so its records compare with results/repro/'s (made with MADDPG's own update) point by point: the same
# stages ([12800, 3200] episodes per individual, 3 -> 6), K = 3, T_m = 25 noisy, mu = 0.25, alpha = 3, theta = 2,
# EPC's top-2, T_o = 1e4, seeds 0-2; the baselines train at N = 6 for 16,000 episodes. Records in
# results/repro-greedy/ (existing ones are skipped: the same command resumes a partly filled table):
#   python -m edpc_ray.main sweep --config configs/repro/n6_greedy.yaml --grid algorithm=maddpg,r_maddpg,epc,edpc --seeds 3
#   python -m edpc_ray.main sweep --config configs/repro/n6_greedy.yaml --grid algorithm=ra_epc,ra_epc_mutation --seeds 3
#   python -m edpc_ray.main report --results results/repro-greedy
# The budget is short for this learner: ~3,200 updates at N = 3, about where it is half way from random to
# scripted when trained alone (bench learn: 50 % after 2,400-3,300 updates), and ~800 at N = 6.
# learner.dtype: auto, i.e. fp32 on a CPU.
name: repro-greedy
results_dir: results
env:
  noise_rate: 3.0
curriculum:
  stage_agents: [3, 6]
  stage_episodes: [12800, 3200]
learner:
  # the replay of every record (the default until 2026-12-24; no stage of this schedule fills it, so 2.5M runs the same)
  replay_capacity: 1000000
