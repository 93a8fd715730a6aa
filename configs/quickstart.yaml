# What `python -m edpc_ray.main train` runs with no --config: a real but short EDPC run (K = 3, 3 -> 6 agents,
# sigma = 3) on local Ray with the embedded sqlite MLflow store, sized to show learning in ~15 min on 2 cores:
# ~4,800 updates per individual at N = 3 (the default learner is half way from random to scripted after ~3,000),
# then the children of the best sets start at N = 6 where their parents left off (population invariance) and
# train ~800 updates more. Measured: see README, "Two commands".
name: quickstart
env:
  noise_rate: 3.0
curriculum:
  stage_agents: [3, 6]
  stage_episodes: [19200, 3200]
evolution:
  test_episodes: 500
