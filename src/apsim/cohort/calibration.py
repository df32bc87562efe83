"""Each patient's optimal basal rate b* and carb ratio, computed from its own model.

- b* [mU/min] is the constant infusion whose no-meal steady state sits at 108 mg/dL
  (:func:`apsim.sim.optimal_basal`, SPEC §1), under the model variant.
- The carb ratio [g/U] is 50 g divided by the bolus B [U] that minimises
  J(B) = Σ_{t=1..360} (G(t) − 108)², the squared deviation of plasma glucose G [mg/dL] at the
  end of each of the 360 minutes (6 h) after a 50 g meal. The meal is eaten within its first
  minute, as apsim's meals are, starting at the steady state under b*, and the bolus is
  delivered within that same minute on top of b* (as apsim's meal boluses are).

B is found by a golden-section search over all patients at once on the batched
:class:`apsim.sim.Simulator`, inside :data:`BOLUS_BRACKET_U`, until the bracket is narrower
than :data:`BOLUS_TOLERANCE_U` (42 iterations, one simulation of the batch each). The search
is deterministic, so the same parameters give the same ratio to the last bit on one machine;
across machines the floating-point noise of J limits it to about 1e-7 relative.
"""

from __future__ import annotations

import math

import numpy as np

from apsim.sim import Simulator
from apsim.sim.model import DEFAULT_VARIANT, MGDL_PER_MMOLL, REFERENCE_MGDL, f01c, renal_clearance
from apsim.sim.params import PatientParameters

#: The calibration meal [g] and the horizon over which glucose is scored [min].
MEAL_G = 50.0
HORIZON_MIN = 360
#: Boluses searched [U]: carb ratios from 200 g/U down to 1 g/U, wider than any accepted ratio
#: (2-24 g/U), so a ratio found at an end of the bracket is rejected, never silently clipped.
BOLUS_BRACKET_U = (MEAL_G / 200.0, MEAL_G / 1.0)
#: Width of the final bracket [U]; the bolus is its midpoint.
BOLUS_TOLERANCE_U = 1e-7

_INV_PHI = (math.sqrt(5.0) - 1.0) / 2.0
_ITERATIONS = math.ceil(math.log(BOLUS_TOLERANCE_U / (BOLUS_BRACKET_U[1] - BOLUS_BRACKET_U[0])) / math.log(_INV_PHI))


def has_steady_state(params: PatientParameters, variant: str = DEFAULT_VARIANT) -> np.ndarray:
    """Which patients have a no-meal steady state at 108 mg/dL (boolean array, shape (n,)).

    One exists when endogenous production EGP0 exceeds the insulin-independent losses
    F01c + F_R at the reference glucose (:mod:`apsim.sim.model`): insulin can then hold
    glucose there by suppressing EGP.
    """
    target = np.full(params.n, REFERENCE_MGDL / MGDL_PER_MMOLL)
    losses = f01c(params.F01, target, variant) + renal_clearance(params.V_G, target, variant)
    return np.asarray(params.EGP0 > losses)


def calibrate(params: PatientParameters, variant: str = DEFAULT_VARIANT) -> tuple[np.ndarray, np.ndarray]:
    """``(b_star_mU_min, carb_ratio_g_per_U)`` of every patient, arrays of shape (n,).

    Every patient must have a steady state (:func:`has_steady_state`); otherwise ValueError.
    """
    sim = Simulator(params, variant=variant)
    b_star = sim.b_star
    carbs = np.zeros((params.n, HORIZON_MIN))
    carbs[:, 0] = MEAL_G  # g/min over the first minute
    basal = np.repeat(b_star[:, None], HORIZON_MIN, axis=1)

    def cost(bolus_U: np.ndarray) -> np.ndarray:
        insulin = basal.copy()
        insulin[:, 0] += 1000.0 * bolus_U  # U -> mU, delivered within the meal minute
        sim.reset()
        bg = sim.advance(carbs, insulin)
        return np.sum((bg - REFERENCE_MGDL) ** 2, axis=1)

    lo = np.full(params.n, BOLUS_BRACKET_U[0])
    hi = np.full(params.n, BOLUS_BRACKET_U[1])
    c, d = hi - _INV_PHI * (hi - lo), lo + _INV_PHI * (hi - lo)
    fc, fd = cost(c), cost(d)
    for _ in range(_ITERATIONS):
        left = fc < fd  # the minimum lies in [lo, d]: d becomes hi, c becomes d
        hi, lo = np.where(left, d, hi), np.where(left, lo, c)
        c, d = np.where(left, hi - _INV_PHI * (hi - lo), d), np.where(left, c, lo + _INV_PHI * (hi - lo))
        f_new = cost(np.where(left, c, d))  # the one new point of each patient
        fc, fd = np.where(left, f_new, fd), np.where(left, fc, f_new)
    bolus_U = 0.5 * (lo + hi)
    return b_star, MEAL_G / bolus_U
