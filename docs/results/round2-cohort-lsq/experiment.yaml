# Round 2's experiment 4, as it was run (scenarios/experiment4.yaml of round 2), on the frozen
# round-2 cohort30-split scenario (scenario.yaml: least-squares carb ratios, the fixed day).
# Its trainings (train/) are reused, never retrained:
#
#     apsim experiment docs/results/round2-cohort-lsq/experiment.yaml \
#         --out docs/results/round2-cohort-lsq --jobs 2
#
# evaluates every committed model.pt again on the 10 held-out patients and rebuilds the report
# in report/ with round 3's statistics and stress suite left out (round 2 had none).
name: experiment4
scenario: scenario.yaml
algorithms: [basal, oracle, dqn, ddqn, dueling, dueling-ddqn, per, noisy, categorical, rainbow]
seeds: [0, 1, 2]
steps: 100000
overrides:
  all: {}
  per_algo: {oracle: {cost: gaussian-safe}}   # round 2 ran the oracle with this cost (now tir-safe by default)
evaluation:
  episodes: 100                # per held-out patient
  seed: 1000
  skip_probs: [0.0]
  patients: test               # the held-out patients; training uses the split's train list
  bg_episodes: 5               # bg.csv keeps each patient's first 5 episodes (every other file uses all)
  stress: []                   # round 2 had no stress suite
