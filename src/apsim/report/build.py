"""Building a report directory from saved runs (CSV files only, no simulation).

Writes ``comparison.csv`` and ``comparison.md`` (mean ± SD across seeds, ``basal`` first,
best value of each column in bold), ``paired.csv`` (each algorithm against ``basal`` on the
same episodes, bootstrap 95 % CI), ``learning_curves.png``, ``mean_bg_grid.png``,
``agp.png``, an ``index.md`` that puts them together, and ``report.json``, apsim's mark
that the directory is a report (only such a directory is rewritten without ``--overwrite``). Every file is built from the rows
in memory; nothing written here is read back.
"""

from __future__ import annotations

import math
import os
from collections import defaultdict
from pathlib import Path

import numpy as np

from apsim import __version__
from apsim.artifacts import plots
from apsim.artifacts.io import format_value, write_csv, write_json, write_text
from apsim.errors import InputError
from apsim.inputs import read_json
from apsim.report.collect import EvaluationRun, TrainingRun, scan_runs
from apsim.report.tables import (
    PAIRED_COLUMNS,
    PAIRED_METRICS,
    algorithm_rank,
    best_values,
    comparison_rows,
    group_evaluations,
    paired_rows,
)

STUDY_COLUMNS = ("tir_mean_trace", "tar_mean_trace", "tbr_mean_trace", "mu", "sigma", "tir_14", "tar_14", "tbr_14")
CONSENSUS_COLUMNS = ("tir_mean", "titr_mean", "tbr70_mean", "tbr54_mean", "tar180_mean", "tar250_mean",
                     "mean_bg_mean", "sd_bg_mean", "cv_mean", "gmi_mean", "lbgi_mean", "hbgi_mean",
                     "basal_mean_mean", "sigma_a_mean", "tdi_U_day_mean", "severe_hypo_episodes")
REPORT_RECORD = "report.json"
"""apsim's mark on a report directory: only a directory holding it may be rewritten."""
REPORT_FILES = ("index.md", "comparison.csv", "comparison.md", "paired.csv", "learning_curves.png",
                "mean_bg_grid.png", "agp.png")
FIGURE_CAPTIONS = (("learning_curves.png", "Learning curves"), ("mean_bg_grid.png", "Mean BG"),
                   ("agp.png", "Ambulatory glucose profile"))


_MARKDOWN_SPECIAL = str.maketrans({c: "\\" + c for c in "\\`*_{}[]()#+!|~"} | {"<": "&lt;", ">": "&gt;", "&": "&amp;"})


def md_escape(text: object) -> str:
    """``text`` as literal Markdown text: no emphasis, links, table cells or HTML from data."""
    return " ".join(str(text).split()).translate(_MARKDOWN_SPECIAL)


def _cell(row: dict, name: str, best: dict[tuple[float, str], float]) -> str:
    value = float(row[name])
    if math.isnan(value):
        return "–"
    sd = float(row[f"{name}_seed_sd"])
    text = f"{value:.2f}" if math.isnan(sd) else f"{value:.2f} ± {sd:.2f}"
    return f"**{text}**" if best.get((float(row["skip_prob"]), name)) == value else text


def markdown_table(rows: list[dict], columns: tuple[str, ...], best: dict[tuple[float, str], float]) -> str:
    head = "| algo | skip | n | " + " | ".join(columns) + " |"
    rule = "|" + "---|" * (3 + len(columns))
    body = [
        f"| {md_escape(r['algo'])} | {float(r['skip_prob']):g} | {r['n_seeds']} | " + " | ".join(_cell(r, c, best) for c in columns) + " |"
        for r in rows
    ]
    return "\n".join([head, rule, *body])


def comparison_markdown(rows: list[dict], level: int = 1) -> str:
    """The comparison tables under a heading of ``level`` (1 in comparison.md, 2 in index.md)."""
    best = best_values(rows)
    h, sub = "#" * level, "#" * (level + 1)
    return (
        f"{h} Comparison\n\nMean ± SD across training seeds (n = number of seeds). Best value of each column in bold "
        f"among the rows of the same skip probability (for mean glucose and GMI: closest to 108 mg/dL). "
        f"Insulin columns are not ranked.\n\n"
        f"{sub} Source-study metrics (mean trace, first 14 episodes)\n\n{markdown_table(rows, STUDY_COLUMNS, best)}\n\n"
        f"{sub} Consensus metrics (per-episode means)\n\n{markdown_table(rows, CONSENSUS_COLUMNS, best)}\n"
    )


def _as_stored(value: object) -> float:
    """``value`` as paired.csv stores it (6 significant digits), so that the index and the CSV
    round alike: formatting the unrounded value to 2 decimals can differ in the last digit."""
    return float(format_value(value))


def paired_markdown(rows: list[dict]) -> str:
    """The paired rows as a markdown table: difference [95 % CI] of each paired metric."""
    head = "| algo | skip | n | " + " | ".join(f"Δ{m} [95 % CI]" for m in PAIRED_METRICS) + " |"
    rule = "|" + "---|" * (3 + len(PAIRED_METRICS))
    body = []
    for r in rows:
        cells = []
        for m in PAIRED_METRICS:
            d, lo, hi = (_as_stored(r[f"{m}_{p}"]) for p in ("diff", "ci_low", "ci_high"))
            cells.append("–" if math.isnan(d) else f"{d:+.2f} [{lo:+.2f}, {hi:+.2f}]")
        body.append(f"| {md_escape(r['algo'])} | {_as_stored(r['skip_prob']):g} | {r['n_seeds']} | " + " | ".join(cells) + " |")
    return "\n".join([head, rule, *body])


def _panel_label(algo: str, skip: float, skips: set[float]) -> str:
    return algo if len(skips) == 1 else f"{algo} (skip {skip:g})"


def _glucose_panels(evaluations: list[EvaluationRun], order: list[str] | None) -> dict[str, np.ndarray]:
    groups = group_evaluations(evaluations, order)
    skips = {skip for _, skip in groups}
    return {_panel_label(a, s, skips): np.concatenate([r.bg_episodes() for r in runs]) for (a, s), runs in groups.items()}


def _curves(trainings: list[TrainingRun], order: list[str] | None) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    curves: dict[str, list] = defaultdict(list)
    rank = algorithm_rank(order)
    for run in sorted(trainings, key=lambda r: (rank(r.algo), r.seed)):
        curves[run.algo].append((run.steps, run.returns))
    return dict(curves)


def build_report(
    folders: list[Path], out: Path, *, overwrite: bool = False, title: str | None = None, order: list[str] | None = None
) -> dict[str, Path]:
    """Write the report of every run under ``folders`` into ``out``; returns the files written.

    Rows and panels list ``basal`` first, then the algorithms in ``order`` (for an
    experiment, its own order), then any others by name.
    """
    out = Path(out)
    check_report_dir(out, overwrite=overwrite)
    evaluations, trainings, left_out = scan_runs(folders)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"--out {out}: cannot create it ({err.strerror or type(err).__name__})") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise InputError(f"--out {out}: not writable")
    written: dict[str, Path] = {}
    title = title or "apsim report"

    rows = comparison_rows(evaluations, order) if evaluations else []
    paired: list[dict] = []
    if rows:
        header = list(rows[0])
        written["comparison.csv"] = write_csv(out / "comparison.csv", header, [[r[h] for h in header] for r in rows])
        written["comparison.md"] = write_text(out / "comparison.md", comparison_markdown(rows))
        paired = paired_rows(evaluations, order=order)
        written["paired.csv"] = write_csv(out / "paired.csv", PAIRED_COLUMNS, [[r[h] for h in PAIRED_COLUMNS] for r in paired])
        panels = _glucose_panels(evaluations, order)
        written["mean_bg_grid.png"] = plots.plot_mean_bg_grid(out / "mean_bg_grid.png", panels, f"{title}: mean BG ± 1 SD")
        written["agp.png"] = plots.plot_agp(out / "agp.png", panels, f"{title}: ambulatory glucose profile")
    if trainings:
        written["learning_curves.png"] = plots.plot_learning_curves(
            out / "learning_curves.png", _curves(trainings, order), f"{title}: training returns"
        )
    figures = [(name, caption) for name, caption in FIGURE_CAPTIONS if name in written]
    index = index_markdown(title, len(evaluations), len(trainings), rows, paired, figures,
                           [_relative(p, folders) for p in left_out])
    written["index.md"] = write_text(out / "index.md", index)
    written[REPORT_RECORD] = write_json(out / REPORT_RECORD,
                                        {"command": "report", "title": title, "files": sorted([*written, REPORT_RECORD])})
    return written


def check_report_dir(out: Path, *, overwrite: bool = False) -> None:
    """Refuse ``out`` unless it is missing, empty, or a report apsim wrote (its ``report.json``)."""
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a directory")
    if overwrite or not out.is_dir() or not any(out.iterdir()):
        return
    marker = out / REPORT_RECORD
    try:
        ours = read_json(marker).get("command") == "report"
    except (InputError, AttributeError):
        ours = False
    if not ours:
        raise InputError(f"--out {out}: not empty and not a report apsim wrote; choose another --out, "
                         "or pass --overwrite to write into it")


def _relative(path: Path, folders: list[Path]) -> str:
    for folder in folders:
        try:
            return Path(path).relative_to(folder).as_posix()
        except ValueError:
            continue
    return Path(path).as_posix()


def index_markdown(
    title: str, n_evaluations: int, n_trainings: int, rows: list[dict], paired: list[dict],
    figures: list[tuple[str, str]], left_out: list[str] = (),
) -> str:
    """index.md: the comparison tables, the paired table, the ``(file, caption)`` figures and
    the runs left out because they did not finish."""
    parts = [f"# {md_escape(title)}", "", f"Built by apsim {__version__} from saved CSVs of {n_evaluations} evaluation(s) "
             f"and {n_trainings} training run(s).", ""]
    if rows:
        parts += [comparison_markdown(rows, level=2), ""]
    if paired:
        parts += ["## Paired against basal", "",
                  "Mean per-episode difference (algorithm − basal, percentage points) on the same evaluation "
                  "episodes, with a bootstrap 95 % CI.", "", paired_markdown(paired), ""]
    for name, caption in figures:
        parts += [f"## {caption}", "", f"![{caption}]({name})", ""]
    if left_out:
        parts += ["## Left out", "", f"{len(left_out)} run(s) did not finish (a training in progress or "
                  "stopped, or files missing) and are not in this report:", "",
                  *(f"- {md_escape(p)}" for p in left_out), ""]
    return "\n".join(parts)
