"""The basal baseline on ``scenarios/thesis-code.yaml`` beside the source study's Table 4.1.

For each evaluation seed S = 1000..1009 it runs, through the CLI,

    apsim evaluate --algo basal --scenario scenarios/thesis-code.yaml --episodes 100 --seed S --out DIR

into a temporary directory, reads the five mean-trace columns of each ``summary.csv``
(``tir_mean_trace``, ``tar_mean_trace``, ``tbr_mean_trace`` [%], ``mu``, ``sigma`` [mg/dL];
:func:`apsim.metrics.mean_trace_metrics`), and writes, atomically, into
``docs/results/thesis-code-basal/``:

- ``table41.csv``: per metric, the study's baseline value, the 10-seed mean and SD (ddof 1)
  and mean − study;
- ``table41.md``: the same as a Markdown table, the exact commands at the top, and the
  per-seed values;
- ``seeds.csv``: the per-seed values.

Only these summaries are kept; the evaluations' ``bg.csv`` files stay in the temporary
directory. Run it from the repository root: ``python scripts/thesis_code_baseline.py``.
"""

from __future__ import annotations

import argparse
import csv
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from apsim.artifacts.io import write_csv, write_text

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = "scenarios/thesis-code.yaml"
SEEDS = tuple(range(1000, 1010))
EPISODES = 100
OUT = ROOT / "docs" / "results" / "thesis-code-basal"

#: The study's Table 4.1, baseline (constant b*) row: metric -> (value, unit).
STUDY_TABLE_41 = {
    "tir_mean_trace": (95.41, "%"),
    "tar_mean_trace": (4.59, "%"),
    "tbr_mean_trace": (0.00, "%"),
    "mu": (124.00, "mg/dL"),
    "sigma": (33.84, "mg/dL"),
}
LABELS = {
    "tir_mean_trace": "TIR of the mean trace (70-180)",
    "tar_mean_trace": "TAR of the mean trace (> 180)",
    "tbr_mean_trace": "TBR of the mean trace (< 70)",
    "mu": "μ, mean of episode means",
    "sigma": "σ, mean of episode SDs",
}


def apsim_command() -> list[str]:
    """The ``apsim`` executable beside this interpreter, else ``python -m apsim``."""
    exe = Path(sys.executable).with_name("apsim")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "apsim"]


def evaluate_command(seed: int, out: Path) -> list[str]:
    """The evaluation of one seed, as a command line (``apsim`` shown by name)."""
    return ["evaluate", "--algo", "basal", "--scenario", SCENARIO, "--episodes", str(EPISODES),
            "--seed", str(seed), "--out", str(out)]


def run_seed(seed: int, workdir: Path) -> dict[str, float]:
    """Run the evaluation of ``seed`` into ``workdir`` and return its five Table 4.1 values."""
    out = workdir / f"seed-{seed}"
    subprocess.run([*apsim_command(), *evaluate_command(seed, out)], cwd=ROOT, check=True,
                   stdout=subprocess.DEVNULL)
    with open(out / "summary.csv", newline="", encoding="utf-8") as handle:
        (row,) = list(csv.DictReader(handle))
    return {name: float(row[name]) for name in STUDY_TABLE_41}


def table(per_seed: dict[int, dict[str, float]]) -> list[dict[str, object]]:
    """Per metric: study value, 10-seed mean and SD (ddof 1), and mean − study."""
    rows = []
    for name, (study, unit) in STUDY_TABLE_41.items():
        values = np.array([per_seed[s][name] for s in per_seed])
        mean = float(values.mean())
        sd = float(values.std(ddof=1)) if values.size > 1 else 0.0
        rows.append({"metric": name, "unit": unit, "study": study, "mean": mean, "sd": sd,
                     "difference": mean - study})
    return rows


def markdown(rows: list[dict[str, object]], per_seed: dict[int, dict[str, float]]) -> str:
    seeds = list(per_seed)
    lines = [
        "# Basal baseline on thesis-code vs the study's Table 4.1",
        "",
        f"Written by `python scripts/thesis_code_baseline.py`, which runs, for S = {seeds[0]}..{seeds[-1]}:",
        "",
        "```",
        f"apsim evaluate --algo basal --scenario {SCENARIO} --episodes {EPISODES} --seed S --out DIR",
        "```",
        "",
        f"Mean and SD (ddof 1) over the {len(seeds)} seeds of each evaluation's `summary.csv` value; "
        "difference = mean − study.",
        "",
        "| metric | unit | study (Table 4.1, baseline) | apsim mean | apsim SD | difference |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(f"| {LABELS[r['metric']]} | {r['unit']} | {r['study']:.2f} | {r['mean']:.2f} | "
                     f"{r['sd']:.2f} | {r['difference']:+.2f} |")
    lines += ["", "Per seed:", "", "| seed | " + " | ".join(STUDY_TABLE_41) + " |",
              "|---|" + "---:|" * len(STUDY_TABLE_41)]
    for s, values in per_seed.items():
        lines.append(f"| {s} | " + " | ".join(f"{values[n]:.2f}" for n in STUDY_TABLE_41) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT, help="where the tables go")
    args = parser.parse_args(argv)
    workdir = Path(tempfile.mkdtemp(prefix="thesis-code-basal-"))
    try:
        per_seed = {seed: run_seed(seed, workdir) for seed in SEEDS}
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    rows = table(per_seed)
    columns = ["metric", "unit", "study", "mean", "sd", "difference"]
    write_csv(args.out / "table41.csv", columns, [[r[c] for c in columns] for r in rows])
    write_csv(args.out / "seeds.csv", ["seed", *STUDY_TABLE_41],
              [[s, *(v[n] for n in STUDY_TABLE_41)] for s, v in per_seed.items()])
    text = markdown(rows, per_seed)
    write_text(args.out / "table41.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
