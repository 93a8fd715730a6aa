# EDPC (Table I and the last row of Table II): RA-MADDPG + reward-proportionate selection + reward-guided mutation.
# mu = 0.25, T_m = 25, alpha = 3, T_o = 1e4, theta = 2. Choose sigma per run: --set env.noise_rate=3
name: paper
algorithm: edpc
seed: 0
env:
  noise_rate: 1.0
  truncation: 2.0
curriculum:
  stage_agents: [3, 6, 12]
  stage_episodes: [100000, 50000, 50000]
evolution:
  top_n: 2
  mutation_prob: 0.25
  validation_episodes: 25
  selection_alpha: 3.0
  test_episodes: 10000
