# Table II '+Reward-guided mutation': RA-MADDPG, top-2 parents, with reward-guided mutation.
# Layer it on the paper's settings: --config configs/paper.yaml --set algorithm=ra_epc_mutation is the same run.
name: paper
algorithm: ra_epc_mutation
env:
  noise_rate: 1.0
