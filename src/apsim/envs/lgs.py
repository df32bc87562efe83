"""``lgs``: a predictive low-glucose suspend, as commercial pumps implement it (SPEC §3, "Guard").

Every minute, from the CGM and the pump's own settings only:

1. **Suspend** (deliver 0) when the latest reading is below ``suspend_mgdl`` (default 70),
   or when its linear projection ``horizon_min`` ahead (default 30 min) is below
   ``predicted_mgdl`` (default 80). The projection is the least-squares line through the
   readings of the last ``window_min`` minutes (default 20: the readings at minutes
   t−19, ..., t), evaluated at t + ``horizon_min``.
2. **Cap** the rate at the programmed basal b* while the reading is below ``cap_mgdl``
   (default 120) and falling (fitted slope < 0).
3. Otherwise deliver the policy's rate.

The suspend rule is that of predictive low-glucose suspend in sensor-augmented pumps:
Tandem's Basal-IQ suspends when the CGM is below 70 mg/dL or predicted to fall below 80 mg/dL
within 30 minutes (the PROLOG trial, Forlenza et al. 2018, Diabetes Care 41(10):2155-2161;
see also Buckingham et al. 2015, Diabetes Care 38(7):1197-1204). The cap below 120 mg/dL is
the conservative attenuation hybrid closed loops apply as glucose falls towards range. Both
are reduced to their deterministic core here; pumps add minimum suspend times and resume
rules that this guard leaves out. At the start
of an episode the window holds the first reading only (a flat line), as the observation's
CGM history does.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator


class LgsConfig(BaseModel):
    """Options of the ``lgs`` guard (glucose in mg/dL, times in minutes)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    suspend_mgdl: float = Field(70.0, gt=0, le=400, allow_inf_nan=False,
                                description="suspend basal below this CGM reading [mg/dL] (70: Basal-IQ, "
                                            "Forlenza et al. 2018)")
    predicted_mgdl: float = Field(80.0, gt=0, le=400, allow_inf_nan=False,
                                  description="suspend basal when the projected reading is below this [mg/dL] "
                                              "(80: Basal-IQ, Forlenza et al. 2018)")
    horizon_min: float = Field(30.0, ge=0, le=240, allow_inf_nan=False,
                               description="how far ahead the reading is projected [min] (30: Basal-IQ, "
                                           "Forlenza et al. 2018)")
    window_min: int = Field(20, ge=2, le=240, description="readings in the least-squares line [min, one per minute]")
    cap_mgdl: float = Field(120.0, gt=0, le=400, allow_inf_nan=False,
                            description="below this and falling, the rate is capped at b* [mg/dL]")

    @model_validator(mode="after")
    def _ordered(self) -> LgsConfig:
        if self.cap_mgdl < self.suspend_mgdl:
            raise ValueError(f"cap_mgdl ({self.cap_mgdl:g}) must not be below suspend_mgdl ({self.suspend_mgdl:g})")
        return self


class LowGlucoseSuspend:
    """The ``lgs`` guard for n patients (see the module docstring for the rule)."""

    def __init__(self, config: LgsConfig, n: int):
        self.config = config
        self.n = n
        w = config.window_min
        self.window = np.zeros((n, w))  # the last w readings [mg/dL], oldest first
        self.b_star = np.zeros(n)
        # Least-squares slope of y over x = 0..w-1: Σ (x − x̄)·y / Σ (x − x̄)².
        x = np.arange(w, dtype=np.float64)
        centred = x - x.mean()
        self._slope_weights = centred / np.dot(centred, centred)
        self._last_offset = x[-1] - x.mean()  # the fitted line at the latest reading: ȳ + slope·this

    def reset(self, index: np.ndarray, cgm_mgdl: np.ndarray, b_star: np.ndarray) -> None:
        self.window[index] = np.asarray(cgm_mgdl, dtype=np.float64)[:, None]
        self.b_star[index] = b_star

    def trend(self) -> tuple[np.ndarray, np.ndarray]:
        """(fitted slope [mg/dL/min], projected reading ``horizon_min`` ahead [mg/dL]) per patient."""
        latest = self.window[:, -1:]
        relative = self.window - latest  # exactly 0 for a flat window, so its slope is exactly 0
        slope = relative @ self._slope_weights
        fitted_now = latest[:, 0] + relative.mean(axis=1) + slope * self._last_offset
        return slope, fitted_now + slope * self.config.horizon_min

    def rate(self, requested_mU_min: np.ndarray) -> np.ndarray:
        c = self.config
        latest = self.window[:, -1]
        slope, projected = self.trend()
        suspend = (latest < c.suspend_mgdl) | (projected < c.predicted_mgdl)
        cap = (latest < c.cap_mgdl) & (slope < 0)
        capped = np.where(cap, np.minimum(requested_mU_min, self.b_star), requested_mU_min)
        return np.where(suspend, 0.0, capped)

    def observe(self, cgm_mgdl: np.ndarray) -> None:
        self.window[:, :-1] = self.window[:, 1:]
        self.window[:, -1] = cgm_mgdl

    def get_state(self) -> dict:
        return {"window": self.window.copy(), "b_star": self.b_star.copy()}

    def set_state(self, state: dict) -> None:
        self.window[:] = np.asarray(state["window"])
        self.b_star[:] = np.asarray(state["b_star"])


BUILTIN_GUARDS = (
    ("lgs", LowGlucoseSuspend, LgsConfig,
     "predictive low-glucose suspend: 0 below 70 or projected below 80 mg/dL in 30 min; "
     "at most b* below 120 and falling"),
)
"""(name, factory, config, summary) of each built-in guard; apsim's built-in plugin registers them."""
