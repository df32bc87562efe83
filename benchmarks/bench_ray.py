"""What the Ray backend costs per job, against the local process pool on the same experiment.

Run ``python benchmarks/bench_ray.py`` (needs ``pip install "apsim[ray]"``; ``--jobs N``
workers or CPUs, default 2; ``--steps`` per training, default 200). It runs one small
experiment (the eight presets, one seed each, plus basal: 9 jobs, 2 evaluation episodes)
twice from scratch in the same process: with ``--backend local`` (the reference) and with
``--backend ray`` on a local Ray with ``--jobs`` CPUs started beforehand. It prints both wall
times, the Ray start-up (``ray.init``, paid once per experiment), the overhead per job
((ray − local) / jobs), the bytes of files each job returned, and the round trip of an empty
Ray task.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import ray

from apsim.experiments import load_experiment
from apsim.experiments.runner import run_experiment
from apsim.plugins import AUTOLOAD_ENV, collect_algorithms, make_plugin_manager

ROOT = Path(__file__).resolve().parents[1]
PRESETS = ["dqn", "ddqn", "dueling", "dueling-ddqn", "per", "noisy", "categorical", "rainbow"]


def timed_experiment(out: Path, backend: str, jobs: int, steps: int, algorithms: list[str] | None = None) -> float:
    pm = make_plugin_manager(autoload=False)
    experiment, scenario = load_experiment(ROOT / "scenarios" / "experiment1.yaml", {
        "algorithms": algorithms or ["basal", *PRESETS], "seeds": [0], "steps": steps, "evaluation.episodes": 2})
    started = time.perf_counter()
    outcomes = run_experiment(experiment, scenario, collect_algorithms(pm), out, jobs=jobs, backend=backend,
                              use_processes=True if backend == "local" else None)
    seconds = time.perf_counter() - started
    failed = [o.message for o in outcomes if not o.ok]
    if failed:
        raise SystemExit(f"{backend}: {failed}")
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=2, help="worker processes / Ray CPUs")
    parser.add_argument("--steps", type=int, default=200, help="training steps per preset")
    args = parser.parse_args()
    os.environ[AUTOLOAD_ENV] = "1"  # built-in algorithms only, in this process and in every worker
    jobs = 1 + len(PRESETS)
    with tempfile.TemporaryDirectory() as folder:
        # warm the on-disk caches (numba's kernels, matplotlib's fonts) that the first run fills
        timed_experiment(Path(folder) / "warm", "local", 1, 100, ["basal", "rainbow"])
        local = timed_experiment(Path(folder) / "local", "local", args.jobs, args.steps)
        started = time.perf_counter()
        ray.init(num_cpus=args.jobs, include_dashboard=False, log_to_driver=False)
        startup = time.perf_counter() - started
        noop = ray.remote(num_cpus=1)(lambda: None)
        ray.get(noop.remote())  # a worker is warm
        started = time.perf_counter()
        for _ in range(20):
            ray.get(noop.remote())
        round_trip = (time.perf_counter() - started) / 20
        remote = timed_experiment(Path(folder) / "ray", "ray", args.jobs, args.steps)
        ray.shutdown()
        shipped = sum(p.stat().st_size for p in (Path(folder) / "ray").rglob("*")
                      if p.is_file() and p.parts[-3] in ("train", "eval"))
    print(f"{'backend':<32} {'wall [s]':>9}")
    print(f"{f'local, {args.jobs} worker processes (reference)':<32} {local:>9.2f}")
    print(f"{f'ray, {args.jobs} CPUs (started before)':<32} {remote:>9.2f}")
    print(f"ray start-up (ray.init): {startup:.2f} s; empty task round trip: {1000 * round_trip:.1f} ms")
    print(f"overhead per job: {(remote - local) / jobs:+.2f} s over {jobs} jobs "
          f"({remote / local:.2f} × the local wall time); files returned: {shipped / jobs / 1e6:.2f} MB per job")


if __name__ == "__main__":
    main()
