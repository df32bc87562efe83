"""scripts/goal_table.py: the round-3 goals read from a report's stress.csv and comparison.csv."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("goal_table", ROOT / "scripts" / "goal_table.py")
goal_table = importlib.util.module_from_spec(spec)
spec.loader.exec_module(goal_table)

STRESS = ("scenario", "perturbation", "algo", "seeds", "tir", "tbr70", "hypo54_events")


def write_report(folder: Path, rows: list[tuple], intervals: dict[str, tuple[float, float]]) -> Path:
    """A report folder with ``rows`` (perturbation, algo, tir, tbr70, events) and nominal intervals."""
    folder.mkdir()
    with (folder / "stress.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(STRESS)
        writer.writerows(("default", p, a, 1 if a in ("basal", "oracle") else 10, tir, tbr, ev)
                         for p, a, tir, tbr, ev in rows)
    with (folder / "comparison.csv").open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(("scenario", "algo", "skip_prob", "tir_mean_ci_low", "tir_mean_ci_high"))
        writer.writerows(("default", a, 0, lo, hi) for a, (lo, hi) in intervals.items())
    return folder


def goals_of(folder: Path, capsys, *args: str) -> dict[str, bool]:
    assert goal_table.main([str(folder), *args]) == 0
    out = capsys.readouterr().out
    return {line.split(": ", 1)[1].split(" (")[0]: not line.startswith("- **not met**")
            for line in out.splitlines() if line.startswith("- ")}


def test_a_report_that_meets_every_goal_and_one_that_fails_each(tmp_path, capsys):
    good = [("nominal", "basal", 80.0, 1.0, 0), ("nominal", "oracle", 100.0, 0.0, 0),
            ("nominal", "dqn", 96.0, 0.2, 0), ("nominal", "ddqn", 90.0, 0.1, 0),
            ("late-75", "basal", 80.0, 1.0, 2), ("late-75", "oracle", 100.0, 0.0, 0),
            ("late-75", "dqn", 92.0, 1.4, 1), ("late-75", "ddqn", 85.0, 0.5, 0)]
    goals = goals_of(write_report(tmp_path / "good", good, {"dqn": (95, 97), "ddqn": (89, 91)}), capsys)
    assert all(goals.values()) and len(goals) == 9, goals

    bad = [("nominal", "basal", 80.0, 1.0, 0), ("nominal", "oracle", 95.0, 0.0, 0),
           ("nominal", "dqn", 94.0, 1.2, 1), ("nominal", "ddqn", 79.0, 0.1, 0),
           ("late-75", "basal", 80.0, 1.0, 0), ("late-75", "oracle", 90.0, 0.0, 0),
           ("late-75", "dqn", 91.0, 1.6, 0), ("late-75", "ddqn", 82.0, 0.5, 0)]
    goals = goals_of(write_report(tmp_path / "bad", bad, {"dqn": (93, 95.5), "ddqn": (78, 80)}), capsys)
    assert goals["nominal: best preset closes ≥ 80 % of the gap"]  # 14 of 15 points
    assert not goals["nominal: every preset above basal"]  # ddqn 79 < 80
    assert not goals["nominal: every preset's TBR<70 < 1 %"]  # dqn 1.2
    assert not goals["nominal: no preset has more level-2 events than basal"]
    assert goals["nominal: the oracle at or above every preset, with no more level-2 events"]  # dqn's interval holds 95
    assert not goals["late-75: no row less safe than basal"]  # dqn's TBR<70 0.6 pp above basal's
    assert not goals["late-75: the oracle at or above every preset, with no more level-2 events"]  # dqn 91 > 90
    assert goals_of(write_report(tmp_path / "margin", good, {}), capsys, "--tir-margin", "20")[
        "nominal: best preset ≥ basal + 20 pp"] is False  # 16 pp


def test_a_folder_without_a_stress_table_exits_2(tmp_path, capsys):
    assert goal_table.main([str(tmp_path)]) == 2
    assert "stress.csv not found" in capsys.readouterr().err
