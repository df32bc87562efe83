"""Model families a cohort's patients may follow, and what a cohort needs from each.

A cohort file records its ``family`` and the family's ``variant`` (docs/cohort.md, format 2).
Everything the cohort layer does with a patient's model goes through its :class:`Family`: the
names and units of its parameters, a parameter batch from columns, the batched simulator that
calibration runs, and whether a patient has a steady state. The parameters' plausible ranges
are :data:`apsim.cohort.bounds.PARAMETERS` under the family's name.

Two families:

- ``hovorka`` (Hovorka 2004, :mod:`apsim.sim`, with its variants ``hovorka2004`` and
  ``cambridge``): b* holds 108 mg/dL; the weight only scales the per-kg bounds, since the
  parameters are whole-body quantities (EGP0 in mmol/min);
- ``uva-padova`` (the UVA/Padova 2008 model as simglucose 0.2.11 implements it,
  :mod:`apsim.sim.uva_padova`, one variant, ``simglucose``): b* is each patient's own
  steady-state basal at its basal glucose Gb (simglucose's u2ss × BW / 6), and the model's
  body weight ``BW`` is a parameter, which must equal the patient's ``weight_kg``. Its
  parameters are published values (simglucose's ``vpatient_params.csv``), stored exactly.

A new family adds a :class:`Family` to :data:`FAMILIES` and its bounds to
:data:`apsim.cohort.bounds.PARAMETERS`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from apsim.sim import Simulator, UvaPadovaParameters, UvaPadovaSimulator
from apsim.sim import uva_padova
from apsim.sim.model import DEFAULT_VARIANT, MGDL_PER_MMOLL, REFERENCE_MGDL, VARIANTS, f01c, renal_clearance
from apsim.sim.params import PARAMETER_NAMES, PatientParameters


@dataclass(frozen=True)
class Family:
    """What the cohort layer needs of one model family.

    - ``parameters(columns)``: a parameter batch from one float64 array per name of
      ``parameter_names`` (shape (n,) each), with one such array attribute per name and
      ``take(rows)`` (the batch of some patients), as :class:`apsim.sim.PatientParameters`;
    - ``simulator(params, variant)``: a batched simulator with ``b_star`` [mU/min, shape (n,)],
      ``reset()`` (back to the no-meal steady state under b*) and ``advance(carbs_g_min,
      insulin_mU_min)`` (inputs of shape (n, minutes), returning plasma glucose [mg/dL] at the
      end of each minute);
    - ``has_steady_state(params, variant)``: a boolean array, whether b* exists for each patient;
      ``no_steady_state`` says why not, for the user, and ``steady_state_at`` where b* holds
      glucose (``"at 108 mg/dL"``);
    - ``weight_parameter``: the parameter that is the patient's body weight [kg] (None when the
      weight is not a parameter of the model); it must equal the member's ``weight_kg``;
    - ``digits``: the significant digits a cohort file stores the parameters with (None:
      exactly, the shortest decimal that reads back as the same float64).
    """

    name: str
    variants: tuple[str, ...]
    default_variant: str
    parameter_names: tuple[str, ...]
    units: Mapping[str, str]
    parameters: Callable[[Mapping[str, np.ndarray]], Any]
    simulator: Callable[[Any, str], Any]
    has_steady_state: Callable[[Any, str], np.ndarray]
    no_steady_state: str
    steady_state_at: str = f"at {REFERENCE_MGDL:g} mg/dL"
    weight_parameter: str | None = None
    digits: int | None = 6


def hovorka_has_steady_state(params: PatientParameters, variant: str = DEFAULT_VARIANT) -> np.ndarray:
    """Which patients have a no-meal steady state at 108 mg/dL (boolean array, shape (n,)).

    One exists when endogenous production EGP0 exceeds the insulin-independent losses
    F01c + F_R at the reference glucose (:mod:`apsim.sim.model`): insulin can then hold
    glucose there by suppressing EGP.
    """
    target = np.full(params.n, REFERENCE_MGDL / MGDL_PER_MMOLL)
    losses = f01c(params.F01, target, variant) + renal_clearance(params.V_G, target, variant)
    return np.asarray(params.EGP0 > losses)


HOVORKA = Family(
    name="hovorka",
    variants=tuple(VARIANTS),
    default_variant=DEFAULT_VARIANT,
    parameter_names=PARAMETER_NAMES,
    units={
        "A_G": "-",
        "k12": "1/min",
        "k_a1": "1/min",
        "k_a2": "1/min",
        "k_a3": "1/min",
        "k_e": "1/min",
        "tau_D": "min",
        "tau_S": "min",
        "S_IT": "(1/min)/(mU/L)",
        "S_ID": "(1/min)/(mU/L)",
        "S_IE": "L/mU",
        "EGP0": "mmol/min",
        "F01": "mmol/min",
        "V_G": "L",
        "V_I": "L",
    },
    parameters=lambda columns: PatientParameters(**{name: np.asarray(columns[name], dtype=np.float64)
                                                    for name in PARAMETER_NAMES}),
    simulator=lambda params, variant: Simulator(params, variant=variant),
    has_steady_state=hovorka_has_steady_state,
    no_steady_state="EGP0 does not exceed the insulin-independent losses",
)

#: The one variant of the uva-padova family: the model as simglucose 0.2.11 implements it.
UVA_PADOVA_VARIANT = "simglucose"


def _uva_padova_simulator(params: UvaPadovaParameters, variant: str) -> UvaPadovaSimulator:
    if variant != UVA_PADOVA_VARIANT:
        raise ValueError(f"the uva-padova family has one variant, {UVA_PADOVA_VARIANT}, not {variant!r}")
    return UvaPadovaSimulator(params)


UVA_PADOVA = Family(
    name="uva-padova",
    variants=(UVA_PADOVA_VARIANT,),
    default_variant=UVA_PADOVA_VARIANT,
    parameter_names=uva_padova.PARAMETER_NAMES,
    units=dict(uva_padova.PARAMETER_UNITS),
    parameters=lambda columns: UvaPadovaParameters.from_mapping(
        {name: np.asarray(columns[name], dtype=np.float64) for name in uva_padova.PARAMETER_NAMES}),
    simulator=_uva_padova_simulator,
    has_steady_state=lambda params, variant: uva_padova.has_steady_state(params),
    no_steady_state="no positive basal insulin holds its basal glucose Gb",
    steady_state_at="at its basal glucose Gb",
    weight_parameter="BW",
    digits=None,
)

#: Every family, by the name cohort files and scenarios give it.
FAMILIES: dict[str, Family] = {HOVORKA.name: HOVORKA, UVA_PADOVA.name: UVA_PADOVA}
DEFAULT_FAMILY = HOVORKA.name


def family(name: str) -> Family:
    """The family ``name``; ValueError naming the known ones otherwise."""
    try:
        return FAMILIES[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown model family {name!r}; known: {', '.join(FAMILIES)}") from None
