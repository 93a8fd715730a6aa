# The paper's settings (section V-B), which are the code's defaults: EDPC, K = 3; stages 3 -> 6 -> 12 agents with
# 1e5, 5e4, 5e4 episodes; mu = 0.25, T_m = 25, alpha = 3, T_o = 1e4, theta = 2. This file holds only what differs.
# The paper gives no learner hyperparameters: the learner runs at the code's defaults (LearnerConfig; README,
# "Learning"), hidden 32 and batch 256 since 2026-12-16 (the public MADDPG code's 64 and 1024 before), the greedy
# setting (entity relations and a policy embedding, gamma 0.9, greedy critic target and actor) since 2026-12-19,
# epsilon-greedy exploration (0.1) and the idle-agent repair (every 1000 updates) since 2026-12-22, a replay of
# 2.5M transitions, which holds stage 1 whole (1e5 episodes x 25 steps), since 2026-12-24.
# Choose sigma per run: --set env.noise_rate=3; another algorithm: --set algorithm=epc (or configs/epc.yaml).
name: paper
env:
  noise_rate: 1.0
