"""Fast batched integrator of the UVA/Padova (2008) model, one-minute input steps.

Inputs (carbohydrate intake and insulin infusion) are held constant over each minute, as
simglucose holds them. Each minute is split into ``substeps`` equal steps h per patient
(:func:`substeps`: the glucose part's fastest rate times h stays below
:data:`MAX_RATE_STEP`; one step for most patients). Over each step:

- the linear insulin part (Isc1, Isc2, Ip, Il, I1, Id, X, driven by the infusion and the
  constant basal insulin Ib of X's equation) is advanced exactly (Van Loan's matrix
  exponential, as :mod:`apsim.sim.linear` does for Hovorka) to h/2 and h;
- the gut, which depends on nothing but the intake, is advanced on its own (:func:`_gut_step`):
  the solid stomach qsto1 exactly, (qsto2, qgut) by RK4 in pieces fine enough for the gut's
  rates and for gastric emptying's tanh switch, which for patients with b near 1 happens
  within a fraction of a minute; the same RK4 integrates qgut, so that the meal's rate of
  appearance Ra enters the glucose step as its integral A, not as samples;
- (Gp − A, Gt, Gs) take one classical Runge-Kutta (RK4) step whose stages use the exact X
  and Id and the gut's A at t, t + h/2 and t + h.

Gastric emptying's dose D (:func:`apsim.sim.uva_padova.model.meal_dose`) is simglucose's: the
simulator keeps, beside the 13 model states, the stomach content at the start of the current
meal, the food eaten since, and the previous minute's intake (a meal starts in a minute with
intake after a minute without). These three are part of :attr:`UvaPadovaSimulator.state`, so a
copy of the state continues exactly. The error against a tight-tolerance ``solve_ivp``
reference and against simglucose itself is measured in the tests and in ``benchmarks/``.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from scipy.linalg import expm

from apsim.sim.batch import BatchedPatients
from apsim.sim.uva_padova.model import EMPTYING_SLOPE, MG_PER_G, PMOL_PER_MU, STATE_NAMES, steady_state
from apsim.sim.uva_padova.params import PARAMETER_NAMES, UvaPadovaParameters

#: Columns of the simulator state after the 13 model states: the stomach content when the
#: current meal started [mg], the food eaten since [mg], and the previous minute's intake [g/min].
MEMORY_NAMES: tuple[str, ...] = ("qsto_meal_start", "food_taken", "last_carbs")
SIM_STATE_NAMES: tuple[str, ...] = (*STATE_NAMES, *MEMORY_NAMES)
N_SIM_STATES = len(SIM_STATE_NAMES)

#: Largest rate [1/min] of the nonlinear part times the step h [min]. RK4's error per step on
#: a decay of rate k is about (k·h)^5/120: 1e-4 at k·h = 0.4.
MAX_RATE_STEP = 0.4

#: Gastric emptying: each RK4 piece of the gut moves a tanh argument by at most this much
#: [-]; beyond SATURATED from zero a tanh is flat (1 − tanh(8) = 2e-7); at most MAX_PIECES
#: pieces per step.
SWITCH_STEP = 0.25
SATURATED = 8.0
MAX_PIECES = 256

#: The insulin part's states, in the order of the transition matrices.
INSULIN_STATES: tuple[str, ...] = ("Isc1", "Isc2", "Ip", "Il", "I1", "Id", "X")

_P = {name: i for i, name in enumerate(PARAMETER_NAMES)}
_BW, _KMAX, _KMIN, _B, _D = _P["BW"], _P["kmax"], _P["kmin"], _P["b"], _P["d"]
_KABS, _F, _VG, _K1, _K2 = _P["kabs"], _P["f"], _P["Vg"], _P["k1"], _P["k2"]
_FSNC, _KE1, _KE2, _KP1, _KP2, _KP3 = _P["Fsnc"], _P["ke1"], _P["ke2"], _P["kp1"], _P["kp2"], _P["kp3"]
_VM0, _VMX, _KM0, _KSC = _P["Vm0"], _P["Vmx"], _P["Km0"], _P["ksc"]


def substeps(p: UvaPadovaParameters) -> np.ndarray:
    """Steps per minute of each patient: the fastest rate of the glucose part (exchange
    k1 + k2 + kp2 with basal utilisation Vm0/Km0, the sensor's ksc) over
    :data:`MAX_RATE_STEP`, rounded up. The gut takes its own pieces within each step."""
    fastest = np.max(np.stack([p.k1 + p.k2 + p.kp2 + p.Vm0 / p.Km0, p.ksc]), axis=0)
    return np.maximum(1, np.ceil(fastest / MAX_RATE_STEP)).astype(np.int64)


#: Structural non-zeros of the insulin part's half-step transition [Φ | Γ] (7 × 9).
_INSULIN_STRUCTURE = np.zeros((7, 9), dtype=bool)
for _row, _columns in enumerate(([0, 7], [0, 1, 7], [0, 1, 2, 3, 7], [0, 1, 2, 3, 7], [0, 1, 2, 3, 4, 7],
                                 [0, 1, 2, 3, 4, 5, 7], [0, 1, 2, 3, 6, 7, 8])):
    _INSULIN_STRUCTURE[_row, _columns] = True


def insulin_matrices(p: UvaPadovaParameters, i: int) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time (A, B) of the insulin part of patient ``i`` (:data:`INSULIN_STATES`);
    inputs the infusion [pmol/kg/min] and a constant 1 (for X's −p2u·Ib)."""
    A = np.zeros((7, 7))
    A[0, 0] = -(p.ka1[i] + p.kd[i])
    A[1, 0], A[1, 1] = p.kd[i], -p.ka2[i]
    A[2, 0], A[2, 1], A[2, 2], A[2, 3] = p.ka1[i], p.ka2[i], -(p.m2[i] + p.m4[i]), p.m1[i]
    A[3, 2], A[3, 3] = p.m2[i], -(p.m1[i] + p.m30[i])
    A[4, 2], A[4, 4] = p.ki[i] / p.Vi[i], -p.ki[i]
    A[5, 4], A[5, 5] = p.ki[i], -p.ki[i]
    A[6, 2], A[6, 6] = p.p2u[i] / p.Vi[i], -p.p2u[i]
    B = np.zeros((7, 2))
    B[0, 0] = 1.0
    B[6, 1] = -p.p2u[i] * p.Ib[i]
    return A, B


def insulin_transitions(p: UvaPadovaParameters, steps: np.ndarray) -> np.ndarray:
    """[Φ | Γ] of the insulin part over half a step, 1/(2·steps) min, per patient: (n, 7, 9).

    Patients with identical parameters share one matrix exponential. Entries that are zero in
    the structure of the insulin part are exactly zero (checked), as the compiled step assumes.
    """
    key = np.column_stack([p.as_matrix(), steps])
    unique, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    out = np.empty((unique.shape[0], 7, 9))
    for j, i in enumerate(first):
        A, B = insulin_matrices(p, int(i))
        M = np.zeros((9, 9))
        M[:7, :7], M[:7, 7:] = A, B
        out[j] = expm(M / (2.0 * steps[i]))[:7, :]
    if np.any(out[:, ~_INSULIN_STRUCTURE] != 0.0):
        raise ValueError("the insulin transition has entries outside the insulin part's structure")
    return np.ascontiguousarray(out[inverse.reshape(-1)])


@numba.njit(cache=True)
def _tanh(x):
    """tanh(x) from one exponential: (1 − e^(−2|x|))/(1 + e^(−2|x|)) with x's sign, within an ulp
    of ``math.tanh`` and cheaper (gastric emptying needs two per evaluation)."""
    e = math.exp(-2.0 * abs(x))
    t = (1.0 - e) / (1.0 + e)
    return t if x >= 0.0 else -t


@numba.njit(cache=True)
def _gut_rates(qsto1, qsto2, qgut, alpha, beta, dose, kmax, kmin, b, d, kabs):
    """d(qsto2, qgut)/dt [mg/min] (Dalla Man et al. 2006; simglucose's k_empt, kmax with no dose)."""
    if dose > 0.0:
        qsto = qsto1 + qsto2
        k_empt = kmin + (kmax - kmin) / 2.0 * (_tanh(alpha * (qsto - b * dose)) - _tanh(beta * (qsto - d * dose)) + 2.0)
    else:
        k_empt = kmax
    return kmax * qsto1 - k_empt * qsto2, k_empt * qsto2 - kabs * qgut


@numba.njit(cache=True)
def _gut_pieces(qsto1, qsto2, d_mg, h, alpha, beta, dose, kmax, b, d, base):
    """RK4 pieces of the gut over a step of ``h`` minutes that keep gastric emptying's switch
    resolved.

    ``base`` pieces keep the gut's own rates (kabs, kmax) times the piece below
    :data:`MAX_RATE_STEP`. k_empt switches between kmax and kmin as the stomach content
    crosses b·D and d·D, within a change of 1/α or 1/β [mg]. Far from both (every tanh
    saturated for the whole step) ``base`` pieces suffice; near them, enough that each tanh
    argument moves by at most :data:`SWITCH_STEP`, bounding |dqsto/dt| by the intake plus
    kmax·qsto2. More than one piece is always an even number, so that one piece ends at h/2.
    """
    pieces = base
    if dose > 0.0:
        qsto = qsto1 + qsto2
        flow = (d_mg + kmax * qsto2) * h  # bounds |Δqsto| over the step [mg]
        moved = 0.0  # the largest move of a tanh argument that is not saturated
        for slope, centre in ((alpha, b * dose), (beta, d * dose)):
            if abs(slope * (qsto - centre)) <= slope * flow + SATURATED:
                moved = max(moved, slope * flow)
        pieces = min(max(int(math.ceil(moved / SWITCH_STEP)), base), MAX_PIECES)
    if pieces > 1 and pieces % 2:
        pieces += 1
    return pieces


@numba.njit(cache=True)
def _gut_step(qsto1, qsto2, qgut, d_mg, h, alpha, beta, dose, prm, base):
    """Advance the gut over a step of ``h`` minutes: qsto1 exactly, (qsto2, qgut) by RK4 in
    :func:`_gut_pieces` pieces, and the integral A of qgut [mg·min] (dA/dt = qgut, in the same
    RK4). Returns the new (qsto1, qsto2, qgut), and qgut and A at h/2 and A at h.

    With one piece, qgut and A at h/2 come from the cubic Hermite interpolant of qgut on
    [0, h] through its values and slopes at both ends (the slope at h taken from RK4's last
    stage): qgut(h/2) = (q0 + q1)/2 + h·(q0' − q1')/8 and
    A(h/2) = h·(13·q0 + 3·q1)/32 + h²·(11·q0' − 5·q1')/192.
    """
    kmax, kmin, b, d, kabs = prm[_KMAX], prm[_KMIN], prm[_B], prm[_D], prm[_KABS]
    pieces = _gut_pieces(qsto1, qsto2, d_mg, h, alpha, beta, dose, kmax, b, d, base)
    s = h / pieces
    half = math.exp(-kmax * s / 2.0)
    q_inf = d_mg / kmax  # qsto1 relaxes to d/kmax: qsto1(t + r) = q_inf + (qsto1 - q_inf)·exp(-kmax·r)
    q0, area, qgut_h, area_h, slope_0, slope_1 = qgut, 0.0, 0.0, 0.0, 0.0, 0.0
    for k in range(pieces):
        s_h = q_inf + (qsto1 - q_inf) * half
        s_1 = q_inf + (s_h - q_inf) * half
        a1, b1 = _gut_rates(qsto1, qsto2, qgut, alpha, beta, dose, kmax, kmin, b, d, kabs)
        a2, b2 = _gut_rates(s_h, qsto2 + 0.5 * s * a1, qgut + 0.5 * s * b1, alpha, beta, dose, kmax, kmin, b, d, kabs)
        a3, b3 = _gut_rates(s_h, qsto2 + 0.5 * s * a2, qgut + 0.5 * s * b2, alpha, beta, dose, kmax, kmin, b, d, kabs)
        a4, b4 = _gut_rates(s_1, qsto2 + s * a3, qgut + s * b3, alpha, beta, dose, kmax, kmin, b, d, kabs)
        if k == 0:
            slope_0 = b1
        slope_1 = b4
        area += s * (qgut + s * (b1 + b2 + b3) / 6.0)  # RK4's quadrature of qgut
        qsto2 += s * (a1 + 2.0 * a2 + 2.0 * a3 + a4) / 6.0
        qgut += s * (b1 + 2.0 * b2 + 2.0 * b3 + b4) / 6.0
        qsto1 = s_1
        if 2 * (k + 1) == pieces:
            qgut_h, area_h = qgut, area
    if pieces == 1:
        qgut_h = (q0 + qgut) / 2.0 + h * (slope_0 - slope_1) / 8.0
        area_h = h * (13.0 * q0 + 3.0 * qgut) / 32.0 + h * h * (11.0 * slope_0 - 5.0 * slope_1) / 192.0
    return qsto1, qsto2, qgut, qgut_h, area_h, area


@numba.njit(cache=True)
def _insulin_half_step(a, z, u):
    """z ← Φ·z + Γ·(u, 1), in place, for the insulin part's half-step transition ``a`` = [Φ | Γ]
    (:func:`insulin_transitions`), reading only its structural non-zeros: Isc1 feeds Isc2, both
    feed Ip and Il, which exchange, and those four feed I1 → Id and X (Ib enters X only)."""
    z0, z1, z2, z3, z4, z5, z6 = z[0], z[1], z[2], z[3], z[4], z[5], z[6]
    z[0] = a[0, 7] * u + a[0, 0] * z0
    z[1] = a[1, 7] * u + a[1, 0] * z0 + a[1, 1] * z1
    z[2] = a[2, 7] * u + a[2, 0] * z0 + a[2, 1] * z1 + a[2, 2] * z2 + a[2, 3] * z3
    z[3] = a[3, 7] * u + a[3, 0] * z0 + a[3, 1] * z1 + a[3, 2] * z2 + a[3, 3] * z3
    z[4] = a[4, 7] * u + a[4, 0] * z0 + a[4, 1] * z1 + a[4, 2] * z2 + a[4, 3] * z3 + a[4, 4] * z4
    z[5] = a[5, 7] * u + a[5, 0] * z0 + a[5, 1] * z1 + a[5, 2] * z2 + a[5, 3] * z3 + a[5, 4] * z4 + a[5, 5] * z5
    z[6] = a[6, 7] * u + a[6, 8] + a[6, 0] * z0 + a[6, 1] * z1 + a[6, 2] * z2 + a[6, 3] * z3 + a[6, 6] * z6


@numba.njit(cache=True)
def _glucose_rates(Gp, Gt, Gs, X, Id, Ra, prm):
    """d(Gp − A, Gt, Gs)/dt [mg/kg/min], A the integral of the meal's appearance Ra since the
    step began: dGp/dt minus Ra (Dalla Man et al. 2007, with simglucose's bound and clamping)."""
    egp = prm[_KP1] - prm[_KP2] * Gp - prm[_KP3] * Id
    if egp < 0.0:
        egp = 0.0
    renal = prm[_KE1] * (Gp - prm[_KE2]) if Gp > prm[_KE2] else 0.0
    k1, k2 = prm[_K1], prm[_K2]
    d_Gp = egp - prm[_FSNC] - renal - k1 * Gp + k2 * Gt if Gp >= 0.0 else -Ra
    uptake = (prm[_VM0] + prm[_VMX] * X) * Gt / (prm[_KM0] + Gt)
    d_Gt = -uptake + k1 * Gp - k2 * Gt if Gt >= 0.0 else 0.0
    d_Gs = prm[_KSC] * (Gp - Gs) if Gs >= 0.0 else 0.0
    return d_Gp, d_Gt, d_Gs


@numba.njit(cache=True)
def _advance(state, params, ins, steps, carbs, insulin, bg_out, gs_out):
    """Advance every patient by ``carbs.shape[1]`` minutes, in place.

    state (n, 16) in :data:`SIM_STATE_NAMES` order; params (n, 32); ins (n, 7, 9) half-step
    insulin transitions [Φ | Γ]; steps (n,) steps per minute; carbs [g/min] and insulin
    [mU/min] are (n, m); bg_out (n, m) receives the plasma glucose Gp/Vg [mg/dL] at the end of
    each minute, and gs_out, (n, m) or (n, 0) for none, the subcutaneous glucose Gs/Vg.
    """
    n, m = carbs.shape
    keep_gs = gs_out.shape[1] > 0
    z = np.empty(7)
    for p in range(n):
        prm = params[p]
        a = ins[p]
        qsto1, qsto2, qgut = state[p, 0], state[p, 1], state[p, 2]
        Gp, Gt, Gs = state[p, 3], state[p, 4], state[p, 12]
        z[0], z[1], z[2], z[3] = state[p, 10], state[p, 11], state[p, 5], state[p, 9]
        z[4], z[5], z[6] = state[p, 7], state[p, 8], state[p, 6]
        q_start, food, last = state[p, 13], state[p, 14], state[p, 15]
        bw, vg = prm[_BW], prm[_VG]
        ra_per_mg = prm[_F] * prm[_KABS] / bw  # Ra = f·kabs·qgut/BW [mg/kg/min]
        h = 1.0 / steps[p]
        fastest_gut = max(prm[_KABS], prm[_KMAX])
        base = max(1, int(math.ceil(fastest_gut * h / MAX_RATE_STEP)))
        for t in range(m):
            c = carbs[p, t]
            if c > 0.0 and last <= 0.0:  # a meal starts: simglucose's dose D restarts
                q_start = qsto1 + qsto2
                food = 0.0
            if c > 0.0:
                food += MG_PER_G * c
            last = c
            dose = q_start + food
            alpha = EMPTYING_SLOPE / (2.0 * dose * (1.0 - prm[_B])) if dose > 0.0 else 0.0
            beta = EMPTYING_SLOPE / (2.0 * dose * prm[_D]) if dose > 0.0 else 0.0
            d_mg = MG_PER_G * c
            u = PMOL_PER_MU * insulin[p, t] / bw
            for _ in range(steps[p]):
                # The gut over the step: Ra and its integral A at t, t+h/2, t+h.
                ra_0 = ra_per_mg * qgut
                qsto1, qsto2, qgut, qgut_h, area_h, area_1 = _gut_step(
                    qsto1, qsto2, qgut, d_mg, h, alpha, beta, dose, prm, base)
                ra_h, ra_1 = ra_per_mg * qgut_h, ra_per_mg * qgut
                A_h, A_1 = ra_per_mg * area_h, ra_per_mg * area_1
                # Insulin part exactly over both halves: X and Id at t, t+h/2, t+h.
                x_0, id_0 = z[6], z[5]
                for half in range(2):
                    _insulin_half_step(a, z, u)
                    if half == 0:
                        x_h, id_h = z[6], z[5]
                # RK4 on (Gp − A, Gt, Gs); each stage sees Gp = (Gp − A) + A at its time.
                P0 = Gp
                k1a, k1b, k1c = _glucose_rates(P0, Gt, Gs, x_0, id_0, ra_0, prm)
                k2a, k2b, k2c = _glucose_rates(P0 + 0.5 * h * k1a + A_h, Gt + 0.5 * h * k1b, Gs + 0.5 * h * k1c,
                                               x_h, id_h, ra_h, prm)
                k3a, k3b, k3c = _glucose_rates(P0 + 0.5 * h * k2a + A_h, Gt + 0.5 * h * k2b, Gs + 0.5 * h * k2c,
                                               x_h, id_h, ra_h, prm)
                k4a, k4b, k4c = _glucose_rates(P0 + h * k3a + A_1, Gt + h * k3b, Gs + h * k3c, z[6], z[5], ra_1, prm)
                Gp = P0 + A_1 + h * (k1a + 2.0 * k2a + 2.0 * k3a + k4a) / 6.0
                Gt += h * (k1b + 2.0 * k2b + 2.0 * k3b + k4b) / 6.0
                Gs += h * (k1c + 2.0 * k2c + 2.0 * k3c + k4c) / 6.0
            bg_out[p, t] = Gp / vg
            if keep_gs:
                gs_out[p, t] = Gs / vg
        state[p, 0], state[p, 1], state[p, 2] = qsto1, qsto2, qgut
        state[p, 3], state[p, 4], state[p, 12] = Gp, Gt, Gs
        state[p, 10], state[p, 11], state[p, 5], state[p, 9] = z[0], z[1], z[2], z[3]
        state[p, 7], state[p, 8], state[p, 6] = z[4], z[5], z[6]
        state[p, 13], state[p, 14], state[p, 15] = q_start, food, last


class UvaPadovaSimulator(BatchedPatients):
    """A batch of UVA/Padova patients advanced minute by minute, with the interface of
    :class:`apsim.sim.Simulator`.

    ``params`` fixes the batch size n. The state starts (and :meth:`reset` returns it) at
    each patient's no-meal steady state at its own basal glucose Gb, under its own
    steady-state basal rate :attr:`b_star` [mU/min] (simglucose's u2ss × BW / 6).
    """

    _PER_PATIENT = ("_steps", "_ins")  # transitions (and substeps) that assign() copies with the rows

    family = "uva-padova"
    variant = None

    def __init__(self, params: UvaPadovaParameters):
        self.params = params
        initial, self.b_star = steady_state(params)
        self._initial = np.ascontiguousarray(np.vstack([initial, np.zeros((len(MEMORY_NAMES), params.n))]).T)
        self._state = self._initial.copy()
        self._param_matrix = params.as_matrix()
        self._steps = substeps(params)
        self._ins = insulin_transitions(params, self._steps)

    def assign(self, index: np.ndarray, source: UvaPadovaSimulator, rows: np.ndarray) -> None:
        """Make patients ``index`` copies of ``source``'s patients ``rows``: their parameters,
        b*, steady state, substeps and transitions. Their state is left as it is; :meth:`reset`
        them to start at the new steady state (as :meth:`apsim.sim.Simulator.assign`)."""
        if not isinstance(source, UvaPadovaSimulator):
            raise ValueError("assign() needs a source simulator of the same model family")
        self._copy_rows(index, source, rows)

    def glucose_mgdl(self) -> np.ndarray:
        """Current plasma glucose G = Gp/Vg of every patient [mg/dL], shape (n,)."""
        return self._state[:, 3] / self.params.Vg

    def subcutaneous_glucose_mgdl(self) -> np.ndarray:
        """Current subcutaneous glucose Gs/Vg of every patient [mg/dL] (simglucose's ``Gsub``,
        the signal its CGM reads), shape (n,)."""
        return self._state[:, 12] / self.params.Vg

    def advance(self, carbs_g_min: np.ndarray, insulin_mU_min: np.ndarray, out: np.ndarray | None = None,
                subcutaneous_out: np.ndarray | None = None) -> np.ndarray:
        """Advance by m minutes with inputs held constant over each minute.

        ``carbs_g_min`` [g/min] and ``insulin_mU_min`` [mU/min] have shape (n, m): column j
        is held over minute j. Returns the plasma glucose [mg/dL] at the end of each minute,
        shape (n, m) (written into ``out`` when given). ``subcutaneous_out``, (n, m) when
        given, receives the subcutaneous glucose Gs/Vg [mg/dL] at the end of each minute.
        """
        carbs = np.ascontiguousarray(carbs_g_min, dtype=np.float64)
        insulin = np.ascontiguousarray(insulin_mU_min, dtype=np.float64)
        if carbs.shape != insulin.shape or carbs.ndim != 2 or carbs.shape[0] != self.n:
            raise ValueError(f"inputs must both have shape ({self.n}, minutes)")
        if out is None:
            out = np.empty(carbs.shape)
        if subcutaneous_out is None:
            subcutaneous_out = np.empty((self.n, 0))
        elif subcutaneous_out.shape != carbs.shape:
            raise ValueError(f"subcutaneous_out must have shape {carbs.shape}")
        _advance(self._state, self._param_matrix, self._ins, self._steps, carbs, insulin, out, subcutaneous_out)
        return out
