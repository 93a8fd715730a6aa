# Table II 'Baseline (EPC)': RA-MADDPG with EPC's curriculum (top-2 parents), no diversity methods.
# Layer it on the paper's settings: --config configs/paper.yaml --set algorithm=ra_epc is the same run.
name: paper
algorithm: ra_epc
env:
  noise_rate: 1.0
