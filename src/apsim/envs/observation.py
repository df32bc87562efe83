"""The observation (SPEC §3): the study's CGM and basal history, plus optional extras.

Layout, oldest first within each block:

1. ``bg_history_min`` CGM readings [mg/dL];
2. ``action_history`` delivered basal rates [mU/min];
3. the extras listed in ``control.observe.extras``, in this order whatever order the file
   lists them in:

   - ``iob`` (1 value): insulin on board [U] from the pump's own record. Every minute's
     delivered insulin above b* (basal minus b*, plus any bolus) decays under the exponential
     insulin action curve of :func:`iob_fraction` with duration ``iob_duration_min``. Before
     the episode the patient was at b*, so IOB starts at 0; it goes negative while basal is
     below b*. Never the model's hidden insulin states.
   - ``bolus`` (2 values): the last bolus delivered [U] and the minutes since it; 0 U and
     the episode's elapsed minutes before the first.
   - ``time_of_day`` (2 values): sin and cos of 2π·(clock minute)/1440; episodes start at
     00:00.

Without extras the observation is the study's 30 + 4 = 34 values. Networks size their input
from the observation space, so any layout works.
"""

from __future__ import annotations

import math

import numpy as np

from apsim.scenario.models import Scenario

#: Peak of insulin activity [min] of the exponential curve: rapid-acting analogues (oref0's
#: "rapid-acting" curve, 75 min; LoopKit's ExponentialInsulinModel uses the same shape).
IOB_PEAK_MIN = 75.0

#: Values each extra adds to the observation.
EXTRA_SIZES = {"iob": 1, "bolus": 2, "time_of_day": 2}

MINUTES_PER_DAY = 1440


def observation_size(scenario: Scenario) -> int:
    """Number of values in one observation of ``scenario``."""
    c = scenario.control
    return c.bg_history_min + c.action_history + sum(EXTRA_SIZES[e] for e in c.observe.extras)


def observation_names(scenario: Scenario) -> list[str]:
    """A name for every value of the observation, in order (``cgm_t-29`` ... ``tod_cos``)."""
    c = scenario.control
    names = [f"cgm_t-{c.bg_history_min - 1 - i}" for i in range(c.bg_history_min)]
    names += [f"basal_t-{c.action_history - 1 - i}" for i in range(c.action_history)]
    extra_names = {"iob": ["iob_U"], "bolus": ["last_bolus_U", "minutes_since_bolus"],
                   "time_of_day": ["tod_sin", "tod_cos"]}
    for extra in c.observe.extras:
        names += extra_names[extra]
    return names


def observation_bounds(scenario: Scenario, obs_max_mgdl: float) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of the observation space, float32."""
    c = scenario.control
    max_basal = scenario.pump.max_basal_mU_min
    low = [np.zeros(c.bg_history_min), np.zeros(c.action_history)]
    high = [np.full(c.bg_history_min, obs_max_mgdl), np.full(c.action_history, max_basal)]
    for extra in c.observe.extras:
        if extra == "iob":  # |excess| ≤ max_basal over the whole curve, plus boluses
            low.append(np.array([-1e4]))
            high.append(np.array([1e4]))
        elif extra == "bolus":
            low.append(np.zeros(2))
            high.append(np.array([1e4, float(scenario.duration_min)]))
        else:
            low.append(np.full(2, -1.0))
            high.append(np.full(2, 1.0))
    return np.concatenate(low).astype(np.float32), np.concatenate(high).astype(np.float32)


def iob_fraction(duration_min: float, peak_min: float = IOB_PEAK_MIN) -> np.ndarray:
    """Fraction of a dose still on board t = 1 .. duration_min minutes after it, shape (D,).

    The exponential insulin action curve of oref0 and LoopKit (D. Maksimovic's
    parameterisation): with peak t_p and duration D, τ = t_p·(1 − t_p/D)/(1 − 2·t_p/D),
    a = 2τ/D and S = 1/(1 − a + (1 + a)·e^(−D/τ)),

        IOB(t) = 1 − S·(1 − a)·((t²/(τ·D·(1 − a)) − t/τ − 1)·e^(−t/τ) + 1),

    which is 1 at t = 0 and 0 at t = D (and taken as 0 after). A dose given within minute m
    is t = M − m minutes old at minute M (t = 1 at the end of that minute).
    """
    D, tp = float(duration_min), float(peak_min)
    if not 2 * tp < D:
        raise ValueError(f"the insulin action duration ({D:g} min) must exceed twice its peak ({tp:g} min)")
    tau = tp * (1 - tp / D) / (1 - 2 * tp / D)
    a = 2 * tau / D
    S = 1 / (1 - a + (1 + a) * math.exp(-D / tau))
    t = np.arange(1, int(round(D)) + 1, dtype=np.float64)
    iob = 1 - S * (1 - a) * ((t * t / (tau * D * (1 - a)) - t / tau - 1) * np.exp(-t / tau) + 1)
    return np.clip(iob, 0.0, 1.0)


class ObservationExtras:
    """The extras of n patients, kept from what the pump delivered (mU per minute).

    :meth:`reset` starts patients' episodes, :meth:`record` adds one control step's
    deliveries, and :meth:`values` gives the extras at the patients' current minutes.
    """

    def __init__(self, scenario: Scenario, n: int):
        self.extras = tuple(scenario.control.observe.extras)
        self.size = sum(EXTRA_SIZES[e] for e in self.extras)
        self.n = n
        self.duration = scenario.duration_min
        self.curve = iob_fraction(scenario.control.observe.iob_duration_min) if "iob" in self.extras else None
        # insulin delivered above b* in each minute [mU] (only kept for iob)
        self.excess = np.zeros((n, self.duration)) if self.curve is not None else None
        self.last_bolus_mU = np.zeros(n)
        self.last_bolus_minute = np.zeros(n, dtype=np.int64)

    def reset(self, index: np.ndarray) -> None:
        if self.excess is not None:
            self.excess[index] = 0.0
        self.last_bolus_mU[index] = 0.0
        self.last_bolus_minute[index] = 0

    def record(self, minutes: np.ndarray, basal_mU_min: np.ndarray, bolus_mU: np.ndarray,
               b_star: np.ndarray) -> None:
        """One step's deliveries: ``minutes`` (n, m) covered, basal rates [mU/min] (n, 1) held
        over the step or (n, m) per minute, boluses (n, m) [mU]."""
        rows = np.arange(self.n)[:, None]
        if self.excess is not None:
            self.excess[rows, minutes] = (basal_mU_min - b_star[:, None]) + bolus_mU
        given = bolus_mU > 0
        any_given = given.any(axis=1)
        if any_given.any():
            last = bolus_mU.shape[1] - 1 - np.argmax(given[:, ::-1], axis=1)  # last bolus of the step
            who = np.flatnonzero(any_given)
            self.last_bolus_mU[who] = bolus_mU[who, last[who]]
            self.last_bolus_minute[who] = minutes[who, last[who]]

    def values(self, minute: np.ndarray) -> np.ndarray:
        """(n, size) float64 extras at each patient's current minute (start of the next step)."""
        parts = []
        for extra in self.extras:
            if extra == "iob":
                parts.append((self._doses(minute) @ self.curve / 1000.0)[:, None])
            elif extra == "bolus":
                parts.append(np.stack([self.last_bolus_mU / 1000.0, minute - self.last_bolus_minute], axis=1))
            else:
                angle = 2 * np.pi * (minute % MINUTES_PER_DAY) / MINUTES_PER_DAY
                parts.append(np.stack([np.sin(angle), np.cos(angle)], axis=1))
        return np.concatenate(parts, axis=1) if parts else np.zeros((self.n, 0))

    def _doses(self, minute: np.ndarray) -> np.ndarray:
        """(n, D) float64: the excess insulin [mU] delivered 1, 2, ..., D minutes before each
        patient's current minute (0 before the episode's start), the vector the IOB curve
        weighs. Filled row by row with reversed slices, which is faster than one fancy index
        for any n measured (1 to 1,000 patients: 3 against 13 µs for one)."""
        D = self.curve.size
        doses = np.zeros((self.n, D))
        for i, m in enumerate(minute.tolist()):
            k = min(m, D)
            if k:
                doses[i, :k] = self.excess[i, m - k : m][::-1]
        return doses

    def get_state(self) -> dict:
        state = {"last_bolus_mU": self.last_bolus_mU.copy(), "last_bolus_minute": self.last_bolus_minute.copy()}
        if self.excess is not None:
            state["excess"] = self.excess.copy()
        return state

    def set_state(self, state: dict) -> None:
        self.last_bolus_mU[:] = np.asarray(state["last_bolus_mU"])
        self.last_bolus_minute[:] = np.asarray(state["last_bolus_minute"])
        if self.excess is not None:
            self.excess[:] = np.asarray(state["excess"])
