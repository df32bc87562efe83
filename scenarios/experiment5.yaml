# Experiment 5 (issue 26): apsim's agents on the field's common ground, simglucose's adults on
# the UVA/Padova model (scenarios/simglucose-adults.yaml). basal, the clairvoyant oracle and
# four presets, each trained on 7 adults (adult#001-adult#007, one drawn per training
# episode) and judged on the 3 held out (adult#008-adult#010), 100 paired episodes each,
# nominal and under the whole stress suite.
# Run with: apsim experiment scenarios/experiment5.yaml --jobs 2
name: experiment5
scenario: simglucose-adults.yaml
algorithms: [basal, oracle, dqn, ddqn, per, rainbow]
seeds: [0, 1, 2, 3, 4]         # 5 training seeds: 3 held-out patients give few rows per seed
steps: 100000
overrides:
  all: {}
  per_algo: {}
evaluation:
  episodes: 100                # per held-out patient
  seed: 1000
  skip_probs: [0.0]
  patients: test               # the held-out adults; training uses the split's train list
  bg_episodes: 5               # bg.csv keeps each patient's first 5 episodes (every other file uses all)
  # stress: the whole suite (the default), at the first skip probability
