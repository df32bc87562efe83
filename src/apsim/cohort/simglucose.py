"""simglucose's 30 virtual patients as a cohort of the uva-padova family
(``scenarios/simglucose30.yaml``, docs/uva-padova.md, "The cohort file").

The patients are those of simglucose 0.2.11 (Jinyu Xie, 2018, MIT licence), whose
``params/vpatient_params.csv`` and ``params/Quest.csv`` apsim ships unchanged
(:func:`apsim.sim.uva_padova.simglucose_patients`): 10 adolescents, 10 adults and 10 children
of the UVA/Padova simulator (Kovatchev et al. 2009), in simglucose's order and under its names
(``adolescent#001`` … ``child#010``). For each patient the cohort holds

- its parameters, exactly as published (the 31 of the model's equations and the basal glucose
  Gb; ``weight_kg`` is its ``BW``);
- b* [mU/min], its own steady-state basal rate at Gb (simglucose's u2ss × BW / 6, recomputed
  from the equations; u2ss itself is not read);
- its carb ratio [g/U] and correction factor [mg/dL per U], Quest.csv's ``CR`` and ``CF``,
  under the calibration rule ``given``: loading bounds them and recomputes only b*.

:func:`simglucose_cohort_text` is the committed file's text, byte for byte; ``apsim cohort
simglucose --out FILE`` writes it.
"""

from __future__ import annotations

from apsim.cohort.calibration import Given
from apsim.cohort.families import UVA_PADOVA, UVA_PADOVA_VARIANT
from apsim.cohort.files import Cohort, cohort_text
from apsim.sim.uva_padova import simglucose_patients

#: Where the patients come from, as the cohort file's ``source`` records it.
SIMGLUCOSE_SOURCE = (
    "simglucose 0.2.11 (Jinyu Xie 2018, MIT licence): params/vpatient_params.csv (the UVA/Padova "
    "patients' parameters) and params/Quest.csv (CR, CF), shipped unchanged in apsim/sim/uva_padova/data"
)

#: The file's opening comment: what it is and the command that writes it.
HEADER = (
    "# simglucose 0.2.11's 30 virtual patients (10 adolescents, 10 adults, 10 children of the",
    "# UVA/Padova simulator, Kovatchev et al. 2009) as an apsim cohort (docs/uva-padova.md), written",
    "# by `apsim cohort simglucose --out scenarios/simglucose30.yaml`. b* is each patient's own",
    "# steady-state basal rate at its basal glucose Gb (simglucose's u2ss x BW / 6); the carb ratio",
    "# and correction factor are Quest.csv's CR and CF (rule given).",
)


def simglucose_cohort() -> Cohort:
    """The 30 patients as a :class:`apsim.cohort.Cohort` of the uva-padova family (module
    docstring), rule ``given``."""
    patients = simglucose_patients()
    return Cohort(
        names=patients.names,
        weights_kg=patients.params.BW.copy(),
        params=patients.params,
        b_star_mU_min=patients.b_star_mU_min,
        carb_ratio_g_per_U=patients.carb_ratio_g_per_U,
        variant=UVA_PADOVA_VARIANT,
        family=UVA_PADOVA.name,
        rule=Given(),
        correction_factor_mgdl_per_U=patients.correction_factor_mgdl_per_U,
    )


def simglucose_cohort_text() -> str:
    """The text of ``scenarios/simglucose30.yaml`` (deterministic: it depends only on the shipped
    files and the steady-state equations)."""
    return cohort_text(simglucose_cohort(), source=SIMGLUCOSE_SOURCE, header=HEADER)
