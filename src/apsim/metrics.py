"""Glycemic and insulin metrics of an evaluation (SPEC section 6).

Every function here is pure numpy and loop-free over minutes. Inputs are one-minute
samples arranged as arrays of shape ``(n_episodes, n_minutes)``:

- ``bg``: plasma glucose in mg/dL at the start of each minute (must be > 0);
- ``basal``: basal insulin rate in mU/min, held over each minute;
- ``bolus``: bolus insulin in mU delivered within each minute.

The episode-level functions require 2-D input, even for a single episode (pass
``bg[None, :]``); the small helpers :func:`time_in_range`, :func:`time_below`,
:func:`time_above` and :func:`risk_index` work along the last axis of any array.

Sources:

- Battelino T. et al. (2019), "Clinical targets for continuous glucose monitoring data
  interpretation: recommendations from the international consensus on time in range",
  Diabetes Care 42(8):1593-1603 -- TIR 70-180, TBR < 70 and < 54, TAR > 180 and > 250,
  CV, and the 14-day minimum of data.
- Kovatchev B. P. et al. (1997, 1998, 2006) -- the symmetrised glucose scale
  f(g) = 1.509 (ln(g)^1.084 - 5.381) and the risk r = 10 f^2, giving LBGI and HBGI.
- Bergenstal R. M. et al. (2018), "Glucose management indicator (GMI)", Diabetes Care
  41(11):2275-2280 -- GMI (%) = 3.31 + 0.02392 * mean glucose (mg/dL).
- Danne T. et al. (2017), "International consensus on use of continuous glucose
  monitoring", Diabetes Care 40(12):1631-1640, and Battelino 2019 -- hypoglycaemia
  events: >= 15 consecutive minutes below 70 (level 1) or 54 mg/dL (level 2), ended by
  >= 15 consecutive minutes at or above the threshold (see :func:`hypo_events`).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "CONSENSUS_COLUMNS",
    "EVENT_COLUMNS",
    "EPISODE_COLUMNS",
    "SUMMARY_COLUMNS",
    "MEAN_TRACE_COLUMNS",
    "FIRST_N_COLUMNS",
    "time_in_range",
    "time_below",
    "time_above",
    "risk_index",
    "hypo_events",
    "episode_metrics",
    "mean_trace_metrics",
    "first_n_metrics",
    "summary",
]

MINUTES_PER_DAY = 1440
SAMPLE_MINUTES = 1.0
MU_PER_U = 1000.0

RANGE_LOW = 70.0
RANGE_HIGH = 180.0
TIGHT_HIGH = 140.0
SEVERE_LOW = 54.0
VERY_HIGH = 250.0
CLINICAL_MIN_EPISODES = 14
EVENT_MIN_MINUTES = 15

CONSENSUS_COLUMNS: tuple[str, ...] = (
    "tir",
    "titr",
    "tbr70",
    "tbr54",
    "tar180",
    "tar250",
    "mean_bg",
    "sd_bg",
    "cv",
    "gmi",
    "lbgi",
    "hbgi",
    "basal_mean",
    "sigma_a",
    "tdi_U_day",
)
"""Per-episode metrics summarised by their mean and SD across episodes, in the order of
``episodes.csv`` and ``summary.csv`` (``<name>_mean``, ``<name>_sd``)."""

EVENT_COLUMNS: tuple[str, ...] = ("hypo70_events", "hypo54_events")
"""Per-episode hypoglycaemia event counts (int, see :func:`hypo_events`): level 1 (< 70
mg/dL) and level 2 (< 54 mg/dL). ``summary.csv`` holds their sums over episodes."""

EPISODE_COLUMNS: tuple[str, ...] = CONSENSUS_COLUMNS + EVENT_COLUMNS
"""Keys of :func:`episode_metrics`, in order (the metric columns of ``episodes.csv``)."""

MEAN_TRACE_COLUMNS: tuple[str, ...] = (
    "tir_mean_trace",
    "tar_mean_trace",
    "tbr_mean_trace",
    "mu",
    "sigma",
)
FIRST_N_COLUMNS: tuple[str, ...] = ("tir_14", "tar_14", "tbr_14")

SUMMARY_COLUMNS: tuple[str, ...] = (
    MEAN_TRACE_COLUMNS
    + FIRST_N_COLUMNS
    + tuple(f"{name}_{stat}" for name in CONSENSUS_COLUMNS for stat in ("mean", "sd"))
    + ("severe_hypo_episodes",)
    + EVENT_COLUMNS
)
"""Keys of :func:`summary`, in order (the metric columns of ``summary.csv``)."""


# --------------------------------------------------------------------------- validation


def _as_glucose(bg: np.ndarray, *, two_d: bool = True) -> np.ndarray:
    """Return ``bg`` as a float array, checking it is finite, positive and (if asked) 2-D."""
    g = np.asarray(bg, dtype=float)
    if two_d and g.ndim != 2:
        raise ValueError(
            f"bg must be 2-D with shape (n_episodes, n_minutes), got shape {g.shape}"
        )
    if g.size == 0:
        raise ValueError(f"bg must hold at least one reading, got shape {g.shape}")
    if not np.all(np.isfinite(g)):
        raise ValueError("bg must be finite (found NaN or inf)")
    if not np.all(g > 0):
        raise ValueError(f"bg must be > 0 mg/dL everywhere, found minimum {g.min():g}")
    return g


def _as_insulin(x: np.ndarray, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """Return an insulin array as float, checking shape, finiteness and non-negativity."""
    a = np.asarray(x, dtype=float)
    if a.shape != shape:
        raise ValueError(f"{name} must have the same shape as bg {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite (found NaN or inf)")
    if np.any(a < 0):
        raise ValueError(f"{name} must be >= 0, found minimum {a.min():g}")
    return a


# --------------------------------------------------------------------------- helpers


def _percent(mask: np.ndarray) -> np.ndarray:
    """Share of True samples along the last axis, in %."""
    return 100.0 * np.mean(mask, axis=-1)


def time_in_range(bg: np.ndarray, low: float, high: float) -> np.ndarray:
    """Time in range (%) along the last axis: 100 * mean(low <= g <= high).

    Both bounds are inclusive (Battelino 2019: TIR is 70-180 mg/dL inclusive).
    ``bg`` in mg/dL, one sample per minute, any shape; returns shape ``bg.shape[:-1]``.
    """
    g = _as_glucose(bg, two_d=False)
    return _percent((g >= low) & (g <= high))


def time_below(bg: np.ndarray, threshold: float) -> np.ndarray:
    """Time below (%) along the last axis: 100 * mean(g < threshold), strict.

    Battelino 2019: TBR level 1 is g < 70 mg/dL, level 2 is g < 54 mg/dL.
    """
    g = _as_glucose(bg, two_d=False)
    return _percent(g < threshold)


def time_above(bg: np.ndarray, threshold: float) -> np.ndarray:
    """Time above (%) along the last axis: 100 * mean(g > threshold), strict.

    Battelino 2019: TAR level 1 is g > 180 mg/dL, level 2 is g > 250 mg/dL.
    """
    g = _as_glucose(bg, two_d=False)
    return _percent(g > threshold)


def risk_index(bg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Low and high blood glucose indices (LBGI, HBGI) along the last axis.

    Kovatchev's symmetrised scale, with g in mg/dL:

        f(g) = 1.509 * (ln(g)^1.084 - 5.381),    r(g) = 10 * f(g)^2
        LBGI = mean over readings of (r if f < 0 else 0)
        HBGI = mean over readings of (r if f > 0 else 0)

    f is zero near 112.5 mg/dL, so a constant trace there has LBGI + HBGI ~ 0.
    Both indices are dimensionless; returns two arrays of shape ``bg.shape[:-1]``.
    """
    g = _as_glucose(bg, two_d=False)
    f = 1.509 * (np.log(g) ** 1.084 - 5.381)
    r = 10.0 * f**2
    lbgi = np.mean(np.where(f < 0, r, 0.0), axis=-1)
    hbgi = np.mean(np.where(f > 0, r, 0.0), axis=-1)
    return lbgi, hbgi


def hypo_events(
    bg: np.ndarray, threshold_mgdl: float, min_minutes: int = EVENT_MIN_MINUTES
) -> np.ndarray:
    """Number of consensus hypoglycaemia events below ``threshold_mgdl`` in each episode.

    The rule (Danne et al. 2017, Diabetes Care 40(12):1631-1640, restated by Battelino et
    al. 2019): an event *begins* with at least ``min_minutes`` consecutive readings below
    the threshold (g < threshold, strict) and *ends* with at least ``min_minutes``
    consecutive readings at or above it (g >= threshold). Use 70 mg/dL for level-1 events
    and 54 mg/dL for level-2 events; the default ``min_minutes`` is the consensus 15.

    Applied as a state machine over the runs of below / at-or-above readings:

    - outside an event, a below run of >= ``min_minutes`` starts an event (counted once);
      shorter below runs start nothing, and below time is *not* added across runs (10 min
      below, 5 above, 10 below is no event: there are never 15 consecutive minutes below);
    - inside an event, only an at-or-above run of >= ``min_minutes`` ends it; shorter
      recoveries do not, so lows separated by a recovery of < ``min_minutes`` are one
      event, and a recovery of exactly ``min_minutes`` splits them into two;
    - a new event can only start after the previous one ended.

    Edge rules: the episode is read from its first sample, with nothing assumed before
    it (episodes start at 108 mg/dL, so a low in progress at minute 0 does not arise). A
    low still going on at the end of the episode counts if it has already lasted
    ``min_minutes``; a shorter one at the end does not (it is not yet an event). An
    event counts where it begins; whether it has ended by the end of the episode does
    not matter. Runs never continue from one episode into the next.

    Levels are counted independently. A level-1 count includes lows that go on below 54,
    and every level-2 event lies within a level-1 event, but one level-1 event may hold
    several level-2 events (a 15-minute spell between 54 and 70 ends a level-2 event, not
    the level-1 one), so ``hypo54 <= hypo70`` does not hold in general.

    ``bg`` in mg/dL, one sample per minute, shape ``(n_episodes, n_minutes)`` (so
    ``min_minutes`` counts samples). Returns int64 counts of shape ``(n_episodes,)``.
    Vectorised over episodes and minutes (run-length encoding, no Python loop).
    """
    g = _as_glucose(bg)
    threshold = float(threshold_mgdl)
    if not np.isfinite(threshold) or threshold <= 0:
        raise ValueError(f"threshold_mgdl must be finite and > 0, got {threshold_mgdl!r}")
    if isinstance(min_minutes, bool) or int(min_minutes) != min_minutes or min_minutes < 1:
        raise ValueError(f"min_minutes must be an integer >= 1, got {min_minutes!r}")
    n_episodes, n_minutes = g.shape

    below = g < threshold
    # Run-length encoding of the flattened array; minute 0 of every episode starts a run,
    # so no run crosses from one episode into the next.
    run_start = np.ones(below.shape, dtype=bool)
    run_start[:, 1:] = below[:, 1:] != below[:, :-1]
    starts = np.flatnonzero(run_start)
    lengths = np.diff(np.append(starts, below.size))
    episode = starts // n_minutes
    is_below = below.reshape(-1)[starts]

    # Only long runs (>= min_minutes) change the state: a long below run starts an event
    # unless one is already going on, a long at-or-above run ends it. Between two
    # successive long runs of an episode lie only short runs, so a long below run is
    # inside the event of the previous long run exactly when that run was below too.
    long = lengths >= min_minutes
    long_episode = episode[long]
    long_below = is_below[long]
    continues = np.zeros(long_below.shape, dtype=bool)
    continues[1:] = long_below[:-1] & (long_episode[1:] == long_episode[:-1])
    begins = long_below & ~continues
    return np.bincount(long_episode[begins], minlength=n_episodes).astype(np.int64)


def _tir_tar_tbr(g: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """TIR (70-180 inclusive), TAR (> 180) and TBR (< 70), in %, along the last axis."""
    return (
        time_in_range(g, RANGE_LOW, RANGE_HIGH),
        time_above(g, RANGE_HIGH),
        time_below(g, RANGE_LOW),
    )


def _sd_across(values: np.ndarray) -> float:
    """SD across episodes with ddof 1; 0.0 when there is a single episode."""
    if values.shape[0] < 2:
        return 0.0
    return float(np.std(values, ddof=1))


# --------------------------------------------------------------------------- metrics


def episode_metrics(
    bg: np.ndarray, basal: np.ndarray, bolus: np.ndarray
) -> dict[str, np.ndarray]:
    """Consensus metrics of each episode (Battelino 2019), one value per episode.

    Inputs have shape ``(n_episodes, n_minutes)``: ``bg`` in mg/dL, ``basal`` in mU/min
    held over each minute, ``bolus`` in mU per minute. Returns a dict with the keys of
    :data:`EPISODE_COLUMNS`, each an array of shape ``(n_episodes,)``:

    - ``tir``: % of readings with 70 <= g <= 180; ``titr``: % with 70 <= g <= 140;
    - ``tbr70``: % with g < 70; ``tbr54``: % with g < 54;
    - ``tar180``: % with g > 180; ``tar250``: % with g > 250;
    - ``mean_bg`` (mg/dL); ``sd_bg`` (mg/dL, ddof 0 within the episode);
    - ``cv`` (%) = 100 * sd_bg / mean_bg;
    - ``gmi`` (%) = 3.31 + 0.02392 * mean_bg (Bergenstal 2018);
    - ``lbgi``, ``hbgi``: Kovatchev risk indices, see :func:`risk_index`;
    - ``basal_mean`` (mU/min): mean basal rate;
    - ``sigma_a`` (mU/min): SD of the basal rate within the episode, ddof 0;
    - ``tdi_U_day`` (U/day): total daily insulin,
      (sum(basal) * 1 min + sum(bolus)) / 1000 * 1440 / n_minutes;
    - ``hypo70_events``, ``hypo54_events`` (int64): consensus hypoglycaemia events
      below 70 (level 1) and 54 mg/dL (level 2), see :func:`hypo_events`.

    Raises ValueError if the arrays are not 2-D of equal shape, if glucose is not
    finite and > 0, or if insulin is negative or not finite.
    """
    g = _as_glucose(bg)
    b = _as_insulin(basal, "basal", g.shape)
    u = _as_insulin(bolus, "bolus", g.shape)
    n_minutes = g.shape[1]

    mean_bg = np.mean(g, axis=1)
    sd_bg = np.std(g, axis=1, ddof=0)
    lbgi, hbgi = risk_index(g)
    insulin_U = (np.sum(b, axis=1) * SAMPLE_MINUTES + np.sum(u, axis=1)) / MU_PER_U
    tdi = insulin_U * MINUTES_PER_DAY / (n_minutes * SAMPLE_MINUTES)

    return {
        "tir": time_in_range(g, RANGE_LOW, RANGE_HIGH),
        "titr": time_in_range(g, RANGE_LOW, TIGHT_HIGH),
        "tbr70": time_below(g, RANGE_LOW),
        "tbr54": time_below(g, SEVERE_LOW),
        "tar180": time_above(g, RANGE_HIGH),
        "tar250": time_above(g, VERY_HIGH),
        "mean_bg": mean_bg,
        "sd_bg": sd_bg,
        "cv": 100.0 * sd_bg / mean_bg,
        "gmi": 3.31 + 0.02392 * mean_bg,
        "lbgi": lbgi,
        "hbgi": hbgi,
        "basal_mean": np.mean(b, axis=1),
        "sigma_a": np.std(b, axis=1, ddof=0),
        "tdi_U_day": tdi,
        "hypo70_events": hypo_events(g, RANGE_LOW),
        "hypo54_events": hypo_events(g, SEVERE_LOW),
    }


def mean_trace_metrics(bg: np.ndarray) -> dict[str, float]:
    """Metrics of the mean trace, as used in the source study.

    The episodes of ``bg`` (mg/dL, shape ``(n_episodes, n_minutes)``) are averaged minute
    by minute into one mean trace, whose TIR (70-180 inclusive), TAR (> 180) and TBR
    (< 70) are returned in % as ``tir_mean_trace``, ``tar_mean_trace`` and
    ``tbr_mean_trace``. ``mu`` (mg/dL) is the mean of the episode means and ``sigma``
    (mg/dL) the mean of the episode SDs (ddof 0 within each episode).

    Averaging first hides excursions that cancel between episodes, so these numbers are
    kept alongside, not instead of, the per-episode consensus metrics.
    """
    g = _as_glucose(bg)
    tir, tar, tbr = _tir_tar_tbr(np.mean(g, axis=0))
    return {
        "tir_mean_trace": float(tir),
        "tar_mean_trace": float(tar),
        "tbr_mean_trace": float(tbr),
        "mu": float(np.mean(np.mean(g, axis=1))),
        "sigma": float(np.mean(np.std(g, axis=1, ddof=0))),
    }


def first_n_metrics(bg: np.ndarray, n: int = CLINICAL_MIN_EPISODES) -> dict[str, float]:
    """Mean TIR, TAR and TBR (%) over the first ``n`` episodes (all, if fewer).

    Each episode's TIR (70-180 inclusive), TAR (> 180) and TBR (< 70) is computed, then
    averaged over episodes ``0..n-1``. The default n = 14 is the consensus minimum of
    14 days of data (Battelino 2019). The keys are always ``tir_14``, ``tar_14`` and
    ``tbr_14``, whatever ``n``.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    g = _as_glucose(bg)[:n]
    tir, tar, tbr = _tir_tar_tbr(g)
    return {
        "tir_14": float(np.mean(tir)),
        "tar_14": float(np.mean(tar)),
        "tbr_14": float(np.mean(tbr)),
    }


def summary(bg: np.ndarray, basal: np.ndarray, bolus: np.ndarray) -> dict[str, float | int]:
    """All metrics of an evaluation as one row, keyed and ordered as :data:`SUMMARY_COLUMNS`.

    Inputs as for :func:`episode_metrics`. The row holds the mean-trace metrics
    (:func:`mean_trace_metrics`), the 14-episode metrics (:func:`first_n_metrics`), then for
    each per-episode metric of :data:`CONSENSUS_COLUMNS` its mean (``<name>_mean``) and SD
    (``<name>_sd``) across episodes. The SD across episodes uses ddof 1; with a single
    episode it is reported as 0.0. Last come three counts (int): ``severe_hypo_episodes``,
    the number of episodes with any reading g < 54 mg/dL, then ``hypo70_events`` and
    ``hypo54_events``, the hypoglycaemia events (:func:`hypo_events`) summed over episodes.
    """
    per_episode = episode_metrics(bg, basal, bolus)
    g = np.asarray(bg, dtype=float)

    row: dict[str, float | int] = {}
    row.update(mean_trace_metrics(g))
    row.update(first_n_metrics(g))
    for name in CONSENSUS_COLUMNS:
        values = per_episode[name]
        row[f"{name}_mean"] = float(np.mean(values))
        row[f"{name}_sd"] = _sd_across(values)
    row["severe_hypo_episodes"] = int(np.count_nonzero(np.any(g < SEVERE_LOW, axis=1)))
    for name in EVENT_COLUMNS:
        row[name] = int(np.sum(per_episode[name]))
    return row
