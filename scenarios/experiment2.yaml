# Experiment 2 (SPEC §5): the expanded action space A2 = {0, b*/2, b*, 2b*, 3b*} and batch 512.
name: experiment2
scenario: default-5actions.yaml
algorithms: [basal, oracle, dqn, ddqn, dueling, dueling-ddqn, per, noisy, categorical, rainbow]
seeds: [0, 1, 2]
steps: 100000
overrides:
  all: {batch_size: 512}
  per_algo: {}
evaluation: {episodes: 100, seed: 1000, skip_probs: [0.0]}
