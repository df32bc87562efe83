"""Fast batched integrator of the Hovorka (2004) model, one-minute steps.

Inputs (carbohydrate intake and insulin infusion) are held constant over each minute. Over a
minute, the linear sub-systems are advanced exactly (:mod:`apsim.sim.linear`), at the half
minute and at the end, and the glucose masses Q1, Q2 (Hovorka 2004, eqs. 1-2) take one
classical Runge-Kutta (RK4) step whose stages use the exact linear states at t, t+½ and t+1.
The error against a tight-tolerance ``solve_ivp`` reference is measured in the tests and in
``benchmarks/bench_sim.py`` (SPEC §1 asks for < 0.1 mg/dL over a 36 h day).

The kernel is compiled with numba; it loops over patients and keeps each patient's state in
registers for the whole horizon, so one call costs the same per patient-minute for a single
environment step as for a batch of thousands. The model variant (SPEC §1; ``hovorka2004`` or
``cambridge``) reaches the kernel as an integer code and changes only the glucose losses
F01c + F_R of dQ1/dt.
"""

from __future__ import annotations

import numba
import numpy as np

from apsim.sim.batch import BatchedPatients
from apsim.sim.linear import transitions
from apsim.sim.model import (
    CAMBRIDGE,
    CAMBRIDGE_F01_FRACTION,
    CAMBRIDGE_F01_HALF_MMOL,
    CAMBRIDGE_RENAL_THRESHOLD,
    DEFAULT_VARIANT,
    G_F01_THRESHOLD,
    G_RENAL_THRESHOLD,
    MGDL_PER_MMOLL,
    N_STATES,
    RENAL_RATE,
    REFERENCE_MGDL,
    steady_state,
    variant_code,
)
from apsim.sim.params import PARAMETER_NAMES, PatientParameters

_K12 = PARAMETER_NAMES.index("k12")
_TAU_D = PARAMETER_NAMES.index("tau_D")
_EGP0 = PARAMETER_NAMES.index("EGP0")
_F01 = PARAMETER_NAMES.index("F01")
_V_G = PARAMETER_NAMES.index("V_G")


@numba.njit(cache=True, inline="always")
def _glucose_losses(G, F01, V_G, variant):
    """F01c + F_R [mmol/min] at plasma glucose G [mmol/L] under the variant with code
    ``variant`` (:data:`apsim.sim.model.VARIANTS`; the equations of :mod:`apsim.sim.model`)."""
    if variant == CAMBRIDGE:
        f01c = F01 / CAMBRIDGE_F01_FRACTION * G / (G + CAMBRIDGE_F01_HALF_MMOL)
        threshold = CAMBRIDGE_RENAL_THRESHOLD
    else:  # hovorka2004, eqs. 12-13
        f01c = F01 if G >= G_F01_THRESHOLD else F01 * G / G_F01_THRESHOLD
        threshold = G_RENAL_THRESHOLD
    f_r = RENAL_RATE * (G - threshold) * V_G if G >= threshold else 0.0
    return f01c + f_r


@numba.njit(cache=True, inline="always")
def _glucose_rates(Q1, Q2, x1, x2, x3, U_G, k12, F01, V_G, EGP0, variant):
    """dQ1/dt, dQ2/dt [mmol/min] (Hovorka 2004, eqs. 1-2, with the variant's losses)."""
    losses = _glucose_losses(Q1 / V_G, F01, V_G, variant)
    egp = EGP0 * (1.0 - x3)
    if egp < 0.0:
        egp = 0.0
    dQ1 = U_G - losses - x1 * Q1 + k12 * Q2 + egp
    dQ2 = x1 * Q1 - (k12 + x2) * Q2
    return dQ1, dQ2


@numba.njit(cache=True)
def _advance(state, params, gut, ins, carbs, insulin, bg_out, variant):
    """Advance every patient by ``carbs.shape[1]`` minutes, in place.

    state (n, 10); params (n, 15); gut (n, 2, 3) and ins (n, 6, 7) are half-minute
    transitions [Φ | Γ]; carbs [g/min] and insulin [mU/min] are (n, m); bg_out (n, m)
    receives the plasma glucose [mg/dL] at the end of each minute. ``variant`` is the model
    variant's integer code (:func:`apsim.sim.model.variant_code`).
    """
    n, m = carbs.shape
    for p in range(n):
        D1, D2 = state[p, 0], state[p, 1]
        S1, S2, I = state[p, 2], state[p, 3], state[p, 4]
        x1, x2, x3 = state[p, 5], state[p, 6], state[p, 7]
        Q1, Q2 = state[p, 8], state[p, 9]
        k12, F01, V_G, EGP0 = params[p, _K12], params[p, _F01], params[p, _V_G], params[p, _EGP0]
        inv_tau_d = 1.0 / params[p, _TAU_D]
        g = gut[p]
        a = ins[p]
        for t in range(m):
            d = carbs[p, t]
            u = insulin[p, t]
            # Stage at t: current linear states.
            x1_0, x2_0, x3_0, ug_0 = x1, x2, x3, D2 * inv_tau_d
            # Two exact half-minute steps of the linear sub-systems; keep the midpoint.
            for half in range(2):
                nD1 = g[0, 0] * D1 + g[0, 2] * d
                nD2 = g[1, 0] * D1 + g[1, 1] * D2 + g[1, 2] * d
                nS1 = a[0, 0] * S1 + a[0, 6] * u
                nS2 = a[1, 0] * S1 + a[1, 1] * S2 + a[1, 6] * u
                nI = a[2, 0] * S1 + a[2, 1] * S2 + a[2, 2] * I + a[2, 6] * u
                nx1 = a[3, 0] * S1 + a[3, 1] * S2 + a[3, 2] * I + a[3, 3] * x1 + a[3, 6] * u
                nx2 = a[4, 0] * S1 + a[4, 1] * S2 + a[4, 2] * I + a[4, 4] * x2 + a[4, 6] * u
                nx3 = a[5, 0] * S1 + a[5, 1] * S2 + a[5, 2] * I + a[5, 5] * x3 + a[5, 6] * u
                D1, D2, S1, S2, I, x1, x2, x3 = nD1, nD2, nS1, nS2, nI, nx1, nx2, nx3
                if half == 0:
                    x1_h, x2_h, x3_h, ug_h = x1, x2, x3, D2 * inv_tau_d
            ug_1 = D2 * inv_tau_d
            # RK4 on (Q1, Q2) with h = 1 min.
            k1a, k1b = _glucose_rates(Q1, Q2, x1_0, x2_0, x3_0, ug_0, k12, F01, V_G, EGP0, variant)
            k2a, k2b = _glucose_rates(
                Q1 + 0.5 * k1a, Q2 + 0.5 * k1b, x1_h, x2_h, x3_h, ug_h, k12, F01, V_G, EGP0, variant
            )
            k3a, k3b = _glucose_rates(
                Q1 + 0.5 * k2a, Q2 + 0.5 * k2b, x1_h, x2_h, x3_h, ug_h, k12, F01, V_G, EGP0, variant
            )
            k4a, k4b = _glucose_rates(Q1 + k3a, Q2 + k3b, x1, x2, x3, ug_1, k12, F01, V_G, EGP0, variant)
            Q1 = Q1 + (k1a + 2.0 * k2a + 2.0 * k3a + k4a) / 6.0
            Q2 = Q2 + (k1b + 2.0 * k2b + 2.0 * k3b + k4b) / 6.0
            bg_out[p, t] = Q1 / V_G * MGDL_PER_MMOLL
        state[p, 0], state[p, 1] = D1, D2
        state[p, 2], state[p, 3], state[p, 4] = S1, S2, I
        state[p, 5], state[p, 6], state[p, 7] = x1, x2, x3
        state[p, 8], state[p, 9] = Q1, Q2


class Simulator(BatchedPatients):
    """A batch of Hovorka patients advanced minute by minute.

    ``params`` fixes the batch size n; ``variant`` names the model variant every patient
    follows (:data:`apsim.sim.model.VARIANTS`, SPEC §1). The state starts (and :meth:`reset`
    returns it) at the no-meal steady state under each patient's optimal basal rate b*
    (:attr:`b_star`, mU/min) of that variant, where plasma glucose is ``target_mgdl``.
    """

    _PER_PATIENT = ("_gut", "_ins")  # transitions (and substeps) that assign() copies with the rows

    family = "hovorka"

    def __init__(self, params: PatientParameters, target_mgdl: float = REFERENCE_MGDL,
                 variant: str = DEFAULT_VARIANT):
        self.params = params
        self.target_mgdl = float(target_mgdl)
        self._variant_code = variant_code(variant)
        self.variant = variant
        initial, self.b_star = steady_state(params, self.target_mgdl, variant)
        self._initial = np.ascontiguousarray(initial.T)
        self._state = self._initial.copy()
        self._param_matrix = params.as_matrix()
        self._gut, self._ins = transitions(params, 0.5)

    def assign(self, index: np.ndarray, source: Simulator, rows: np.ndarray) -> None:
        """Make patients ``index`` copies of ``source``'s patients ``rows`` (same variant and
        reference): their parameters, b*, steady state and transitions. Their state is left
        as it is; :meth:`reset` them to start at the new steady state.

        This is how a batch of n episode slots runs different patients of a cohort: the
        cohort's simulator is built once, and each slot takes a patient's rows when its
        episode starts.
        """
        if not isinstance(source, Simulator) or source.variant != self.variant or source.target_mgdl != self.target_mgdl:
            raise ValueError("assign() needs a source simulator of the same variant and glucose reference")
        self._copy_rows(index, source, rows)

    def glucose_mgdl(self) -> np.ndarray:
        """Current plasma glucose G = Q1/V_G of every patient [mg/dL], shape (n,)."""
        return self._state[:, 8] / self.params.V_G * MGDL_PER_MMOLL

    def advance(self, carbs_g_min: np.ndarray, insulin_mU_min: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Advance by m minutes with inputs held constant over each minute.

        ``carbs_g_min`` [g/min] and ``insulin_mU_min`` [mU/min] have shape (n, m): column j
        is held over minute j. Returns the plasma glucose [mg/dL] at the end of each minute,
        shape (n, m) (written into ``out`` when given).
        """
        carbs = np.ascontiguousarray(carbs_g_min, dtype=np.float64)
        insulin = np.ascontiguousarray(insulin_mU_min, dtype=np.float64)
        if carbs.shape != insulin.shape or carbs.ndim != 2 or carbs.shape[0] != self.n:
            raise ValueError(f"inputs must both have shape ({self.n}, minutes)")
        if out is None:
            out = np.empty(carbs.shape)
        _advance(self._state, self._param_matrix, self._gut, self._ins, carbs, insulin, out, self._variant_code)
        return out
