# MADDPG baseline: MLP networks, no curriculum: 12 agents trained directly for the sum of the stages' episodes.
# Layer it on the paper's settings: --config configs/paper.yaml --set algorithm=maddpg is the same run.
name: paper
algorithm: maddpg
env:
  noise_rate: 1.0
