"""The priors from which virtual adults are sampled, and their conversion to apsim's parameters.

Source of every number in :data:`PRIORS` and :data:`WEIGHT_RANGE_KG`: the random patient of
McGill's artificial-pancreas simulator (McGillDiabetesLab/artificial-pancreas-simulator,
``library/virtual-patients/@HovorkaPatient/patientRandom.m``), which cites Wilinska et al.
(2010), "Simulation environment to evaluate closed-loop insulin delivery systems in type 1
diabetes", J Diabetes Sci Technol 4(1):132-144, and Boiroux et al. (2017), "Adaptive control
in an artificial pancreas for people with type 1 diabetes", Control Eng Pract 58:332-342.
Each parameter is log-normal, LogN(ln median, σ): median·exp(σ·z) with z standard normal.
Their medians describe people with T1D, so the insulin sensitivities sit below SPEC §1's
mean patient.

The priors use the literature's names and per-kg units; :func:`to_simulator` is the one place
that turns them into :data:`apsim.sim.PARAMETER_NAMES` and its units.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from apsim.sim.params import PARAMETER_NAMES, PatientParameters

#: What the cohort file records as the priors' source.
PRIORS_SOURCE = (
    "McGill artificial-pancreas simulator, patientRandom.m (Wilinska et al. 2010, J Diabetes Sci Technol "
    "4(1):132-144; Boiroux et al. 2017, Control Eng Pract 58:332-342)"
)

#: Body weight U(45, 95) kg (patientRandom.m: ``w = 45 + (95 - 45) * rand(1)``).
WEIGHT_RANGE_KG = (45.0, 95.0)


@dataclass(frozen=True)
class Prior:
    """LogN(ln median, sigma) of one parameter, in the literature's name and unit."""

    name: str
    median: float
    sigma: float
    unit: str


#: The priors of patientRandom.m, in the order they are drawn (see :mod:`apsim.cohort.sampling`).
PRIORS: tuple[Prior, ...] = (
    Prior("EGP0", 17.0, 0.2, "µmol/kg/min"),  # endogenous glucose production at zero insulin
    Prior("F01", 11.0, 0.1, "µmol/kg/min"),  # non-insulin-dependent glucose flux
    Prior("k12", 0.05, 0.4, "1/min"),  # transfer rate Q2 -> Q1
    Prior("ka1", 0.0035, 0.4, "1/min"),  # deactivation rate of x1
    Prior("ka2", 0.055, 0.4, "1/min"),  # deactivation rate of x2
    Prior("ka3", 0.025, 0.4, "1/min"),  # deactivation rate of x3
    Prior("V_I", 0.12, 0.05, "L/kg"),  # insulin distribution volume (patientRandom.m: 120 mL/kg)
    Prior("S_IT", 18.0e-4, 0.4, "L/min/mU"),  # sensitivity of glucose transport, x1
    Prior("S_ID", 5.0e-4, 0.4, "L/min/mU"),  # sensitivity of glucose disposal, x2
    Prior("S_IE", 190e-4, 0.4, "L/mU"),  # sensitivity of endogenous production, x3
    Prior("1/tmax_I", 0.018, 0.2, "1/min"),  # subcutaneous insulin absorption rate (``ka``)
    Prior("ke", 0.14, 0.2, "1/min"),  # plasma insulin elimination
    Prior("1/tmax_G", 0.025, 0.2, "1/min"),  # carbohydrate absorption rate (``1/TauM``)
    Prior("V_G", 0.16, 0.05, "L/kg"),  # glucose distribution volume (patientRandom.m: 160 mL/kg)
)

#: Simulator parameters that no prior covers: SPEC §1's mean-patient value (only A_G, 0.8,
#: the value patientRandom.m also uses).
UNSAMPLED: tuple[str, ...] = ("A_G",)


def to_simulator(drawn: Mapping[str, np.ndarray], weight_kg: np.ndarray) -> dict[str, np.ndarray]:
    """Simulator parameters (names and units of :data:`apsim.sim.PARAMETER_NAMES`) from drawn
    prior values (names and units of :data:`PRIORS`) and body weights [kg].

    ========== ================ ======================= ===============================
    simulator  unit             from                    conversion
    ========== ================ ======================= ===============================
    A_G        -                (no prior)              0.8, SPEC §1's mean patient
    k12        1/min            k12 [1/min]             as drawn
    k_a1..3    1/min            ka1..3 [1/min]          as drawn
    k_e        1/min            ke [1/min]              as drawn
    tau_D      min              1/tmax_G [1/min]        tau_D = 1 / (1/tmax_G)
    tau_S      min              1/tmax_I [1/min]        tau_S = 1 / (1/tmax_I)
    S_IT, S_ID (1/min)/(mU/L)   S_IT, S_ID [L/min/mU]   as drawn (the same unit)
    S_IE       L/mU             S_IE [L/mU]             as drawn
    EGP0, F01  mmol/min         [µmol/kg/min]           × weight_kg / 1000
    V_G, V_I   L                [L/kg]                  × weight_kg
    ========== ================ ======================= ===============================

    apsim keeps the sensitivities and uses k_b,i = S_I,i·k_a,i in the equations (SPEC §1), so
    the drawn S_I,i with the drawn k_a,i set k_b,i. The reciprocal of a log-normal is
    log-normal with the same σ, so τ_D and τ_S have medians 40 and 55.6 min.
    """
    bw = np.asarray(weight_kg, dtype=np.float64)
    values = {
        "A_G": PatientParameters.from_weights(bw).A_G,
        "k12": drawn["k12"],
        "k_a1": drawn["ka1"],
        "k_a2": drawn["ka2"],
        "k_a3": drawn["ka3"],
        "k_e": drawn["ke"],
        "tau_D": 1.0 / drawn["1/tmax_G"],
        "tau_S": 1.0 / drawn["1/tmax_I"],
        "S_IT": drawn["S_IT"],
        "S_ID": drawn["S_ID"],
        "S_IE": drawn["S_IE"],
        "EGP0": drawn["EGP0"] * bw / 1000.0,
        "F01": drawn["F01"] * bw / 1000.0,
        "V_G": drawn["V_G"] * bw,
        "V_I": drawn["V_I"] * bw,
    }
    return {name: np.asarray(values[name], dtype=np.float64) for name in PARAMETER_NAMES}
