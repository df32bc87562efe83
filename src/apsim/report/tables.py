"""The comparison table (mean ± SD across seeds), the paired comparison against basal and
the per-patient table.

Rows are grouped by scenario first (for an experiment with arms, the arm; see
:attr:`~apsim.report.collect.EvaluationRun.scenario`), so runs of different scenarios are
never pooled. Within a scenario: the reference rows first (every ``basal`` row, then every
``oracle`` row), then by skip probability and algorithm order. Best values are marked, and
algorithms paired against ``basal``, within one scenario and skip probability: the same
patients facing the same meals. ``gap_closed`` places each row between the two references:
``basal`` (the patient's fixed optimal basal rate, the floor) and ``oracle`` (a clairvoyant
model-predictive controller, the ceiling).

For evaluations of a cohort, :func:`patient_rows` breaks each row down by patient (the
patients of a cohort evaluation face the same meals: episode k of each draws from the same
seed), so that a patient the algorithm fails stands out from the mean.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from apsim.metrics import SUMMARY_COLUMNS
from apsim.report.collect import EvaluationRun

BASELINE = "basal"
ORACLE = "oracle"
REFERENCES = (BASELINE, ORACLE)
"""The reference algorithms, listed first in every scenario in this order. ``oracle`` sees
the future and the true plant state, so it is never marked as a column's best."""
TARGET_MGDL = 108.0
#: Which way is better for each summary metric: +1 higher, −1 lower, "target" closest to the
#: glucose target (or its GMI), None for insulin use (neither better nor worse).
_DIRECTION: dict[str, object] = {}
for _name in SUMMARY_COLUMNS:
    if _name.startswith(("tir", "titr")) and not _name.endswith("_sd"):
        _DIRECTION[_name] = 1
    elif _name in ("mu", "mean_bg_mean", "gmi_mean"):
        _DIRECTION[_name] = "target"
    elif _name.startswith(("basal_mean", "sigma_a", "tdi")) or _name.endswith("_sd"):
        _DIRECTION[_name] = None
    else:
        _DIRECTION[_name] = -1
_DIRECTION["gap_closed"] = 1
_TARGETS = {"mu": TARGET_MGDL, "mean_bg_mean": TARGET_MGDL, "gmi_mean": 3.31 + 0.02392 * TARGET_MGDL}

PAIRED_METRICS = ("tir", "tbr70", "tar180")
#: The columns of a :func:`paired_rows` row, in the order paired.csv writes them.
PAIRED_COLUMNS = ("scenario", "algo", "skip_prob", "n_seeds", "n_episodes",
                  *(f"{m}_{part}" for m in PAIRED_METRICS for part in ("diff", "ci_low", "ci_high")))

GroupKey = tuple[str, str, float]
"""(scenario, algorithm, skip probability)."""

#: The columns of a :func:`patient_rows` row, in the order patients.csv writes them.
PATIENT_COLUMNS = ("scenario", "algo", "skip_prob", "patient", "n_seeds", "n_episodes", "tir_mean", "tir_seed_sd",
                   "tbr70_mean", "tbr54_mean", "hypo54_events", "mean_bg_mean")


def algorithm_rank(order: list[str] | None = None):
    """A sort key for algorithm names: :data:`REFERENCES` first (``basal``, ``oracle``), then
    ``order`` (if given), then by name."""
    position = {name: i for i, name in enumerate(order or [])}
    return lambda name: (_reference_rank(name), position.get(name, len(position)), name)


def _reference_rank(name: str) -> int:
    """0 for ``basal``, 1 for ``oracle``, 2 for any other algorithm."""
    return REFERENCES.index(name) if name in REFERENCES else len(REFERENCES)


def scenario_rank(order: list[str] | None = None):
    """A sort key for scenario labels: ``order`` (if given), then by name."""
    position = {name: i for i, name in enumerate(order or [])}
    return lambda name: (position.get(name, len(position)), name)


def group_evaluations(
    evaluations: list[EvaluationRun], order: list[str] | None = None, scenarios: list[str] | None = None
) -> dict[GroupKey, list[EvaluationRun]]:
    """Evaluations grouped by (scenario, algorithm, skip probability): by scenario
    (:func:`scenario_rank`), then within a scenario every ``basal`` row first, then every
    ``oracle`` row, then by skip probability and :func:`algorithm_rank`."""
    groups: dict[GroupKey, list[EvaluationRun]] = defaultdict(list)
    for run in evaluations:
        groups[(run.scenario, run.algo, run.skip_prob)].append(run)
    rank, srank = algorithm_rank(order), scenario_rank(scenarios)
    keys = sorted(groups, key=lambda key: (srank(key[0]), _reference_rank(key[1]), key[2], rank(key[1])))
    return {key: sorted(groups[key], key=lambda r: (r.train_seed or 0)) for key in keys}


def comparison_rows(
    evaluations: list[EvaluationRun], order: list[str] | None = None, scenarios: list[str] | None = None
) -> list[dict[str, object]]:
    """One row per (scenario, algorithm, skip probability): every summary metric's mean and
    SD across seeds (ddof 1; NaN with a single seed) and the number of seeds, with
    ``gap_closed`` and its SD after ``tir_mean`` (see :func:`gap_closed`). A metric that a
    run's summary.csv lacks (e.g. ``hypo54_events`` before apsim 0.2) counts as missing:
    NaN when no run of the row has it."""
    groups = group_evaluations(evaluations, order, scenarios)
    stats = {key: _seed_stats(runs) for key, runs in groups.items()}
    tir = {key: metrics["tir_mean"][0] for key, metrics in stats.items()}
    rows = []
    for (scenario, algo, skip), metrics in stats.items():
        floor, ceiling = (tir.get((scenario, ref, skip), math.nan) for ref in REFERENCES)
        row: dict[str, object] = {"scenario": scenario, "algo": algo, "skip_prob": skip,
                                  "n_seeds": len(groups[(scenario, algo, skip)])}
        for name, (mean, sd) in metrics.items():
            row[name], row[f"{name}_seed_sd"] = mean, sd
            if name == "tir_mean":
                row["gap_closed"], row["gap_closed_seed_sd"] = gap_closed(mean, sd, floor, ceiling)
        rows.append(row)
    return rows


def _seed_stats(runs: list[EvaluationRun]) -> dict[str, tuple[float, float]]:
    """``name -> (mean, SD)`` across the runs' summaries of every summary metric (SD ddof 1,
    NaN for a single value; both NaN when no run has the metric)."""
    stats = {}
    for name in SUMMARY_COLUMNS:
        values = np.array([r.summary[name] for r in runs if name in r.summary])
        stats[name] = (float(values.mean()) if values.size else math.nan,
                       float(values.std(ddof=1)) if values.size > 1 else math.nan)
    return stats


def gap_closed(tir: float, tir_sd: float, basal: float, oracle: float) -> tuple[float, float]:
    """The share [%] of the basal→oracle gap that a row closes, and its SD across seeds [%].

    ``100 · (tir − basal) / (oracle − basal)``, with ``tir`` the row's mean per-episode TIR
    [%] (``tir_mean`` averaged over seeds) and ``basal``, ``oracle`` the same of the two
    reference rows of its scenario and skip probability: 0 for ``basal``, 100 for
    ``oracle``. The map is linear, so the SD is ``100 · tir_sd / (oracle − basal)``. Both are
    NaN when a reference is missing (NaN) or the gap is not positive.
    """
    gap = oracle - basal
    if not gap > 0:
        return math.nan, math.nan
    return 100.0 * ((tir - basal) / gap), 100.0 * (tir_sd / gap)


def best_values(rows: list[dict[str, object]]) -> dict[tuple[str, float, str], float]:
    """For each (scenario, skip probability) and each metric with a direction, the best mean
    among the rows of that scenario and skip probability (rows of another scenario or skip
    probability face other conditions). The ``oracle`` rows are left out: a clairvoyant
    reference, not a competitor (see :func:`is_ranked`)."""
    best = {}
    for scenario, skip in sorted({(str(r["scenario"]), float(r["skip_prob"])) for r in rows}):
        group = [r for r in rows if r["scenario"] == scenario and float(r["skip_prob"]) == skip and is_ranked(r)]
        for name, direction in _DIRECTION.items():
            values = [float(r[name]) for r in group if not math.isnan(float(r[name]))]
            if direction is None or not values:
                continue
            if direction == "target":
                best[(scenario, skip, name)] = min(values, key=lambda v: abs(v - _TARGETS[name]))
            else:
                best[(scenario, skip, name)] = max(values) if direction == 1 else min(values)
    return best


def is_ranked(row: dict[str, object]) -> bool:
    """Whether ``row`` may hold a column's best value: every row but ``oracle``'s."""
    return row["algo"] != ORACLE


def bootstrap_ci(values: np.ndarray, rng: np.random.Generator, resamples: int = 10_000) -> tuple[float, float]:
    """Percentile bootstrap 95 % confidence interval of the mean of ``values``."""
    if values.size < 2:
        return math.nan, math.nan
    idx = rng.integers(0, values.size, size=(resamples, values.size))
    means = values[idx].mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return float(low), float(high)


def paired_rows(
    evaluations: list[EvaluationRun], seed: int = 0, order: list[str] | None = None, scenarios: list[str] | None = None
) -> list[dict[str, object]]:
    """Each algorithm against ``basal`` of the same scenario on the same evaluation episodes.

    Episodes are paired by their seed (evaluation seed s and episode k). For each episode the
    difference algorithm − basal is averaged over the algorithm's training seeds, then the
    mean over episodes gets a percentile bootstrap 95 % CI (resampling episodes, 10,000
    resamples, seeded). A scenario (arm) without a ``basal`` evaluation at that skip
    probability has no paired row.
    """
    groups = group_evaluations(evaluations, order, scenarios)
    rows = []
    rng = np.random.default_rng(seed)
    for (scenario, algo, skip), runs in groups.items():
        if algo == BASELINE:
            continue
        base = groups.get((scenario, BASELINE, skip), [])
        if not base:
            continue
        reference = base[0]
        row: dict[str, object] = {"scenario": scenario, "algo": algo, "skip_prob": skip, "n_seeds": len(runs)}
        comparable = [r for r in runs if r.eval_seed == reference.eval_seed]
        n = min(min(len(r.episodes["episode"]) for r in comparable), len(reference.episodes["episode"])) if comparable else 0
        row["n_episodes"] = n
        for name in PAIRED_METRICS:
            if n == 0:
                row.update({f"{name}_diff": math.nan, f"{name}_ci_low": math.nan, f"{name}_ci_high": math.nan})
                continue
            diffs = np.mean([r.episodes[name][:n] - reference.episodes[name][:n] for r in comparable], axis=0)
            low, high = bootstrap_ci(diffs, rng)
            row.update({f"{name}_diff": float(diffs.mean()), f"{name}_ci_low": low, f"{name}_ci_high": high})
        rows.append(row)
    return rows


def has_cohort(evaluations: list[EvaluationRun]) -> bool:
    """Whether any of ``evaluations`` ran more than one patient (its episodes name several)."""
    return any(run.patients is not None and len(set(run.patients)) > 1 for run in evaluations)


def patient_rows(groups: dict[GroupKey, list[EvaluationRun]]) -> list[dict[str, object]]:
    """One row of :data:`PATIENT_COLUMNS` per group of :func:`group_evaluations` (in its
    order) and patient (in the order the runs ran them).

    A patient's ``n_seeds`` is the number of the group's runs (one per training seed) that
    ran it and ``n_episodes`` its episodes over all of them. ``tir_mean``, ``tbr70_mean``,
    ``tbr54_mean`` [%] and ``mean_bg_mean`` [mg/dL] are means over those episodes;
    ``tir_seed_sd`` is the SD (ddof 1; NaN for one seed) over seeds of each seed's mean
    per-episode TIR of the patient; ``hypo54_events`` is the sum of level-2 events over
    those episodes. A metric that some run's episodes.csv lacks is NaN. Runs whose
    episodes.csv names no patient (written by older versions) have no rows.
    """
    rows = []
    for (scenario, algo, skip), runs in groups.items():
        runs = [run for run in runs if run.patients is not None]
        for name in dict.fromkeys(p for run in runs for p in run.patients):
            mine = [(run, np.array([p == name for p in run.patients])) for run in runs if name in run.patients]
            tir = _patient_values(mine, "tir")
            seed_tir = np.array([] if tir is None else [v.mean() for v in tir])
            rows.append({
                "scenario": scenario, "algo": algo, "skip_prob": skip, "patient": name,
                "n_seeds": len(mine), "n_episodes": int(sum(mask.sum() for _, mask in mine)),
                "tir_mean": _pooled(mine, "tir"),
                "tir_seed_sd": float(seed_tir.std(ddof=1)) if seed_tir.size > 1 else math.nan,
                "tbr70_mean": _pooled(mine, "tbr70"), "tbr54_mean": _pooled(mine, "tbr54"),
                "hypo54_events": _pooled(mine, "hypo54_events", total=True), "mean_bg_mean": _pooled(mine, "mean_bg"),
            })
    return rows


def _patient_values(mine: list[tuple[EvaluationRun, np.ndarray]], metric: str) -> list[np.ndarray] | None:
    """``metric`` of one patient's episodes in each ``(run, mask)``, or None if a run lacks it."""
    if any(metric not in run.episodes for run, _ in mine):
        return None
    return [run.episodes[metric][mask] for run, mask in mine]


def _pooled(mine: list[tuple[EvaluationRun, np.ndarray]], metric: str, total: bool = False) -> float:
    """The mean (or, with ``total``, the sum) of ``metric`` over one patient's episodes in every run."""
    found = _patient_values(mine, metric)
    if found is None:
        return math.nan
    joined = np.concatenate(found)
    return float(joined.sum() if total else joined.mean())
