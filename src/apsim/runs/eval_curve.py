"""The greedy evaluation curve of a training run (``eval_curve.csv``).

Training returns are not comparable across rewards (a −1000 penalty and a bounded reward
give returns on different scales), so every ``eval_every`` env steps the learner is also run
greedily on a few fixed evaluation episodes, judged on the metrics evaluation uses
(SPEC §6): per-episode TIR 70-180 and TBR < 70 [%] and level-2 hypoglycaemia events.

The episodes are the same for every run, seed and step: episode k draws from
``SeedSequence([EVAL_CURVE_TAG, k, EVAL_CURVE_TAG])``, a stream of its own that collides with
neither evaluation seeds (``[seed, k]``) nor training streams. They run in evaluation mode
(full length, no termination) on the training scenario, and they touch none of the
learner's random streams, so a run's results are the same with or without the curve.
"""

from __future__ import annotations

import numpy as np

from apsim import metrics
from apsim.envs.guards import GuardRegistry
from apsim.envs.rewards import RewardRegistry
from apsim.policy import EVAL_CURVE_COLUMNS, Policy
from apsim.runs.evaluation import evaluate_policy
from apsim.scenario.models import Scenario

__all__ = ["EVAL_CURVE_COLUMNS", "EVAL_EVERY", "EVAL_EPISODES", "eval_curve_rngs", "eval_curve_rows"]

#: Seed tag of the evaluation-curve episodes ("CURV" in ASCII).
EVAL_CURVE_TAG = 0x43555256
#: Defaults: env steps between evaluations, and episodes per evaluation.
EVAL_EVERY, EVAL_EPISODES = 10_000, 5


def eval_curve_rngs(episodes: int) -> list[np.random.Generator]:
    """The generators of the evaluation-curve episodes 0 .. episodes − 1."""
    return [np.random.Generator(np.random.PCG64(np.random.SeedSequence([EVAL_CURVE_TAG, k, EVAL_CURVE_TAG])))
            for k in range(episodes)]


def eval_curve_rows(policy: Policy, scenario: Scenario, step: int, episodes: int = EVAL_EPISODES,
                    rewards: RewardRegistry | None = None, guards: GuardRegistry | None = None) -> list[list]:
    """The ``eval_curve.csv`` rows of one greedy evaluation of ``policy`` at ``step`` (on the
    guarded system when the scenario has a guard)."""
    # With a cohort, episode k runs training patient k (cycling): the held-out patients stay unseen.
    patients = "test" if scenario.patients is None else [
        scenario.patients.train[k % len(scenario.patients.train)] for k in range(episodes)]
    result = evaluate_policy(policy, scenario, episodes, rewards=rewards, rngs=eval_curve_rngs(episodes),
                             guards=guards, patients=patients)
    glucose = result.trajectory["cgm_mgdl" if scenario.sensor.metrics_on == "cgm" else "bg_mgdl"]
    tir = metrics.time_in_range(glucose, metrics.RANGE_LOW, metrics.RANGE_HIGH)
    tbr = metrics.time_below(glucose, metrics.RANGE_LOW)
    events = metrics.hypo_events(glucose, 54.0)
    return [[step, k, float(tir[k]), float(tbr[k]), int(events[k])] for k in range(episodes)]
