"""The UVA/Padova (2008) model as simglucose 0.2.11 implements it: parameters, equations,
steady state, a batched integrator, and simglucose's 30 patients (docs/uva-padova.md).

Like :mod:`apsim.sim`'s Hovorka model, this is pure physics, batched over patients;
:class:`UvaPadovaSimulator` has the interface of :class:`apsim.sim.Simulator`.
"""

from apsim.sim.uva_padova.integrator import SIM_STATE_NAMES, UvaPadovaSimulator
from apsim.sim.uva_padova.model import STATE_NAMES, derivatives, has_steady_state, optimal_basal, steady_state
from apsim.sim.uva_padova.params import PARAMETER_NAMES, PARAMETER_UNITS, UvaPadovaParameters
from apsim.sim.uva_padova.patients import EQUATION_COLUMNS, UNUSED_COLUMNS, SimglucosePatients, simglucose_patients

__all__ = [
    "EQUATION_COLUMNS",
    "PARAMETER_NAMES",
    "PARAMETER_UNITS",
    "SIM_STATE_NAMES",
    "STATE_NAMES",
    "SimglucosePatients",
    "UNUSED_COLUMNS",
    "UvaPadovaParameters",
    "UvaPadovaSimulator",
    "derivatives",
    "has_steady_state",
    "optimal_basal",
    "simglucose_patients",
    "steady_state",
]
