"""Figures for runs, evaluations and reports, written as PNG files.

Every figure comes as a pair. ``draw_*(...)`` takes plain numpy arrays (it never reads a
CSV and never simulates) and returns one :class:`~matplotlib.figure.Figure`, drawn with
matplotlib's object-oriented API on an Agg canvas (no pyplot, so no global figure state and
no GUI backend); tests inspect what it plotted. ``plot_*(path, ...)`` draws the same figure
and writes it as PNG through :func:`apsim.artifacts.io.atomic_write`. Bad input fails in
the draw, before any file is opened, and a failed save never leaves a partial PNG behind:
an existing PNG is only replaced by a complete one.

Units follow the package's public interface: glucose in mg/dL, basal rate in mU/min,
boluses in mU (labelled in U), carbohydrates in g. Inputs give time in minutes; the axes
show hours. Wherever glucose is drawn, dashed lines mark 70 and 180 mg/dL, the bounds of
the target range (70 <= g <= 180 is "in range").

Spreads across episodes or seeds are standard deviations with ddof 1, as everywhere else
in apsim (SPEC section 6); with a single episode or seed no band is drawn.

Report figures that compare several scenarios (the arms of an experiment) either give each
scenario its own column of panels (:func:`draw_eval_curves`, :func:`draw_patient_tir`) or carry the scenario in the
panel title or legend label that the caller passes.
"""

from __future__ import annotations

import math
import operator
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import ArrayLike

from apsim.artifacts.io import atomic_write

__all__ = [
    "agp_window",
    "agp_window_text",
    "draw_agp",
    "draw_eval_curves",
    "draw_learning_curve",
    "draw_learning_curves",
    "draw_mean_bg",
    "draw_mean_bg_grid",
    "draw_patient_tir",
    "draw_test_episode",
    "moving_average",
    "plot_agp",
    "plot_eval_curves",
    "plot_learning_curve",
    "plot_learning_curves",
    "plot_mean_bg",
    "plot_mean_bg_grid",
    "plot_patient_tir",
    "plot_test_episode",
]

DPI = 100
LOW_MGDL = 70.0
HIGH_MGDL = 180.0
AGP_PERCENTILES = (5, 25, 50, 75, 95)

_GLUCOSE_LABEL = "glucose (mg/dL)"
_TIME_LABEL = "time (h)"
_BG_COLOUR = "tab:blue"
_RANGE_COLOUR = "tab:green"


# ----------------------------------------------------------------------------- helpers


def moving_average(x: ArrayLike, window: int) -> np.ndarray:
    """Trailing moving average with the same length as ``x``.

    ``out[i]`` is the mean of ``x[max(0, i - window + 1) : i + 1]``: the first
    ``window - 1`` values average over the (shorter) expanding prefix, later values over the
    last ``window`` samples. A NaN affects only the ``window`` outputs whose span holds it.
    """
    values = np.asarray(x, dtype=float)
    if values.ndim != 1:
        raise ValueError(f"moving_average expects a 1-D array, got shape {values.shape}")
    w = operator.index(window)
    if w < 1:
        raise ValueError(f"window must be >= 1, got {w}")
    n = values.size
    if n == 0:
        return values.copy()
    sums = np.convolve(values, np.ones(min(w, n)))[:n]
    counts = np.minimum(np.arange(1, n + 1), w)
    return sums / counts


def _default_window(n: int) -> int:
    return max(1, n // 20)


def _vector(name: str, values: ArrayLike, length: int | None = None) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {array.shape}")
    if length is not None and array.size != length:
        raise ValueError(f"{name} has length {array.size}, expected {length} (one per minute)")
    return array


def _episodes(name: str, values: ArrayLike) -> np.ndarray:
    """BG episodes as a float array of shape (n_episodes, n_minutes); 1-D means one episode."""
    array = np.asarray(values, dtype=float)
    if array.ndim == 1:
        array = array[np.newaxis, :]
    if array.ndim != 2:
        raise ValueError(f"{name} must have shape (n_episodes, n_minutes), got {array.shape}")
    if array.shape[0] == 0 or array.shape[1] == 0:
        raise ValueError(f"{name} holds no glucose values (shape {array.shape})")
    return array


def _new_figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _save(figure: Figure, path: str | os.PathLike[str]) -> Path:
    """Write ``figure`` to ``path`` as PNG, atomically (see :func:`atomic_write`)."""
    return atomic_write(Path(path), lambda f: figure.savefig(f, format="png", dpi=DPI))


def _glucose_guides(ax, *, band: bool = True, label: bool = True) -> None:
    """Dashed 70 and 180 mg/dL lines, optionally over a lightly shaded 70-180 band."""
    if band:
        ax.axhspan(LOW_MGDL, HIGH_MGDL, color=_RANGE_COLOUR, alpha=0.08, lw=0)
    ax.axhline(LOW_MGDL, color="tab:red", ls="--", lw=0.9,
               label="70 mg/dL" if label else None)
    ax.axhline(HIGH_MGDL, color="tab:orange", ls="--", lw=0.9,
               label="180 mg/dL" if label else None)


def _no_data(ax, message: str = "no data", y: float = 0.5) -> None:
    ax.text(0.5, y, message, transform=ax.transAxes, ha="center", va="center",
            fontsize=12, color="0.4")


def _empty_figure(title: str, xlabel: str, ylabel: str) -> Figure:
    """A small figure with one labelled, empty axes that says "no data"."""
    figure = _new_figure(6.0, 3.5)
    ax = figure.subplots()
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    _no_data(ax)
    return figure


def _mean_sd(bg: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """Mean per minute across episodes and the SD (ddof 1), or None for one episode."""
    mean = bg.mean(axis=0)
    sd = bg.std(axis=0, ddof=1) if bg.shape[0] > 1 else None
    return mean, sd


def _draw_mean_band(ax, hours: np.ndarray, bg: np.ndarray, *, label: bool) -> None:
    mean, sd = _mean_sd(bg)
    if sd is not None:
        ax.fill_between(hours, mean - sd, mean + sd, color=_BG_COLOUR, alpha=0.25, lw=0,
                        label="±1 SD across episodes (ddof 1)" if label else None)
    ax.plot(hours, mean, color=_BG_COLOUR, lw=1.4,
            label=f"mean BG ({bg.shape[0]} episodes)" if label else None)


def _grid_shape(n: int, ncols: int | None = None) -> tuple[int, int]:
    if ncols is None:
        ncols = math.ceil(math.sqrt(n))
    ncols = max(1, min(operator.index(ncols), n))
    return math.ceil(n / ncols), ncols


def _panel_grid(n: int, title: str, ncols: int | None = None):
    """A figure with a shared-axes grid of ``n`` subplots (``ncols`` columns, default about
    √n); unused cells are hidden."""
    nrows, ncols = _grid_shape(n, ncols)
    figure = _new_figure(min(3.4 * ncols + 0.6, 14.0), min(2.5 * nrows + 0.8, 12.0))
    axes = figure.subplots(nrows, ncols, sharex=True, sharey=True, squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    figure.suptitle(title)
    return figure, axes


def _label_grid(axes, n: int, xlabel: str, ylabel: str) -> None:
    ncols = axes.shape[1]
    for k, ax in enumerate(axes.flat[:n]):
        # The last visible subplot in each column carries the x label (and tick labels).
        if k + ncols >= n:
            ax.set_xlabel(xlabel)
            ax.xaxis.set_tick_params(labelbottom=True)
        if k % ncols == 0:
            ax.set_ylabel(ylabel)


def _colours(n: int) -> list:
    cmap = matplotlib.colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


# ----------------------------------------------------------------------------- figures


def draw_test_episode(
    minutes: ArrayLike,
    bg: ArrayLike,
    basal: ArrayLike,
    carbs: ArrayLike,
    title: str,
    cgm: ArrayLike | None = None,
    bolus: ArrayLike | None = None,
) -> Figure:
    """One evaluation episode: glucose above, insulin actions below, on a time axis in h.

    Upper panel: plasma glucose ``bg`` (mg/dL) at each ``minute``, the optional sensor
    reading ``cgm`` (mg/dL) as a thin line, the 70-180 mg/dL target range shaded between
    dashed 70 and 180 lines, and a marker on the glucose trace at every minute with
    ``carbs > 0``, annotated with the meal's grams. Lower panel (same time axis): the basal
    rate ``basal`` (mU/min) as a step function, each value held over [minute, minute + 1),
    and, if ``bolus`` (mU per minute row) is given, a marker at every bolus annotated in U.
    All arrays are 1-D with one entry per minute.
    """
    t_min = _vector("minutes", minutes)
    n = t_min.size
    if n == 0:
        raise ValueError("minutes is empty: nothing to plot")
    bg_v = _vector("bg", bg, n)
    basal_v = _vector("basal", basal, n)
    carbs_v = _vector("carbs", carbs, n)
    cgm_v = None if cgm is None else _vector("cgm", cgm, n)
    bolus_v = None if bolus is None else _vector("bolus", bolus, n)

    hours = t_min / 60.0
    figure = _new_figure(9.0, 5.5)
    ax_bg, ax_ins = figure.subplots(2, 1, sharex=True, height_ratios=(2.2, 1.0))
    ax_bg.set_title(title)

    _glucose_guides(ax_bg)
    ax_bg.plot(hours, bg_v, color=_BG_COLOUR, lw=1.4, label="plasma BG")
    if cgm_v is not None:
        ax_bg.plot(hours, cgm_v, color="0.35", lw=0.6, alpha=0.8, label="CGM")
    meals = np.flatnonzero(carbs_v > 0)
    if meals.size:
        ax_bg.plot(hours[meals], bg_v[meals], ls="none", marker="o", ms=6,
                   mfc="white", mec="tab:brown", mew=1.5, label="meal")
        for i in meals:
            ax_bg.annotate(f"{carbs_v[i]:.0f} g", (hours[i], bg_v[i]), xytext=(0, 8),
                           textcoords="offset points", ha="center", va="bottom",
                           fontsize=8, color="tab:brown")
    ax_bg.set_ylabel(_GLUCOSE_LABEL)
    ax_bg.margins(y=0.12)
    ax_bg.legend(loc="upper right", fontsize=8, ncols=2)

    # The last input is held over [last minute, last minute + 1), so extend the step by one.
    step_x = np.append(hours, hours[-1] + 1.0 / 60.0)
    step_y = np.append(basal_v, basal_v[-1])
    ax_ins.step(step_x, step_y, where="post", color="tab:purple", lw=1.2, label="basal")
    if bolus_v is not None:
        boluses = np.flatnonzero(bolus_v > 0)
        if boluses.size:
            marks = ax_ins.get_xaxis_transform()  # x in data (h), y in axes fraction
            ax_ins.plot(hours[boluses], np.full(boluses.size, 0.85), transform=marks,
                        ls="none", marker="v", ms=7, color="tab:cyan", label="bolus")
            for i in boluses:
                ax_ins.annotate(f"{bolus_v[i] / 1000.0:.1f} U", (hours[i], 0.85),
                                xycoords=marks, xytext=(5, 0), textcoords="offset points",
                                ha="left", va="center", fontsize=8, color="tab:cyan")
            ax_ins.legend(loc="upper left", fontsize=8)
    finite = basal_v[np.isfinite(basal_v)]
    top = float(finite.max()) if finite.size and finite.max() > 0 else 1.0
    ax_ins.set_ylim(bottom=0.0, top=top * 1.35)
    ax_ins.set_ylabel("basal rate (mU/min)")
    ax_ins.set_xlabel(_TIME_LABEL)
    ax_ins.set_xlim(hours[0], step_x[-1])
    return figure


def draw_mean_bg(minutes: ArrayLike, bg_episodes: ArrayLike, title: str) -> Figure:
    """Mean plasma glucose per minute across episodes, with a ±1 SD band.

    ``bg_episodes`` has shape (n_episodes, n_minutes) in mg/dL (a 1-D array is one episode)
    and ``minutes`` gives the minute of each column. The line is the mean across episodes
    at each minute; the band is ±1 SD across episodes (ddof 1, omitted for one episode).
    Dashed lines mark 70 and 180 mg/dL. Time is shown in h.
    """
    bg = _episodes("bg_episodes", bg_episodes)
    t_min = _vector("minutes", minutes, bg.shape[1])
    hours = t_min / 60.0

    figure = _new_figure(8.0, 4.0)
    ax = figure.subplots()
    _glucose_guides(ax, band=False)
    _draw_mean_band(ax, hours, bg, label=True)
    ax.set_title(title)
    ax.set_xlabel(_TIME_LABEL)
    ax.set_ylabel(_GLUCOSE_LABEL)
    ax.set_xlim(hours[0], hours[-1])
    ax.legend(loc="upper right", fontsize=8)
    return figure


def draw_learning_curve(
    steps: ArrayLike,
    returns: ArrayLike,
    title: str,
    window: int | None = None,
) -> Figure:
    """Episode returns of one training run against the training step.

    ``steps[i]`` is the environment step at which episode ``i`` ended and ``returns[i]``
    its undiscounted return (reward units). The raw returns are a thin light line; the
    bold line is their trailing moving average over ``window`` episodes (default
    ``max(1, n // 20)``, see :func:`moving_average`). With no episode the figure says
    "no data"; with one episode it shows that point and says there is nothing to smooth.
    """
    step_v = _vector("steps", steps)
    return_v = _vector("returns", returns, step_v.size)
    n = step_v.size
    w = _default_window(n) if window is None else operator.index(window)
    if w < 1:
        raise ValueError(f"window must be >= 1, got {w}")

    figure = _new_figure(7.0, 4.0)
    ax = figure.subplots()
    ax.set_title(title)
    ax.set_xlabel("training step")
    ax.set_ylabel("episode return")
    if n == 0:
        _no_data(ax, "no data: no finished episode")
    elif n == 1:
        ax.plot(step_v, return_v, ls="none", marker="o", color="tab:blue",
                label="episode return")
        _no_data(ax, "no data to smooth: one episode only", y=0.85)
        ax.legend(loc="lower right", fontsize=8)
    else:
        order = np.argsort(step_v, kind="stable")
        step_v, return_v = step_v[order], return_v[order]
        ax.plot(step_v, return_v, color="tab:blue", lw=0.6, alpha=0.35,
                label="episode return")
        ax.plot(step_v, moving_average(return_v, w), color="tab:blue", lw=1.8,
                label=f"moving average ({w} episodes)")
        ax.legend(loc="lower right", fontsize=8)
    return figure


def draw_learning_curves(
    curves: Mapping[str, Sequence[tuple[ArrayLike, ArrayLike]]],
    title: str,
) -> Figure:
    """Smoothed learning curves of several algorithms, mean and ±1 SD across seeds.

    ``curves`` maps an algorithm name to one ``(steps, returns)`` pair per training seed
    (episode-end training steps and episode returns). Each seed's returns are smoothed
    with a trailing moving average over ``max(1, n // 20)`` episodes and linearly
    interpolated onto a common grid of 200 steps spanning the range all of that
    algorithm's seeds cover (no extrapolation). The line is the mean across seeds, the band
    ±1 SD across seeds (ddof 1, omitted for one seed); one colour per algorithm. Seeds with
    no episode are skipped; if an algorithm's seeds share no step range, each seed is drawn
    as a thin line instead.
    """
    prepared: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    for algo, runs in curves.items():
        seeds = []
        for k, (steps, returns) in enumerate(runs):
            step_v = _vector(f"{algo} seed {k} steps", steps)
            return_v = _vector(f"{algo} seed {k} returns", returns, step_v.size)
            if step_v.size == 0:
                continue
            order = np.argsort(step_v, kind="stable")
            step_v, return_v = step_v[order], return_v[order]
            seeds.append((step_v, moving_average(return_v, _default_window(step_v.size))))
        if seeds:
            prepared[str(algo)] = seeds

    figure = _new_figure(8.0, 4.5)
    ax = figure.subplots()
    ax.set_title(title)
    ax.set_xlabel("training step")
    ax.set_ylabel("episode return (smoothed)")
    if not prepared:
        _no_data(ax)
        return figure

    for colour, (algo, seeds) in zip(_colours(len(prepared)), prepared.items()):
        lo = max(s[0] for s, _ in seeds)
        hi = min(s[-1] for s, _ in seeds)
        if len(seeds) > 1 and hi <= lo:
            for k, (s, r) in enumerate(seeds):
                ax.plot(s, r, color=colour, lw=0.8,
                        label=f"{algo} (seeds do not overlap)" if k == 0 else None)
            continue
        if hi <= lo:  # one seed with a single episode
            grid = np.array([lo])
        else:
            grid = np.linspace(lo, hi, 200)
        stacked = np.vstack([np.interp(grid, s, r) for s, r in seeds])
        mean = stacked.mean(axis=0)
        n_seeds = stacked.shape[0]
        if n_seeds > 1:
            sd = stacked.std(axis=0, ddof=1)
            ax.fill_between(grid, mean - sd, mean + sd, color=colour, alpha=0.2, lw=0)
        plural = "seed" if n_seeds == 1 else "seeds"
        ax.plot(grid, mean, color=colour, lw=1.6, marker="o" if grid.size == 1 else None,
                label=f"{algo} ({n_seeds} {plural})")
    ax.legend(loc="lower right", fontsize=8, title="mean ± 1 SD across seeds",
              title_fontsize=8)
    return figure


def draw_mean_bg_grid(panels: Mapping[str, ArrayLike], title: str, *, ncols: int | None = None) -> Figure:
    """Small multiples of mean glucose per minute, one panel per label.

    ``panels`` maps a label (the subplot title, e.g. an algorithm) to an array of shape
    (n_episodes, n_minutes) of plasma glucose in mg/dL, column j being minute j. Each
    panel shows the mean across episodes with a ±1 SD band (ddof 1, omitted for one
    episode) and dashed 70 and 180 mg/dL lines; all panels share their axes, time in h.
    Panels fill a grid of ``ncols`` columns row by row (default about √n; a report of
    several scenarios gives one row per scenario). With no panel the figure says "no data".
    """
    data = {str(label): _episodes(f"panel {label!r}", bg) for label, bg in panels.items()}
    if not data:
        return _empty_figure(title, _TIME_LABEL, _GLUCOSE_LABEL)

    figure, axes = _panel_grid(len(data), title, ncols)
    for k, (ax, (label, bg)) in enumerate(zip(axes.flat, data.items())):
        hours = np.arange(bg.shape[1]) / 60.0
        _glucose_guides(ax, band=False, label=k == 0)
        _draw_mean_band(ax, hours, bg, label=False)
        ax.set_title(f"{label} (n={bg.shape[0]})", fontsize=10)
    axes.flat[0].set_xlim(0.0, max((bg.shape[1] - 1) / 60.0 for bg in data.values()) or 1.0)
    _label_grid(axes, len(data), _TIME_LABEL, _GLUCOSE_LABEL)
    axes.flat[0].legend(loc="upper right", fontsize=7)
    return figure


def agp_window(
    minutes_total: int, start_clock_min: int = 0, minutes_per_day: int = 1440
) -> tuple[np.ndarray, np.ndarray]:
    """The minutes of an episode that the AGP shows, and their clock times.

    An episode of ``minutes_total`` minutes that starts at clock minute ``start_clock_min``
    (apsim's episodes start at 00:00) is shown over its last ``minutes_per_day`` minutes, so
    that each clock time appears once and a longer episode's artificial steady start is
    left out; a shorter episode is shown whole. Returns ``(index,
    clock)``: the episode minutes, ascending, and each one's minute of the day in
    ``[0, minutes_per_day)``. For a 2160-minute episode: minutes 720..2159 at clock minutes
    720..1439 and then 0..719 (12:00 on day 1 to 12:00 on day 2).
    """
    n, mpd = operator.index(minutes_total), operator.index(minutes_per_day)
    if n < 1 or mpd < 1:
        raise ValueError(f"minutes_total and minutes_per_day must be >= 1, got {n} and {mpd}")
    index = np.arange(max(0, n - mpd), n)
    return index, (operator.index(start_clock_min) + index) % mpd


def agp_window_text(minutes_total: int, start_clock_min: int = 0) -> str:
    """:func:`agp_window` of a day of 1440 minutes in words, e.g. "last 24 h of each episode
    (12:00 day 1 to 12:00 day 2)" for 2160 minutes, or "all of each episode (00:00 day 1
    to 10:00 day 1)" for 600."""
    index, _ = agp_window(minutes_total, start_clock_min)

    def clock(minute: int) -> str:
        day, of_day = divmod(start_clock_min + minute, 1440)
        return f"{of_day // 60:02d}:{of_day % 60:02d} day {day + 1}"

    span = f"{clock(int(index[0]))} to {clock(int(index[-1]) + 1)}"
    return f"last 24 h of each episode ({span})" if index[0] > 0 else f"all of each episode ({span})"


def _agp_percentiles(
    bg: np.ndarray, minutes_per_day: int, bin_minutes: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Time-of-day bin centres (min) and the AGP_PERCENTILES of glucose in each bin.

    Column j of ``bg`` is minute j; it is folded onto minute of day ``j % minutes_per_day``,
    and the minutes of day are grouped into consecutive bins of ``bin_minutes``. Each bin's
    percentiles pool every reading of every episode and day that falls in it. Returns
    ``(centres, p)`` with ``p`` of shape (len(AGP_PERCENTILES), n_bins); bins that no
    reading reaches are NaN.
    """
    n_episodes, n_minutes = bg.shape
    n_days = math.ceil(n_minutes / minutes_per_day)
    n_bins = minutes_per_day // bin_minutes
    padded = np.full((n_episodes, n_days * minutes_per_day), np.nan)
    padded[:, :n_minutes] = bg
    # (episodes, days, bins, minutes in bin) -> (bins, every reading that falls in the bin)
    pooled = padded.reshape(n_episodes, n_days, n_bins, bin_minutes)
    pooled = pooled.transpose(2, 0, 1, 3).reshape(n_bins, -1)
    out = np.full((len(AGP_PERCENTILES), n_bins), np.nan)
    seen = ~np.all(np.isnan(pooled), axis=1)
    out[:, seen] = np.nanpercentile(pooled[seen], AGP_PERCENTILES, axis=1)
    centres = (np.arange(n_bins) + 0.5) * bin_minutes if bin_minutes > 1 else np.arange(n_bins)
    return centres.astype(float), out


def draw_agp(
    panels: Mapping[str, ArrayLike],
    title: str,
    minutes_per_day: int = 1440,
    *,
    bin_minutes: int = 15,
    ncols: int | None = None,
) -> Figure:
    """Ambulatory glucose profile (AGP) per label, over the time of day.

    ``panels`` maps a label to plasma glucose of shape (n_episodes, n_minutes) in mg/dL,
    column j being minute j from the episode start (taken as midnight). Only the last
    ``minutes_per_day`` minutes of each episode are drawn (all of a shorter one, see
    :func:`agp_window`), each reading at its time of day, so that every clock time holds at
    most one reading per episode: a 36-hour episode is shown from 12:00 on day 1 to 12:00 on
    day 2, without its steady start. The readings of all episodes are pooled into
    time-of-day bins of ``bin_minutes`` (15 min by default, as AGP reports bin their data;
    1 gives one bin per minute, which must divide ``minutes_per_day``). Per bin the 5th,
    25th, 50th, 75th and 95th percentiles are drawn at the bin centre: a light
    5-95 % band, a darker 25-75 % band and the median line. Dashed lines mark 70 and
    180 mg/dL; the x axis is the time of day in h (0-24 for 1440 min/day); panels share
    their axes, in a grid of ``ncols`` columns (as :func:`draw_mean_bg_grid`). With no
    panel the figure says "no data".
    """
    mpd = operator.index(minutes_per_day)
    width = operator.index(bin_minutes)
    if mpd < 1:
        raise ValueError(f"minutes_per_day must be >= 1, got {mpd}")
    if width < 1 or mpd % width:
        raise ValueError(f"bin_minutes must be >= 1 and divide {mpd}, got {width}")
    data = {str(label): _episodes(f"panel {label!r}", bg) for label, bg in panels.items()}
    day_hours = mpd / 60.0
    if not data:
        return _empty_figure(title, "time of day (h)", _GLUCOSE_LABEL)

    figure, axes = _panel_grid(len(data), title, ncols)
    for k, (ax, (label, bg)) in enumerate(zip(axes.flat, data.items())):
        index, clock = agp_window(bg.shape[1], 0, mpd)
        day = np.full((bg.shape[0], mpd), np.nan)
        day[:, clock] = bg[:, index]
        centres, (p5, p25, p50, p75, p95) = _agp_percentiles(day, mpd, width)
        hours = centres / 60.0
        first = k == 0
        _glucose_guides(ax, band=False, label=first)
        ax.fill_between(hours, p5, p95, color=_BG_COLOUR, alpha=0.18, lw=0,
                        label="5-95 %" if first else None)
        ax.fill_between(hours, p25, p75, color=_BG_COLOUR, alpha=0.40, lw=0,
                        label="25-75 %" if first else None)
        ax.plot(hours, p50, color="navy", lw=1.3, label="median" if first else None)
        ax.set_title(f"{label} (n={bg.shape[0]})", fontsize=10)
    first_ax = axes.flat[0]
    first_ax.set_xlim(0.0, day_hours)
    if mpd == 1440:
        first_ax.set_xticks(np.arange(0, 25, 6))
    _label_grid(axes, len(data), "time of day (h)", _GLUCOSE_LABEL)
    first_ax.legend(loc="upper right", fontsize=7, ncols=2)
    return figure


def _eval_means(name: str, run: Sequence[ArrayLike]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(steps, mean TIR, mean TBR) per evaluation step of one seed's eval-curve rows."""
    if len(run) != 3:
        raise ValueError(f"{name} must be (steps, tir, tbr70), got {len(run)} arrays")
    step_v = _vector(f"{name} steps", run[0])
    tir_v = _vector(f"{name} tir", run[1], step_v.size)
    tbr_v = _vector(f"{name} tbr70", run[2], step_v.size)
    steps, inverse = np.unique(step_v, return_inverse=True)
    counts = np.bincount(inverse, minlength=steps.size)
    return (steps, np.bincount(inverse, tir_v, steps.size) / counts, np.bincount(inverse, tbr_v, steps.size) / counts)


def draw_eval_curves(
    panels: Mapping[str, Mapping[str, Sequence[Sequence[ArrayLike]]]],
    title: str,
) -> Figure:
    """Greedy evaluation during training: TIR (upper row) and TBR < 70 (lower row) against the step.

    ``panels`` maps a column title (a scenario; an empty string for none) to a mapping of
    algorithm name to one ``(steps, tir, tbr70)`` triple per training seed: the rows of
    that seed's ``eval_curve.csv``, one per (evaluation step, episode), TIR and TBR in %.
    Each seed is first averaged over its episodes at each step. The line is the mean across
    seeds at the steps every seed reached, the band ±1 SD across seeds (ddof 1, omitted for
    one seed); if the seeds share no step, each seed is drawn as a thin line. One column per
    scenario, the TIR and TBR rows share their y axes, and an algorithm keeps its colour in
    every column. Seeds without rows are skipped; with no data the figure says "no data".
    """
    prepared: dict[str, dict[str, list]] = {}
    for column, algos in panels.items():
        kept = {}
        for algo, runs in algos.items():
            seeds = [_eval_means(f"{column} {algo} seed {k}", run) for k, run in enumerate(runs)]
            seeds = [s for s in seeds if s[0].size]
            if seeds:
                kept[str(algo)] = seeds
        if kept:
            prepared[str(column)] = kept
    if not prepared:
        return _empty_figure(title, "training step", "TIR 70-180 (%)")

    names = list(dict.fromkeys(algo for algos in prepared.values() for algo in algos))
    colour = dict(zip(names, _colours(len(names))))
    ncols = len(prepared)
    figure = _new_figure(min(4.6 * ncols + 1.0, 20.0), 5.8)
    axes = figure.subplots(2, ncols, sharex=True, sharey="row", squeeze=False, height_ratios=(1.6, 1.0))
    figure.suptitle(title)
    for j, (column, algos) in enumerate(prepared.items()):
        ax_tir, ax_tbr = axes[0, j], axes[1, j]
        if column:
            ax_tir.set_title(column, fontsize=10)
        for algo, seeds in algos.items():
            common = seeds[0][0]
            for steps, _, _ in seeds[1:]:
                common = np.intersect1d(common, steps)
            n_seeds = len(seeds)
            plural = "seed" if n_seeds == 1 else "seeds"
            if common.size == 0:
                for k, (steps, tir, tbr) in enumerate(seeds):
                    label = f"{algo} (seeds do not overlap)" if k == 0 else None
                    ax_tir.plot(steps, tir, color=colour[algo], lw=0.8, label=label)
                    ax_tbr.plot(steps, tbr, color=colour[algo], lw=0.8)
                continue
            for ax, row in ((ax_tir, 1), (ax_tbr, 2)):
                stacked = np.vstack([s[row][np.isin(s[0], common)] for s in seeds])
                mean = stacked.mean(axis=0)
                if n_seeds > 1:
                    sd = stacked.std(axis=0, ddof=1)
                    ax.fill_between(common, mean - sd, mean + sd, color=colour[algo], alpha=0.2, lw=0)
                ax.plot(common, mean, color=colour[algo], lw=1.6, marker="o" if common.size <= 12 else None, ms=3,
                        label=f"{algo} ({n_seeds} {plural})" if row == 1 else None)
        ax_tir.axhline(100.0, color="0.6", lw=0.6, ls=":")
        ax_tbr.axhline(0.0, color="0.6", lw=0.6, ls=":")
        ax_tbr.set_xlabel("training step")
        ax_tir.legend(loc="lower right", fontsize=8, title="mean ± 1 SD across seeds", title_fontsize=8)
    axes[0, 0].set_ylabel("TIR 70-180 (%)")
    axes[1, 0].set_ylabel("TBR <70 (%)")
    return figure


def draw_patient_tir(panels: Mapping[str, Mapping[str, ArrayLike]], title: str) -> Figure:
    """TIR per patient: one strip of points per algorithm, one point per patient, so that
    outliers show beside the median.

    ``panels`` maps a panel title (a scenario; an empty string for none) to a mapping of
    algorithm label to the TIR [%] of each patient (its mean over its episodes), in the
    patients' order. One panel per scenario, side by side and sharing the y axis. In a
    panel, algorithm j's points lie at x = j, spread over j ± 0.3 by the patient's position
    in the list, so that a patient keeps its offset in every strip; a black bar across the
    strip marks the median over patients. The x tick labels carry the number of patients.
    NaN values are left out; with no data the figure says "no data".
    """
    prepared: dict[str, dict[str, np.ndarray]] = {}
    for column, algos in panels.items():
        kept = {str(algo): _vector(f"{column} {algo} TIR", tir) for algo, tir in algos.items()}
        kept = {algo: tir for algo, tir in kept.items() if np.isfinite(tir).any()}
        if kept:
            prepared[str(column)] = kept
    ylabel = "TIR 70-180 mg/dL (% of time)"
    if not prepared:
        return _empty_figure(title, "algorithm", ylabel)

    names = list(dict.fromkeys(algo for algos in prepared.values() for algo in algos))
    colour = dict(zip(names, _colours(len(names))))
    ncols = len(prepared)
    widest = max(len(algos) for algos in prepared.values())
    figure = _new_figure(min(ncols * max(3.6, 1.0 * widest + 1.2) + 0.6, 20.0), 4.8)
    axes = figure.subplots(1, ncols, sharey=True, squeeze=False)[0]
    figure.suptitle(title)
    for k, (ax, (column, algos)) in enumerate(zip(axes, prepared.items())):
        for j, (algo, tir) in enumerate(algos.items()):
            offsets = np.linspace(-0.3, 0.3, tir.size) if tir.size > 1 else np.zeros(1)
            shown = np.isfinite(tir)
            ax.plot(j + offsets[shown], tir[shown], ls="none", marker="o", ms=5, alpha=0.8, color=colour[algo],
                    label=algo)
            median = float(np.median(tir[shown]))
            ax.plot([j - 0.38, j + 0.38], [median, median], color="black", lw=2.0, label=f"{algo} median")
        ax.set_xticks(range(len(algos)),
                      [f"{algo}\n(n={int(np.isfinite(tir).sum())})" for algo, tir in algos.items()], fontsize=8)
        ax.set_xlim(-0.6, len(algos) - 0.4)
        ax.set_xlabel("algorithm")
        if column:
            ax.set_title(column, fontsize=10)
        if k == 0:
            ax.set_ylabel(ylabel)
            ax.legend([ax.lines[1]], ["median over patients"], loc="lower right", fontsize=8)
    axes[0].margins(y=0.08)
    return figure


def _writer(draw):
    """``plot_*(path, *args, **kwargs)``: write what ``draw(*args, **kwargs)`` draws to ``path``
    as PNG (atomically) and return the path."""

    def plot(path: str | os.PathLike[str], *args, **kwargs) -> Path:
        return _save(draw(*args, **kwargs), path)

    plot.__name__ = plot.__qualname__ = draw.__name__.replace("draw_", "plot_", 1)
    plot.__doc__ = f"Write :func:`{draw.__name__}` to ``path`` as PNG; returns the path written."
    return plot


plot_test_episode = _writer(draw_test_episode)
plot_mean_bg = _writer(draw_mean_bg)
plot_learning_curve = _writer(draw_learning_curve)
plot_learning_curves = _writer(draw_learning_curves)
plot_mean_bg_grid = _writer(draw_mean_bg_grid)
plot_agp = _writer(draw_agp)
plot_eval_curves = _writer(draw_eval_curves)
plot_patient_tir = _writer(draw_patient_tir)
