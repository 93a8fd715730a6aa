# R-MADDPG baseline: MLP networks + nature actor, no curriculum (12 agents, sum of the episodes).
# Layer it on the paper's settings: --config configs/paper.yaml --set algorithm=r_maddpg is the same run.
name: paper
algorithm: r_maddpg
env:
  noise_rate: 1.0
