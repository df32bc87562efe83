# The source study's scenario as its code ran it (SPEC §1-§3), rather than as its text
# describes it (thesis.yaml): the `cambridge` model variant (F01c = (F01/0.85)·G/(G + 1),
# renal threshold 14 mmol/L), a lagged sensor whose reading the metrics report, day 1's meals
# only, at most one forgotten bolus per episode, and the plain Gaussian reward with no
# penalty and no termination. Use it to compare with the study's reported numbers
# (docs/results/thesis-code-basal/).
name: thesis-code
duration_min: 2160            # 36 h, starting at 00:00
model: {variant: cambridge}   # what the study's code ran (SPEC §1, "Model variants")
patient:
  weight_kg: 70
  params: {}                  # optional overrides of model parameters by name, e.g. {S_IT: 4.0e-3}
meals:
  daily:                      # clock times from the start; day 1 only (repeat_daily: false)
    - {time: "08:00", carbs_g: 40}
    - {time: "12:00", carbs_g: 80}
    - {time: "18:00", carbs_g: 60}
    - {time: "22:00", carbs_g: 30}
  carbs_noise_g: 20           # each amount += U(-20, +20)
  time_shifts_min: [-30, 0, 30]   # one drawn per meal
  duration_min: 1             # minutes over which a meal is eaten
  repeat_daily: false         # the study's code ate day 1's meals only
bolus:
  carb_ratio_g_per_U: 30
  carb_error: 0.3             # estimate = true * (1 + U(-0.3, +0.3))
  skip_prob: 0.0
  skip_mode: per_episode      # with probability skip_prob, one bolus of the episode is skipped
sensor: {kind: lag, metrics_on: cgm}   # interstitial lag; the metrics read the sensor signal
pump: {max_basal_mU_min: 100}
control:
  step_min: 30
  bg_history_min: 30
  action_history: 4
  actions: [0, 1, 3]          # multiples of the patient's b*
  observe: {extras: []}       # the study's 34 values: 30 CGM readings, 4 basal rates
reward:
  kind: gaussian
  target_mgdl: 108
  sigma_mgdl: 30
  range_mgdl: [70, 180]
  penalty: null               # no out-of-range penalty
  terminate: never            # training episodes always run the full 36 h
  extreme_mgdl: [40, 400]     # used by terminate: extreme only
