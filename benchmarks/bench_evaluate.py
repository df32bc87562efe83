"""Wall time of ``apsim evaluate --algo basal --episodes 100``, whole process (a script, not a test).

Each configuration runs as its own ``apsim`` process into a fresh directory, ``--repeats``
times, interleaved with the others; the fastest and the median wall time are printed, each
also as a ratio to the reference measured in the same run: the bare start of a Python
process that imports apsim's CLI (``python -c "import apsim.cli.app"``), which every
command pays. The configurations are the command as shipped and the command with its
figures drawn in its own process (``APSIM_FIGURE_PROCESS=0``), so the gain of the figure
process is measured rather than assumed. The files of every run are compared with the
first run's: all must be byte-identical.

    python benchmarks/bench_evaluate.py [--repeats 5] [--episodes 100]
"""

from __future__ import annotations

import argparse
import filecmp
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def timed(command: list[str], env: dict[str, str]) -> float:
    started = time.perf_counter()
    subprocess.run(command, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=100)
    args = parser.parse_args()
    apsim = shutil.which("apsim") or sys.exit("apsim is not on PATH (pip install -e .)")
    work = Path(tempfile.mkdtemp(prefix="bench-evaluate-"))
    base = dict(os.environ)
    configs = {
        "reference: import apsim.cli.app": ([sys.executable, "-c", "import apsim.cli.app"], {}),
        "evaluate (as shipped)": ([apsim, "evaluate", "--algo", "basal", "--episodes", str(args.episodes)], {}),
        "evaluate, figures in-process": ([apsim, "evaluate", "--algo", "basal", "--episodes", str(args.episodes)],
                                         {"APSIM_FIGURE_PROCESS": "0"}),
    }
    times: dict[str, list[float]] = {name: [] for name in configs}
    outputs: list[Path] = []
    try:
        for repeat in range(args.repeats):
            for i, (name, (command, extra)) in enumerate(configs.items()):
                out = work / f"run-{repeat}-{i}"
                full = command + (["--out", str(out)] if command[0] == apsim else [])
                times[name].append(timed(full, {**base, **extra}))
                if command[0] == apsim:
                    outputs.append(out)
        first = outputs[0]
        names = sorted(p.name for p in first.iterdir() if p.name != "config.json")
        same = all(filecmp.cmp(first / n, out / n, shallow=False) for out in outputs[1:] for n in names)
        reference = min(times["reference: import apsim.cli.app"])
        print(f"{args.episodes} basal episodes, whole process, best and median of {args.repeats}, s\n")
        print(f"{'configuration':<34} {'best':>6} {'median':>7} {'÷ref':>6}")
        for name, values in times.items():
            best = min(values)
            print(f"{name:<34} {best:6.2f} {statistics.median(values):7.2f} {best / reference:6.2f}")
        print(f"\nfiles other than config.json identical across all runs: {same} ({', '.join(names)})")
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
