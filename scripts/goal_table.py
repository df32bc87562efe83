"""Print a report's goal table: the round-3 goals checked from the committed report files alone.

    python scripts/goal_table.py docs/results/experiment1/report --gap 80 --stress-gap 50

reads ``stress.csv`` (every preset on the nominal evaluation and under each perturbation of
the stress suite: seed means of TIR, TBR<70 and level-2 events, each against basal) and
``comparison.csv`` (the nominal rows with their 95 % intervals), and prints in Markdown:

- per evaluation (nominal and each perturbation): basal's and the oracle's TIR, the best
  preset, the share of the basal → oracle gap it closes, the presets below basal, the rows
  less safe than basal (more level-2 events, or TBR<70 more than ``--tbr-margin`` pp above
  basal's), and the presets whose seed mean lies above the oracle (nominally: whose interval
  lies wholly above it);
- one line per goal with ``met`` or ``not met``.

The goals are issue 24's (experiment 1) by default; issues 25 and 26 (experiments 4 and 5) add
``--tir-margin 5`` (the best preset at least 5 pp above basal) and ``--gap 60``. Nothing here
is computed from episodes: every number is a report's, so a reader can check the table
against the committed report.
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections import defaultdict
from pathlib import Path

BASELINES = ("basal", "oracle")


def read_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def evaluations(stress_rows: list[dict[str, str]], scenario: str | None) -> dict[str, dict[str, dict[str, float]]]:
    """{perturbation: {algo: {tir, tbr70, events}}} of one scenario (arm) of ``stress.csv``."""
    table: dict[str, dict[str, dict[str, float]]] = defaultdict(dict)
    for row in stress_rows:
        if scenario is not None and row["scenario"] != scenario:
            continue
        table[row["perturbation"]][row["algo"]] = {
            "tir": float(row["tir"]), "tbr70": float(row["tbr70"]), "events": float(row["hypo54_events"])}
    return table


def nominal_intervals(comparison_rows: list[dict[str, str]], scenario: str | None) -> dict[str, tuple[float, float]]:
    """{algo: (low, high)} of the nominal TIR's 95 % interval (skip probability 0)."""
    return {row["algo"]: (float(row["tir_mean_ci_low"]), float(row["tir_mean_ci_high"]))
            for row in comparison_rows
            if (scenario is None or row["scenario"] == scenario) and float(row["skip_prob"]) == 0.0}


def check(table: dict, intervals: dict, *, gap: float, stress_gap: float, tbr_margin: float, tir_margin: float,
          tbr_nominal: float) -> tuple[list[str], list[tuple[str, bool]]]:
    """(Markdown table lines, [(goal, met)]) for one scenario's evaluations."""
    lines = ["| evaluation | basal TIR | oracle TIR | best preset | best TIR | gap closed % | below basal | "
             "less safe than basal | above the oracle |", "|---|---|---|---|---|---|---|---|---|"]
    goals: list[tuple[str, bool]] = []
    order = ["nominal"] + sorted(p for p in table if p != "nominal")
    for pert in order:
        rows = table[pert]
        basal, oracle = rows["basal"], rows.get("oracle")
        presets = {a: r for a, r in rows.items() if a not in BASELINES}
        if not presets:
            continue
        best = max(presets, key=lambda a: presets[a]["tir"])
        closed = (float("nan") if oracle is None or oracle["tir"] == basal["tir"]
                  else 100 * (presets[best]["tir"] - basal["tir"]) / (oracle["tir"] - basal["tir"]))
        below = [a for a, r in presets.items() if r["tir"] <= basal["tir"]]
        unsafe = [a for a, r in presets.items()
                  if r["events"] > basal["events"] or r["tbr70"] > basal["tbr70"] + tbr_margin]
        if oracle is None:
            above = []
        elif pert == "nominal" and intervals:
            above = [a for a in presets if a in intervals and intervals[a][0] > oracle["tir"]]
        else:
            above = [a for a, r in presets.items() if r["tir"] > oracle["tir"]]
        oracle_tir = "—" if oracle is None else f"{oracle['tir']:.2f}"
        lines.append(f"| {pert} | {basal['tir']:.2f} | {oracle_tir} | {best} | {presets[best]['tir']:.2f} | "
                     f"{closed:.0f} | {', '.join(below) or 'none'} | {', '.join(unsafe) or 'none'} | "
                     f"{', '.join(above) or 'none'} |")
        oracle_ok = oracle is not None and not above and all(oracle["events"] <= r["events"] for r in presets.values())
        if pert == "nominal":
            goals += [
                (f"nominal: best preset closes ≥ {gap:g} % of the gap ({closed:.0f} %)", closed >= gap),
                (f"nominal: best preset ≥ basal + {tir_margin:g} pp ({presets[best]['tir'] - basal['tir']:+.2f} pp)",
                 presets[best]["tir"] - basal["tir"] >= tir_margin),
                ("nominal: every preset above basal", not below),
                (f"nominal: every preset's TBR<70 < {tbr_nominal:g} % "
                 f"(highest {max(r['tbr70'] for r in presets.values()):.2f} %)",
                 all(r["tbr70"] < tbr_nominal for r in presets.values())),
                ("nominal: no preset has more level-2 events than basal "
                 f"(basal {basal['events']:g}, most {max(r['events'] for r in presets.values()):g})",
                 all(r["events"] <= basal["events"] for r in presets.values())),
                ("nominal: the oracle at or above every preset, with no more level-2 events", oracle_ok),
            ]
        else:
            goals += [
                (f"{pert}: no row less safe than basal", not unsafe),
                (f"{pert}: best preset keeps ≥ {stress_gap:g} % of the gap ({closed:.0f} %)", closed >= stress_gap),
                (f"{pert}: the oracle at or above every preset, with no more level-2 events", oracle_ok),
            ]
    return lines, goals


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("report", type=Path, help="a report folder (holding stress.csv and comparison.csv)")
    parser.add_argument("--scenario", help="one scenario (arm) of the report; default: every row")
    parser.add_argument("--gap", type=float, default=80.0, help="nominal share of the gap the best preset closes [%%]")
    parser.add_argument("--stress-gap", type=float, default=50.0, help="the same under each perturbation [%%]")
    parser.add_argument("--tir-margin", type=float, default=0.0, help="best preset's TIR above basal's [pp]")
    parser.add_argument("--tbr-nominal", type=float, default=1.0, help="every preset's nominal TBR<70 below [%%]")
    parser.add_argument("--tbr-margin", type=float, default=0.5, help="TBR<70 above basal's that is less safe [pp]")
    args = parser.parse_args(argv)
    stress, comparison = args.report / "stress.csv", args.report / "comparison.csv"
    for path in (stress, comparison):
        if not path.is_file():
            print(f"error: {path} not found (a report of an experiment with a stress suite has it)", file=sys.stderr)
            return 2
    table = evaluations(read_rows(stress), args.scenario)
    if "nominal" not in table or "basal" not in table["nominal"]:
        print(f"error: {stress} has no nominal basal row", file=sys.stderr)
        return 2
    lines, goals = check(table, nominal_intervals(read_rows(comparison), args.scenario), gap=args.gap,
                         stress_gap=args.stress_gap, tbr_margin=args.tbr_margin, tir_margin=args.tir_margin,
                         tbr_nominal=args.tbr_nominal)
    print("\n".join(lines))
    print()
    print("\n".join(f"- {'met' if ok else '**not met**'}: {goal}" for goal, ok in goals))
    return 0


if __name__ == "__main__":
    sys.exit(main())
