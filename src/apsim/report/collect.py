"""Finding and reading saved runs: evaluation and training directories under given folders."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from apsim.artifacts.io import read_csv
from apsim.errors import InputError
from apsim.runs.rundir import EvaluationRecord, RunDir, TrainingRecord
from apsim.scenario import Scenario


@dataclass
class EvaluationRun:
    """A saved evaluation: its summary row and per-episode metrics (from CSVs)."""

    path: Path
    algo: str
    skip_prob: float
    train_seed: int | None
    eval_seed: int
    summary: dict[str, float]
    episodes: dict[str, np.ndarray]
    minutes: int = 0

    def bg_episodes(self) -> np.ndarray:
        """Plasma glucose [mg/dL] per episode and minute, (episodes, minutes), from bg.csv.

        The file must hold every minute of every episode its record names; anything else
        (a truncated or foreign file) is an InputError naming it.
        """
        path = self.path / RunDir.BG
        n = len(self.episodes["episode"])
        try:
            with open(path, encoding="utf-8") as handle:
                header = handle.readline().strip().split(",")
                if not {"episode", "minute", "bg_mgdl"} <= set(header):
                    raise InputError(f"{path}: missing column(s) episode, minute or bg_mgdl")
                table = np.loadtxt(handle, delimiter=",", ndmin=2,
                                   usecols=[header.index(c) for c in ("episode", "minute", "bg_mgdl")])
        except (OSError, ValueError) as err:
            raise InputError(f"{path}: unreadable or not numeric ({type(err).__name__})") from None
        if table.shape[0] != n * self.minutes:
            raise InputError(f"{path}: {table.shape[0]} rows, but its run has {n} episodes × {self.minutes} minutes "
                             f"= {n * self.minutes}; the file is truncated or not this run's")
        expected_episode = np.repeat(np.arange(n), self.minutes)
        expected_minute = np.tile(np.arange(self.minutes), n)
        if not (np.array_equal(table[:, 0], expected_episode) and np.array_equal(table[:, 1], expected_minute)):
            raise InputError(f"{path}: episode and minute columns are not in the order apsim writes them")
        return table[:, 2].reshape(n, self.minutes)


@dataclass
class TrainingRun:
    """A saved learning curve."""

    path: Path
    algo: str
    seed: int
    steps: np.ndarray
    returns: np.ndarray


def _numeric_table(path: Path, required: tuple[str, ...] = ()) -> tuple[list[str], list[list[str]]]:
    """Header and rows of a CSV apsim wrote; an empty, short or foreign file is an InputError."""
    try:
        header, rows = read_csv(path)
    except (OSError, UnicodeDecodeError, csv.Error):
        raise InputError(f"{path}: missing or unreadable") from None
    except StopIteration:
        raise InputError(f"{path}: empty") from None
    missing = [c for c in required if c not in header]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)}")
    if any(len(row) != len(header) for row in rows):
        raise InputError(f"{path}: a row has {min(len(r) for r in rows)} or more cells where the header has {len(header)}")
    return header, rows


def _numeric_columns(path: Path, header: list[str], rows: list[list[str]], text: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    columns = {}
    for j, name in enumerate(header):
        if name in text:
            continue
        try:
            columns[name] = np.array([float(row[j]) for row in rows])
        except ValueError:
            raise InputError(f"{path}: column {name!r} is not numeric") from None
    return columns


def read_evaluation(path: Path, record: EvaluationRecord | None = None) -> EvaluationRun:
    run = RunDir(path)
    record = record or run.read_record()
    if not isinstance(record, EvaluationRecord):
        raise InputError(f"{run / RunDir.CONFIG}: a training run, not an evaluation")
    summary_path = run / RunDir.SUMMARY
    header, rows = _numeric_table(summary_path, ("algo", "skip_prob"))
    if len(rows) != 1:
        raise InputError(f"{summary_path}: expected exactly one row, found {len(rows)}")
    raw = dict(zip(header, rows[0], strict=True))
    summary = {k: float(v[0]) for k, v in _numeric_columns(summary_path, header, rows, ("algo", "scenario")).items()}
    episodes_path = run / RunDir.EPISODES
    ep_header, ep_rows = _numeric_table(episodes_path, ("episode",))
    if len(ep_rows) != record.episodes:
        raise InputError(f"{episodes_path}: {len(ep_rows)} rows, but its run has {record.episodes} episodes")
    try:
        minutes = Scenario.model_validate(record.scenario).duration_min
    except ValueError:
        raise InputError(f"{run / RunDir.CONFIG}: the recorded scenario is not valid") from None
    return EvaluationRun(
        path=path,
        algo=raw["algo"],
        skip_prob=float(raw["skip_prob"]),
        train_seed=record.train_seed,
        eval_seed=record.seed,
        summary=summary,
        episodes=_numeric_columns(episodes_path, ep_header, ep_rows),
        minutes=minutes,
    )


def read_training(path: Path, record: TrainingRecord | None = None) -> TrainingRun:
    run = RunDir(path)
    record = record or run.read_training_record()
    curve = run.read_curve()
    if record.episodes is not None and len(curve["step"]) != record.episodes:
        raise InputError(f"{run / RunDir.CURVE}: {len(curve['step'])} rows, but its run finished "
                         f"{record.episodes} episodes")
    return TrainingRun(path, record.algo, record.seed, np.asarray(curve["step"]), np.asarray(curve["return"]))


def _records(folders: list[Path]):
    """(path, record) of every run directory under ``folders``, each once."""
    seen: set[Path] = set()
    for folder in folders:
        folder = Path(folder)
        if not folder.is_dir():
            raise InputError(f"{folder}: not a directory")
        for marker in sorted(folder.rglob(RunDir.CONFIG)):
            run = marker.parent.resolve()
            if run in seen:
                continue
            seen.add(run)
            yield marker.parent, RunDir(marker.parent).read_record()


def scan_runs(folders: list[Path]) -> tuple[list[EvaluationRun], list[TrainingRun], list[Path]]:
    """Every finished evaluation and training run under ``folders``, and the run directories
    that did not finish (a training in progress or stopped, or files missing), in one pass."""
    evaluations, trainings, incomplete = [], [], []
    for path, record in _records(folders):
        if RunDir(path).status() != "complete":
            incomplete.append(path)
        elif isinstance(record, EvaluationRecord):
            evaluations.append(read_evaluation(path, record))
        else:
            trainings.append(read_training(path, record))
    if not evaluations and not trainings:
        raise InputError(f"no evaluation or training runs found under {', '.join(str(f) for f in folders)}")
    return evaluations, trainings, incomplete


def collect_runs(folders: list[Path]) -> tuple[list[EvaluationRun], list[TrainingRun]]:
    """Every evaluation and finished training run under ``folders`` (see :func:`scan_runs`).

    Training runs still in progress (or stopped) are left out: their curves would be cut short.
    """
    evaluations, trainings, _ = scan_runs(folders)
    return evaluations, trainings


def incomplete_runs(folders: list[Path]) -> list[Path]:
    """Run directories under ``folders`` that did not finish (see :func:`scan_runs`)."""
    return [path for path, _ in _records(folders) if RunDir(path).status() != "complete"]
