"""Equations, gastric emptying, steady state and basal rate of the UVA/Padova (2008) model.

The model is the meal glucose-insulin model of Dalla Man, Rizza and Cobelli, "Meal simulation
model of the glucose-insulin system", IEEE Trans. Biomed. Eng. 54(10) (2007), with its gastric
emptying from Dalla Man, Camilleri and Cobelli, IEEE Trans. Biomed. Eng. 53(12) (2006), in the
type 1 diabetes form of Kovatchev et al., "In silico preclinical trials: a proof of concept in
closed-loop control of type 1 diabetes", J. Diabetes Sci. Technol. 3(1) (2009): no insulin
secretion, subcutaneous insulin infusion, and a subcutaneous glucose compartment. It follows
simglucose 0.2.11's conventions where they differ from the papers (docs/uva-padova.md lists
each one): the meal dose D of gastric emptying is the stomach content at the start of the meal
plus the food taken since (:func:`meal_dose`); production is bounded below by zero; and the
derivatives of Gp, Gt, Ip, Il, Isc1, Isc2 and Gs are zero while their state is negative.

States, in this order (:data:`STATE_NAMES`), per kg of body weight except the gut:
qsto1, qsto2 [mg] (solid and liquid stomach), qgut [mg] (intestine), Gp, Gt [mg/kg] (plasma
and tissue glucose), Ip [pmol/kg] (plasma insulin), X [pmol/L] (insulin action on
utilisation), I1, Id [pmol/L] (delayed insulin signals acting on production), Il [pmol/kg]
(liver insulin), Isc1, Isc2 [pmol/kg] (subcutaneous insulin), Gs [mg/kg] (subcutaneous
glucose). Inputs: carbohydrate intake [g/min] and insulin infusion [mU/min], as at every
apsim interface. Plasma glucose is G = Gp/Vg [mg/dL].
"""

from __future__ import annotations

import numpy as np

from apsim.sim.uva_padova.params import UvaPadovaParameters

#: The 13 model states in storage order (module docstring for units).
STATE_NAMES: tuple[str, ...] = (
    "qsto1", "qsto2", "qgut", "Gp", "Gt", "Ip", "X", "I1", "Id", "Il", "Isc1", "Isc2", "Gs",
)
N_STATES = len(STATE_NAMES)

#: States whose derivative is zero while the state is negative (simglucose's clamping).
CLAMPED_STATES: tuple[str, ...] = ("Gp", "Gt", "Ip", "Il", "Isc1", "Isc2", "Gs")

#: 1 U of insulin is 6000 pmol, so 1 mU is 6 pmol.
PMOL_PER_MU = 6.0
#: Carbohydrate intake in mg per g.
MG_PER_G = 1000.0

#: The numerator of gastric emptying's tanh slopes (Dalla Man et al. 2006):
#: α = 5/(2·D·(1 − b)), β = 5/(2·D·d).
EMPTYING_SLOPE = 5.0


def insulin_pmol_kg_min(insulin_mU_min: np.ndarray, BW: np.ndarray) -> np.ndarray:
    """Insulin infusion [mU/min] as the model's input [pmol/kg/min]."""
    return PMOL_PER_MU * insulin_mU_min / BW


def meal_dose(qsto_at_meal_start_mg: np.ndarray, food_taken_mg: np.ndarray) -> np.ndarray:
    """The dose D [mg] of gastric emptying, as simglucose 0.2.11 defines it.

    Dalla Man et al. (2006) take D as the amount of the meal, eaten at once. simglucose eats a
    meal over several minutes and sets D to the stomach content qsto1 + qsto2 at the minute
    the meal starts plus the food eaten since (that minute's included), so D grows while the
    meal is eaten and keeps its value until the next meal starts.
    """
    return qsto_at_meal_start_mg + food_taken_mg


def gastric_emptying(qsto: np.ndarray, dose_mg: np.ndarray, p: UvaPadovaParameters) -> np.ndarray:
    """Rate of gastric emptying k_empt [1/min] at stomach content ``qsto`` [mg] (Dalla Man et al.
    2006; simglucose's ``kgut``):

        k_empt = kmin + (kmax − kmin)/2 · (tanh(α·(qsto − b·D)) − tanh(β·(qsto − d·D)) + 2),

    α = 5/(2·D·(1 − b)), β = 5/(2·D·d). With no dose yet (D = 0, before the first meal) it is
    kmax.
    """
    dose = np.asarray(dose_mg, dtype=np.float64)
    safe = np.where(dose > 0, dose, 1.0)
    alpha = EMPTYING_SLOPE / (2.0 * safe * (1.0 - p.b))
    beta = EMPTYING_SLOPE / (2.0 * safe * p.d)
    k = p.kmin + (p.kmax - p.kmin) / 2.0 * (
        np.tanh(alpha * (qsto - p.b * safe)) - np.tanh(beta * (qsto - p.d * safe)) + 2.0
    )
    return np.where(dose > 0, k, p.kmax)


def derivatives(
    state: np.ndarray,
    carbs_g_min: np.ndarray,
    insulin_mU_min: np.ndarray,
    dose_mg: np.ndarray,
    p: UvaPadovaParameters,
) -> np.ndarray:
    """Time derivative of ``state`` (shape (13, n)), per minute.

    ``carbs_g_min`` [g/min], ``insulin_mU_min`` [mU/min] and the gastric-emptying dose
    ``dose_mg`` [mg] (:func:`meal_dose`) have shape (n,). This is the straightforward form of
    the equations, used by the reference solver in the tests and benchmarks; the production
    integrator in :mod:`apsim.sim.uva_padova.integrator` solves the linear insulin part exactly.
    """
    qsto1, qsto2, qgut, Gp, Gt, Ip, X, I1, Id, Il, Isc1, Isc2, Gs = state
    d = MG_PER_G * carbs_g_min  # mg/min
    u = insulin_pmol_kg_min(insulin_mU_min, p.BW)  # pmol/kg/min
    k_empt = gastric_emptying(qsto1 + qsto2, dose_mg, p)
    Ra = p.f * p.kabs * qgut / p.BW  # mg/kg/min
    EGP = np.maximum(p.kp1 - p.kp2 * Gp - p.kp3 * Id, 0.0)
    E = np.where(Gp > p.ke2, p.ke1 * (Gp - p.ke2), 0.0)
    Uid = (p.Vm0 + p.Vmx * X) * Gt / (p.Km0 + Gt)
    I = Ip / p.Vi  # pmol/L
    rates = np.array(
        [
            -p.kmax * qsto1 + d,
            p.kmax * qsto1 - k_empt * qsto2,
            k_empt * qsto2 - p.kabs * qgut,
            EGP + Ra - p.Fsnc - E - p.k1 * Gp + p.k2 * Gt,
            -Uid + p.k1 * Gp - p.k2 * Gt,
            -(p.m2 + p.m4) * Ip + p.m1 * Il + p.ka1 * Isc1 + p.ka2 * Isc2,
            -p.p2u * X + p.p2u * (I - p.Ib),
            -p.ki * (I1 - I),
            -p.ki * (Id - I1),
            -(p.m1 + p.m30) * Il + p.m2 * Ip,
            u - (p.ka1 + p.kd) * Isc1,
            p.kd * Isc1 - p.ka2 * Isc2,
            -p.ksc * Gs + p.ksc * Gp,
        ]
    )
    for name in CLAMPED_STATES:
        i = STATE_NAMES.index(name)
        rates[i] = np.where(state[i] >= 0, rates[i], 0.0)
    return rates


def insulin_clearance(p: UvaPadovaParameters) -> np.ndarray:
    """Steady-state clearance of plasma insulin [1/min]: at steady state the appearance
    ka1·Isc1 + ka2·Isc2 equals the infusion u, Il = m2·Ip/(m1 + m30), and so
    u = Ip·(m2 + m4 − m1·m2/(m1 + m30))."""
    return p.m2 + p.m4 - p.m1 * p.m2 / (p.m1 + p.m30)


def _steady_insulin_roots(p: UvaPadovaParameters, Gp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plasma insulin concentration I [pmol/L] that holds plasma glucose mass ``Gp`` [mg/kg]
    steady with no meal, and whether it exists, each of shape (n,) (I is NaN where not).

    At steady state X = I − Ib, Id = I, and with EGP > 0 the plasma equation gives
    Gt = α + β·I with α = (Fsnc + E + (k1 + kp2)·Gp − kp1)/k2 and β = kp3/k2; the tissue
    equation then reads (c + Vmx·I)·Gt = (N0 − kp3·I)·(Km0 + Gt), with c = Vm0 − Vmx·Ib and
    N0 = kp1 − kp2·Gp − Fsnc − E, a quadratic a2·I² + a1·I + a0 = 0 in I. Its root with
    positive uptake N0 − kp3·I and positive Gt is the steady state.
    """
    E = np.where(Gp > p.ke2, p.ke1 * (Gp - p.ke2), 0.0)
    alpha = (p.Fsnc + E + (p.k1 + p.kp2) * Gp - p.kp1) / p.k2
    beta = p.kp3 / p.k2
    c = p.Vm0 - p.Vmx * p.Ib
    N0 = p.kp1 - p.kp2 * Gp - p.Fsnc - E
    a2 = (p.Vmx + p.kp3) * beta
    a1 = c * beta + p.Vmx * alpha - N0 * beta + p.kp3 * (p.Km0 + alpha)
    a0 = c * alpha - N0 * (p.Km0 + alpha)
    disc = a1 * a1 - 4.0 * a2 * a0
    with np.errstate(invalid="ignore"):
        roots = np.stack([(-a1 + np.sqrt(disc)) / (2.0 * a2), (-a1 - np.sqrt(disc)) / (2.0 * a2)])
    Gt = alpha + beta * roots
    valid = (disc >= 0) & (roots > 0) & (Gt > 0) & (N0 - p.kp3 * roots > 0)
    exists = valid.any(axis=0)
    return np.where(valid[0], roots[0], np.where(valid[1], roots[1], np.nan)), exists


def _steady_insulin(p: UvaPadovaParameters, Gp: np.ndarray) -> np.ndarray:
    """:func:`_steady_insulin_roots`' I [pmol/L]; ValueError when a patient has none."""
    I, exists = _steady_insulin_roots(p, Gp)
    if not np.all(exists):
        raise ValueError("no basal insulin holds these UVA/Padova patients' glucose steady")
    return I


def has_steady_state(p: UvaPadovaParameters, glucose_mgdl: np.ndarray | None = None) -> np.ndarray:
    """Which patients have a no-meal steady state at plasma glucose ``glucose_mgdl`` [mg/dL]
    (each patient's own basal glucose Gb when None): a boolean array of shape (n,).

    One exists when a positive plasma insulin holds the glucose with positive tissue glucose
    and positive insulin-dependent uptake (:func:`_steady_insulin_roots`).
    """
    G = p.Gb if glucose_mgdl is None else np.broadcast_to(np.asarray(glucose_mgdl, dtype=np.float64), (p.n,))
    with np.errstate(all="ignore"):
        return _steady_insulin_roots(p, G * p.Vg)[1]


def steady_state(p: UvaPadovaParameters, glucose_mgdl: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The no-meal steady state at plasma glucose ``glucose_mgdl`` [mg/dL] (each patient's own
    basal glucose Gb when None), and the constant infusion that holds it [mU/min].

    Returns ``(state, basal)``: ``state`` of shape (13, n) in :data:`STATE_NAMES` order, and
    ``basal`` of shape (n,). At Gb, ``basal`` is simglucose's u2ss [pmol/kg/min] × BW / 6,
    the patient's own steady-state basal rate, which is b* for this family.
    """
    G = p.Gb if glucose_mgdl is None else np.broadcast_to(np.asarray(glucose_mgdl, dtype=np.float64), (p.n,))
    Gp = G * p.Vg
    I = _steady_insulin(p, Gp)
    Ip = I * p.Vi
    u = Ip * insulin_clearance(p)  # pmol/kg/min
    Il = p.m2 * Ip / (p.m1 + p.m30)
    Isc1 = u / (p.ka1 + p.kd)
    Isc2 = p.kd * Isc1 / p.ka2
    Gt = (p.Fsnc + np.where(Gp > p.ke2, p.ke1 * (Gp - p.ke2), 0.0) + (p.k1 + p.kp2) * Gp + p.kp3 * I - p.kp1) / p.k2
    zeros = np.zeros(p.n)
    state = np.array([zeros, zeros, zeros, Gp, Gt, Ip, I - p.Ib, I, I, Il, Isc1, Isc2, Gp])
    return state, u * p.BW / PMOL_PER_MU


def optimal_basal(p: UvaPadovaParameters) -> np.ndarray:
    """b* [mU/min] of this family: each patient's own steady-state basal rate at its basal
    glucose Gb (simglucose's u2ss × BW / 6), not the rate that would hold 108 mg/dL."""
    return steady_state(p)[1]
