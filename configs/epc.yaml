# EPC baseline: attention MADDPG + EPC's curriculum (top-2 parents, no mutation).
# Layer it on the paper's settings: --config configs/paper.yaml --set algorithm=epc is the same run.
name: paper
algorithm: epc
env:
  noise_rate: 1.0
