"""Right-hand side, steady state and optimal basal rate of the Hovorka (2004) model.

Equations follow Hovorka et al. (2004), Physiol. Meas. 25, eqs. (1)-(6) and (10)-(13), with
the renal clearance and the insulin-independent flux of SPEC §1. States, in this order:
D1, D2 [mmol] (gut), S1, S2 [mU] (subcutaneous insulin), I [mU/L] (plasma insulin),
x1, x2 [1/min], x3 [-] (insulin action), Q1, Q2 [mmol] (glucose masses).

Two model variants (SPEC §1, "Model variants") differ only in the two glucose losses of
dQ1/dt, with G = Q1/V_G [mmol/L]:

- ``hovorka2004`` (the published equations, the default):
  F01c = F01 if G ≥ 4.5 else F01·G/4.5 (eq. 12), and
  F_R = 0.003·(G − 9)·V_G if G ≥ 9 else 0 (eq. 13);
- ``cambridge`` (what the source study's code ran):
  F01c = (F01/0.85)·G/(G + 1) at every G, and
  F_R = 0.003·(G − 14)·V_G if G ≥ 14 else 0 (a renal threshold of 14 mmol/L).

b* and the steady state are computed from the chosen variant's equations.
"""

from __future__ import annotations

import numpy as np

from apsim.sim.params import PatientParameters

#: State names in storage order.
STATE_NAMES: tuple[str, ...] = ("D1", "D2", "S1", "S2", "I", "x1", "x2", "x3", "Q1", "Q2")
N_STATES = len(STATE_NAMES)

#: Molar mass of glucose [g/mol]; 1 mmol/L = 18.01577 mg/dL.
M_WG = 180.1577
MGDL_PER_MMOLL = M_WG / 10.0

#: Model variants, in the order of their integer codes (the compiled kernel's flag).
VARIANTS: tuple[str, ...] = ("hovorka2004", "cambridge")
HOVORKA2004, CAMBRIDGE = 0, 1
DEFAULT_VARIANT = "hovorka2004"

#: hovorka2004: plasma glucose [mmol/L] below which F01c falls linearly (eq. 12).
G_F01_THRESHOLD = 4.5
#: hovorka2004: plasma glucose [mmol/L] above which renal clearance F_R starts (eq. 13).
G_RENAL_THRESHOLD = 9.0
#: Renal clearance rate [1/min], both variants.
RENAL_RATE = 0.003

#: cambridge: F01c = (F01/CAMBRIDGE_F01_FRACTION)·G/(G + CAMBRIDGE_F01_HALF_MMOL).
CAMBRIDGE_F01_FRACTION = 0.85
CAMBRIDGE_F01_HALF_MMOL = 1.0
#: cambridge: renal threshold [mmol/L].
CAMBRIDGE_RENAL_THRESHOLD = 14.0

#: Glucose reference of the optimal basal rate [mg/dL].
REFERENCE_MGDL = 108.0


def variant_code(variant: str) -> int:
    """The integer code of a model variant (its index in :data:`VARIANTS`); unknown names raise."""
    try:
        return VARIANTS.index(variant)
    except ValueError:
        raise ValueError(f"unknown model variant {variant!r}; known: {', '.join(VARIANTS)}") from None


def f01c(F01: np.ndarray, G: np.ndarray, variant: str = DEFAULT_VARIANT) -> np.ndarray:
    """Insulin-independent glucose flux F01c [mmol/min] at plasma glucose G [mmol/L].

    ``hovorka2004``: eq. 12 of Hovorka (2004); ``cambridge``: (F01/0.85)·G/(G + 1).
    """
    if variant_code(variant) == CAMBRIDGE:
        return F01 / CAMBRIDGE_F01_FRACTION * G / (G + CAMBRIDGE_F01_HALF_MMOL)
    return np.where(G >= G_F01_THRESHOLD, F01, F01 * G / G_F01_THRESHOLD)


def renal_clearance(V_G: np.ndarray, G: np.ndarray, variant: str = DEFAULT_VARIANT) -> np.ndarray:
    """Renal glucose clearance F_R [mmol/min] at plasma glucose G [mmol/L].

    0.003·(G − G_th)·V_G above the threshold G_th, else 0, with G_th = 9 mmol/L for
    ``hovorka2004`` (eq. 13) and 14 mmol/L for ``cambridge``.
    """
    threshold = CAMBRIDGE_RENAL_THRESHOLD if variant_code(variant) == CAMBRIDGE else G_RENAL_THRESHOLD
    return np.where(G >= threshold, RENAL_RATE * (G - threshold) * V_G, 0.0)


def derivatives(
    state: np.ndarray,
    carbs_g_min: np.ndarray,
    insulin_mU_min: np.ndarray,
    p: PatientParameters,
    variant: str = DEFAULT_VARIANT,
) -> np.ndarray:
    """Time derivative of ``state`` (shape (10, n)), per minute, under model ``variant``.

    ``carbs_g_min`` is the carbohydrate intake d(t) [g/min] and ``insulin_mU_min`` the
    insulin infusion u(t) [mU/min], each of shape (n,). This is the straightforward form
    of the equations, used by the reference solver in the tests and benchmarks; the
    production integrator in :mod:`apsim.sim.integrator` solves the linear parts exactly.
    """
    D1, D2, S1, S2, I, x1, x2, x3, Q1, Q2 = state
    D = 1000.0 * carbs_g_min / M_WG  # mmol/min
    G = Q1 / p.V_G
    U_G = D2 / p.tau_D
    U_I = S2 / p.tau_S
    egp = np.maximum(p.EGP0 * (1.0 - x3), 0.0)
    losses = f01c(p.F01, G, variant) + renal_clearance(p.V_G, G, variant)
    return np.array(
        [
            p.A_G * D - D1 / p.tau_D,
            (D1 - D2) / p.tau_D,
            insulin_mU_min - S1 / p.tau_S,
            (S1 - S2) / p.tau_S,
            U_I / p.V_I - p.k_e * I,
            -p.k_a1 * x1 + p.S_IT * p.k_a1 * I,
            -p.k_a2 * x2 + p.S_ID * p.k_a2 * I,
            -p.k_a3 * x3 + p.S_IE * p.k_a3 * I,
            U_G - losses - x1 * Q1 + p.k12 * Q2 + egp,
            x1 * Q1 - (p.k12 + x2) * Q2,
        ]
    )


def _plasma_insulin_at(
    p: PatientParameters, target_mmol: np.ndarray, variant: str = DEFAULT_VARIANT
) -> np.ndarray:
    """Steady plasma insulin I [mU/L] that holds glucose at ``target_mmol`` with no meals.

    At steady state x1 = S_IT·I, x2 = S_ID·I, x3 = S_IE·I and Q2 = x1·Q1/(k12 + x2). Putting
    these into dQ1/dt = 0 and multiplying by (k12 + S_ID·I) gives a quadratic a·I² + b·I + c = 0
    (valid while S_IE·I < 1, which holds at the root because EGP would vanish beyond it).
    The losses F01c + F_R depend on G only, so at the fixed target they are one constant,
    whichever the variant.
    """
    Q1 = target_mmol * p.V_G
    loss = f01c(p.F01, target_mmol, variant) + renal_clearance(p.V_G, target_mmol, variant)
    if np.any(p.EGP0 <= loss):
        raise ValueError(
            "no basal rate reaches the glucose reference: endogenous production EGP0 does not "
            "exceed the insulin-independent losses"
        )
    a = -Q1 * p.S_IT * p.S_ID - p.EGP0 * p.S_IE * p.S_ID
    b = -loss * p.S_ID + p.EGP0 * (p.S_ID - p.S_IE * p.k12)
    c = p.k12 * (p.EGP0 - loss)
    # a < 0 < c, so the roots have opposite signs; this is the positive one.
    return (-b - np.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)


def optimal_basal(
    p: PatientParameters, target_mgdl: float = REFERENCE_MGDL, variant: str = DEFAULT_VARIANT
) -> np.ndarray:
    """Optimal basal rate b* [mU/min] under model ``variant``: the constant infusion whose
    no-meal steady state sits at ``target_mgdl``. At steady state U_I = u and
    I = u/(V_I·k_e) (eqs. 4-5)."""
    I = _plasma_insulin_at(p, np.full(p.n, target_mgdl / MGDL_PER_MMOLL), variant)
    return I * p.V_I * p.k_e


def steady_state(
    p: PatientParameters, target_mgdl: float = REFERENCE_MGDL, variant: str = DEFAULT_VARIANT
) -> tuple[np.ndarray, np.ndarray]:
    """The no-meal steady state under b*, and b* itself, under model ``variant``.

    Returns ``(state, b_star)`` with ``state`` of shape (10, n) in :data:`STATE_NAMES` order
    and ``b_star`` [mU/min] of shape (n,). Glucose sits at ``target_mgdl``.
    """
    G = np.full(p.n, target_mgdl / MGDL_PER_MMOLL)
    I = _plasma_insulin_at(p, G, variant)
    u = I * p.V_I * p.k_e
    x1, x2, x3 = p.S_IT * I, p.S_ID * I, p.S_IE * I
    Q1 = G * p.V_G
    Q2 = x1 * Q1 / (p.k12 + x2)
    S = u * p.tau_S
    zeros = np.zeros(p.n)
    return np.array([zeros, zeros, S, S, I, x1, x2, x3, Q1, Q2]), u
