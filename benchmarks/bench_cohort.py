"""Wall time of evaluating a whole cohort, against the same number of single-patient episodes.

Run ``python benchmarks/bench_cohort.py`` (``--episodes N`` per patient, default 100). It
evaluates ``basal`` on every patient of ``scenarios/cohort30.yaml`` (30 × N episodes, as
``apsim evaluate --scenario scenarios/cohort30-split.yaml --patients all --bg-episodes 1``
does, files included) and, as the reference measured in the same run, the same number of
episodes of the single-patient default scenario (bg.csv then holds 1 episode per 100 too, so
the two write the same amount). It prints both wall times and their ratio; issue 13's goal
is ≤ 10 s for 3,000 cohort episodes.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from apsim.agents.baselines import BasalPolicy
from apsim.runs.evaluation import evaluate_run
from apsim.scenario import default_scenario, load_scenario

ROOT = Path(__file__).resolve().parents[1]


def timed(scenario, episodes: int, out: Path, **options) -> float:
    started = time.perf_counter()
    evaluate_run(BasalPolicy(), "basal", {}, scenario, episodes=episodes, seed=1000, out=out, **options)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100, help="episodes per patient")
    args = parser.parse_args()
    cohort = load_scenario(ROOT / "scenarios" / "cohort30-split.yaml")
    patients = len(cohort.patients.names("all"))
    total = patients * args.episodes
    with tempfile.TemporaryDirectory() as folder:
        timed(default_scenario(), 2, Path(folder) / "warm")  # compile and cache the kernels first
        single = timed(default_scenario(), total, Path(folder) / "single", bg_episodes=max(1, total // 100))
        many = timed(cohort, args.episodes, Path(folder) / "cohort", patients="all", bg_episodes=1)
    print(f"{'evaluation':<44} {'episodes':>9} {'wall [s]':>9}")
    print(f"{'basal, single patient (reference)':<44} {total:>9} {single:>9.2f}")
    print(f"{f'basal, cohort30 ({patients} patients, --bg-episodes 1)':<44} {total:>9} {many:>9.2f}")
    print(f"ratio cohort / single patient: {many / single:.2f}")


if __name__ == "__main__":
    main()
