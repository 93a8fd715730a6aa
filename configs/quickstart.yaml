# What `python -m edpc_ray.main train` runs with no --config: a real but short EDPC run (K = 3, 3 -> 6 agents,
# sigma = 3) on local Ray with the embedded sqlite MLflow store, sized to show learning in <= 8 min on 2 cores:
# ~3,200 updates per individual at N = 3 (the learner's takeoff is at ~1,500), then the children of the best
# sets start at N = 6 where their parents left off (population invariance) and train ~400 updates more.
# Measured: see README, "Two commands".
name: quickstart
env:
  noise_rate: 3.0
curriculum:
  stage_agents: [3, 6]
  stage_episodes: [12800, 1600]
evolution:
  test_episodes: 500
