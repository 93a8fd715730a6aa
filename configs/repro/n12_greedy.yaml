# Table I's N = 12 column at sigma = 3 with today's learner defaults: configs/repro/n6_greedy.yaml's learner (the
# greedy setting, epsilon-greedy exploration and the idle-agent repair: README, Learning) on configs/repro/n12.yaml's
# reduced schedule, so its records compare with results/repro/'s N = 12 ones (made with MADDPG's own update) point by
# point: the same stages ([12800, 3200, 3200] episodes per individual, 3 -> 6 -> 12), K = 3, T_m = 25 noisy,
# mu = 0.25, alpha = 3, theta = 2, EPC's top-2, T_o = 1e4, seeds 0-2; the baselines train at N = 12 for 19,200
# episodes. Records in results/repro-greedy/ beside the N = 6 ones (existing ones are skipped: the same command
# resumes a partly filled table). EDPC first, then EPC on its own update (as the N = 6 columns), then the baselines:
#   python -m edpc_ray.main sweep --config configs/repro/n12_greedy.yaml --grid algorithm=edpc --seeds 3
#   python -m edpc_ray.main sweep --config configs/repro/n12.yaml --set name=repro-maddpg-update --grid algorithm=epc --seeds 3
#   python -m edpc_ray.main sweep --config configs/repro/n12_greedy.yaml --grid algorithm=maddpg,r_maddpg,epc --seeds 3
#   python -m edpc_ray.main report --results results/repro-greedy
# learner.dtype: auto, i.e. fp32 on a CPU.
name: repro-greedy
results_dir: results
env:
  noise_rate: 3.0
curriculum:
  stage_agents: [3, 6, 12]
  stage_episodes: [12800, 3200, 3200]
learner:
  # as n6_greedy.yaml (its records' replay); no stage of this schedule fills it (at most 320,000 transitions), and it
  # asks the start-up memory check for 0.72 GiB per N = 12 individual instead of the default's 1.8
  replay_capacity: 1000000
