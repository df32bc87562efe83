# Experiment 1 (SPEC §5): all eight agents and the basal baseline on the default scenario,
# three actions. Run with: apsim experiment scenarios/experiment1.yaml --jobs 2
name: experiment1
scenario: default               # the built-in default scenario (scenarios/default.yaml)
algorithms: [basal, oracle, dqn, ddqn, dueling, dueling-ddqn, per, noisy, categorical, rainbow]
seeds: [0, 1, 2]
steps: 100000
overrides:
  all: {}                      # hyperparameters for every learning algorithm
  per_algo: {}                 # e.g. {rainbow: {n_step: 3}}
evaluation: {episodes: 100, seed: 1000, skip_probs: [0.0]}
