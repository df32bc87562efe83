"""The Hovorka (2004) glucoregulatory model: parameters, equations, steady state, integrator.

Every equation, the steady state and the integrator take a model ``variant`` (SPEC §1):
``hovorka2004`` (the published equations, the default) or ``cambridge`` (:data:`VARIANTS`).

This layer is pure physics: no random numbers, no gymnasium. Every state is an array over a
batch of patients.
"""

from apsim.sim.integrator import Simulator
from apsim.sim.model import MGDL_PER_MMOLL, STATE_NAMES, VARIANTS, derivatives, optimal_basal, steady_state
from apsim.sim.params import PARAMETER_NAMES, PatientParameters

__all__ = [
    "MGDL_PER_MMOLL",
    "PARAMETER_NAMES",
    "STATE_NAMES",
    "PatientParameters",
    "Simulator",
    "VARIANTS",
    "derivatives",
    "optimal_basal",
    "steady_state",
]
