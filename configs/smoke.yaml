# A tiny two-stage EDPC run (3 -> 6 agents, seconds per stage) for tests and for trying the pipeline.
name: smoke
progress_every_s: 0
env:
  noise_rate: 3.0
curriculum:
  stage_agents: [3, 6]
  stage_episodes: [64, 32]
individual:
  n_envs: 16
learner:
  hidden: 16
  batch_size: 64
  warmup_transitions: 256
  replay_capacity: 20000
evolution:
  validation_episodes: 8
  test_episodes: 32
