"""Evaluating a policy, end to end (SPEC §6-§7): simulate, then write the evaluation directory.

Every policy is driven through basal rates [mU/min] (SPEC §3), greedily, in evaluation mode:
all episodes run as one batch through the vectorised closed loop and none terminates early,
so each runs the full scenario duration. Episode k draws its meals, boluses and sensor
errors from ``SeedSequence([seed, k])`` (:mod:`apsim.episode.seeding`).

The evaluation directory holds ``config.json``, ``bg.csv`` (one row per episode and minute,
with ``guarded`` 1 where the scenario's guard overrode the policy's rate, and the
``patient``'s name),
``episodes.csv`` (one row per episode), ``summary.csv`` (one row), ``test_episode.png`` and
``mean_bg.png``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from apsim import metrics
from apsim.artifacts.io import write_columns_csv, write_csv
from apsim.envs.core import EnvCore
from apsim.envs.guards import GuardRegistry
from apsim.envs.rewards import RewardRegistry
from apsim.errors import InputError
from apsim.episode.seeding import evaluation_rngs
from apsim.policy import EpisodeFuture, Patients, PlantState, Policy, is_clairvoyant
from apsim.resources import check_memory
from apsim.runs.rundir import EvaluationRecord, RunDir, package_versions
from apsim.scenario.models import Scenario

TRAJECTORY_COLUMNS = ("bg_mgdl", "basal_mU_min", "bolus_mU", "carbs_g", "cgm_mgdl", "guarded")
"""Per-minute trajectories an evaluation records, in the order of ``bg.csv``'s columns."""

BG_COLUMNS = ("episode", "minute", *TRAJECTORY_COLUMNS, "patient")
"""The columns of ``bg.csv`` (SPEC §7). Readers go by header name: files written before
``guarded`` and ``patient`` existed lack them."""


@dataclass
class EvaluationResult:
    """Per-minute trajectories (each (episodes, duration_min)), returns, seeds and each
    episode's patient name."""

    scenario: Scenario
    seed: int
    trajectory: dict[str, np.ndarray]
    returns: np.ndarray
    b_star: np.ndarray
    patients: list[str]

    @property
    def episodes(self) -> int:
        return int(self.returns.shape[0])

    def episode_metrics(self) -> dict[str, np.ndarray]:
        """One value per episode of every consensus metric (:func:`apsim.metrics.episode_metrics`)."""
        t = self.trajectory
        glucose = t["cgm_mgdl"] if self.scenario.sensor.metrics_on == "cgm" else t["bg_mgdl"]  # SPEC §2
        values = metrics.episode_metrics(glucose, t["basal_mU_min"], t["bolus_mU"])
        values["guarded_minutes"] = t["guarded"].sum(axis=1).astype(np.int64)
        return values

    def summary(self, algo: str) -> dict[str, object]:
        """The ``summary.csv`` row (SPEC §6-§7)."""
        t = self.trajectory
        row: dict[str, object] = {
            "algo": algo,
            "scenario": self.scenario.name,
            "episodes": self.episodes,
            "skip_prob": self.scenario.bolus.skip_prob,
        }
        glucose = t["cgm_mgdl"] if self.scenario.sensor.metrics_on == "cgm" else t["bg_mgdl"]  # SPEC §2
        row.update(metrics.summary(glucose, t["basal_mU_min"], t["bolus_mU"]))
        row["guarded_minutes"] = int(t["guarded"].sum())
        return row


def evaluate_policy(policy: Policy, scenario: Scenario, episodes: int = 100, seed: int = 1000,
                    rewards: RewardRegistry | None = None,
                    rngs: list[np.random.Generator] | None = None,
                    guards: GuardRegistry | None = None) -> EvaluationResult:
    """Run ``episodes`` full episodes of ``scenario`` under ``policy`` in one batch.

    A :class:`~apsim.policy.ClairvoyantPolicy` is also handed the episodes' future inputs
    after its reset and the true plant state at every decision.

    ``rewards`` and ``guards`` are the registries the scenario's reward and guard are looked
    up in (the built-ins if None).
    ``rngs`` replaces the episodes' generators (default: episode k of ``seed``).
    """
    if episodes < 1:
        raise InputError("--episodes: must be at least 1")
    check_memory(evaluation_memory(scenario, episodes), f"evaluating {episodes} episodes")
    core = EnvCore(scenario, episodes, mode="eval", action_mode="rate", rewards=rewards, record=True, guards=guards)
    everyone = np.arange(episodes)
    core.reset(everyone, evaluation_rngs(seed, episodes) if rngs is None else rngs)
    policy.reset(Patients(b_star=core.b_star.copy(), params=core.loop.sim.params, scenario=core.scenario))
    clairvoyant = is_clairvoyant(policy)
    if clairvoyant:
        policy.reveal(EpisodeFuture(carbs_g_min=core.loop.carbs.copy(), bolus_mU=core.loop.bolus.copy()))
    returns = np.zeros(episodes)
    for _ in range(core.loop.n_steps):
        observations = core.loop.observation()
        if clairvoyant:
            plant = PlantState(minute=core.loop.minute.copy(), model_state=core.loop.sim.state.copy())
            rates = policy.act_clairvoyant(observations, plant)
        else:
            rates = policy.act(observations)
        rates = np.asarray(rates, dtype=np.float64).reshape(-1)
        if rates.shape != (episodes,):
            raise ValueError(f"the policy returned {rates.shape[0]} rates for {episodes} observations")
        reward, _, _, _ = core.step(rates)
        returns += reward
    trajectory = {name: core.loop.trajectory[name].copy() for name in TRAJECTORY_COLUMNS}
    patients = [core.scenario.patient.label] * episodes
    return EvaluationResult(core.scenario, seed, trajectory, returns, core.b_star.copy(), patients)


def evaluation_memory(scenario: Scenario, episodes: int) -> float:
    """Bytes an evaluation of ``episodes`` episodes holds at its peak (an estimate).

    Per episode and minute: the recorded trajectories and the inputs drawn for the episode
    (8-byte floats, about 12 arrays), and about as much again while ``bg.csv`` is formatted.
    """
    return 2.0 * 12 * 8 * episodes * scenario.duration_min


BG_FORMATS = {"episode": "%d", "minute": "%d", "bg_mgdl": "%.4f", "basal_mU_min": "%.4f",
              "bolus_mU": "%.2f", "carbs_g": "%.3f", "cgm_mgdl": "%.4f", "guarded": "%d", "patient": "%s"}
"""printf format of each ``bg.csv`` column (glucose to 1e-4 mg/dL, boluses to 0.01 mU)."""


def write_bg_csv(path: Path, result: EvaluationResult) -> Path:
    """Long format, one row per episode and minute 0..duration-1."""
    n, d = result.trajectory["bg_mgdl"].shape
    columns = {"episode": np.repeat(np.arange(n), d), "minute": np.tile(np.arange(d), n)}
    columns.update({name: result.trajectory[name].reshape(-1) for name in TRAJECTORY_COLUMNS})
    columns["patient"] = np.repeat(np.asarray(result.patients, dtype=object), d)
    return write_columns_csv(path, columns, BG_FORMATS)


def write_episodes_csv(path: Path, result: EvaluationResult) -> Path:
    """One row per episode: its index, its seed (the episode draws from
    SeedSequence([seed, episode])), its return, and every consensus metric."""
    per_episode = result.episode_metrics()
    header = ["episode", "seed", "return", *per_episode]
    rows = [
        [k, result.seed, float(result.returns[k]), *(v[k].item() for v in per_episode.values())]
        for k in range(result.episodes)
    ]
    return write_csv(path, header, rows)


def write_summary_csv(path: Path, summary: dict[str, object]) -> Path:
    return write_csv(path, list(summary), [list(summary.values())])


def write_evaluation_figures(run: RunDir, result: EvaluationResult, algo: str) -> None:
    """``test_episode.png`` (episode 0) and ``mean_bg.png``."""
    from apsim.artifacts import plots

    t = result.trajectory
    minutes = np.arange(t["bg_mgdl"].shape[1])
    name = result.scenario.name
    plots.plot_test_episode(
        run / RunDir.TEST_EPISODE_FIGURE, minutes, t["bg_mgdl"][0], t["basal_mU_min"][0], t["carbs_g"][0],
        title=f"{algo} on {name}: evaluation episode 0 (seed {result.seed})",
        cgm=t["cgm_mgdl"][0] if result.scenario.sensor.kind != "ideal" else None,
        bolus=t["bolus_mU"][0],
    )
    plots.plot_mean_bg(
        run / RunDir.MEAN_BG_FIGURE, minutes, t["bg_mgdl"],
        title=f"{algo} on {name}: mean BG over {result.episodes} episodes",
    )


def write_evaluation(run: RunDir, result: EvaluationResult, algo: str) -> dict[str, object]:
    """Write every evaluation artifact but the record into ``run``; returns the summary row."""
    summary = result.summary(algo)
    write_bg_csv(run / RunDir.BG, result)
    write_episodes_csv(run / RunDir.EPISODES, result)
    write_summary_csv(run / RunDir.SUMMARY, summary)
    write_evaluation_figures(run, result, algo)
    return summary


def evaluation_record(algo: str, algo_config: dict[str, Any], scenario: Scenario, *, episodes: int, seed: int,
                      run: Path | None = None, train_seed: int | None = None,
                      plugin_versions: dict[str, str] | None = None) -> EvaluationRecord:
    """The record an evaluation with these settings writes."""
    return EvaluationRecord(
        algo=algo,
        algo_config=algo_config,
        run=None if run is None else Path(run).as_posix(),
        train_seed=train_seed,
        episodes=episodes,
        seed=seed,
        skip_prob=scenario.bolus.skip_prob,
        scenario=scenario.model_dump(mode="json"),
        versions=package_versions(plugin_versions),
    )


def evaluate_run(
    policy: Policy,
    algo: str,
    algo_config: dict[str, Any],
    scenario: Scenario,
    *,
    episodes: int,
    seed: int,
    out: Path,
    overwrite: bool = False,
    run: Path | None = None,
    plugin_versions: dict[str, str] | None = None,
    train_seed: int | None = None,
    rewards: RewardRegistry | None = None,
    guards: GuardRegistry | None = None,
) -> dict[str, object]:
    """Evaluate ``policy`` and write ``config.json``, the CSVs and the figures into ``out``."""
    target = RunDir(out).prepare(overwrite=overwrite)
    record = evaluation_record(algo, algo_config, scenario, episodes=episodes, seed=seed, run=run,
                               train_seed=train_seed, plugin_versions=plugin_versions)
    with target.lock():
        (target / RunDir.CONFIG).unlink(missing_ok=True)  # no record while the files are replaced
        result = evaluate_policy(policy, scenario, episodes=episodes, seed=seed, rewards=rewards, guards=guards)
        summary = write_evaluation(target, result, algo)
        target.write_record(record)  # last: a record means every file is there
    return summary
