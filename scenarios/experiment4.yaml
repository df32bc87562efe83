# Experiment 4 (issue 13): train on some patients, judge on others. basal, the clairvoyant
# oracle and the eight presets on the 30-patient cohort (cohort30.yaml): every training
# episode runs one of the 20 training patients (p00-p19), drawn per episode, and every
# agent is judged on the 10 held-out patients (p20-p29), 100 paired episodes each.
# Run with: apsim experiment scenarios/experiment4.yaml --jobs 2
name: experiment4
scenario: cohort30-split.yaml
algorithms: [basal, oracle, dqn, ddqn, dueling, dueling-ddqn, per, noisy, categorical, rainbow]
# 5 seeds × 10 held-out patients (issue 25): the per-patient rows need the episodes more than
# the seeds, and the report's intervals resample both; 5 seeds of a preset train as one group,
# about 1.7× the wall time of 3 (docs/performance.md). Round 2 ran 3 seeds on the
# least-squares cohort (docs/results/round2-cohort-lsq/).
seeds: [0, 1, 2, 3, 4]
steps: 100000
overrides:
  all: {}
  per_algo: {}
evaluation:
  episodes: 100                # per held-out patient
  seed: 1000
  skip_probs: [0.0]
  patients: test               # the held-out patients; training uses the split's train list
  bg_episodes: 5               # bg.csv keeps each patient's first 5 episodes (every other file uses all)
