"""The cohort file: what it holds (:class:`Cohort`), its text, and loading it back with checks.

A cohort file is YAML (docs/cohort.md has an example)::

    format: 1
    variant: hovorka2004          # the model variant the patients were calibrated for
    seed: 0                       # sampling record: seed, candidates drawn, redraws, priors
    size: 30
    priors: "McGill artificial-pancreas simulator, ..."
    candidates: 31
    redraws: {total: 1, no_steady_state: 0, b_star_out_of_range: 0, carb_ratio_out_of_range: 1}
    units: {weight_kg: "kg", b_star_U_h: "U/h", ...}
    patients:
    - name: p00
      weight_kg: 92.1469
      b_star_U_h: 0.53289         # optimal basal rate b* [U/h]
      carb_ratio_g_per_U: 9.5684
      params: {A_G: 0.8, k12: 0.0501177, ...}   # every PARAMETER_NAMES entry in its unit, one a line

Every number has 6 significant digits and the file holds no package versions, so its bytes
depend only on the seed, the size, the variant and apsim's formulas.

Loading (:func:`load_cohort`) checks the structure (one line per problem), then recomputes
every patient's b* and carb ratio from its stored parameters
(:func:`apsim.cohort.calibration.calibrate`) and refuses a stored value whose relative
difference from the recomputed one exceeds :data:`MATCH_RTOL` (1e-5). Rounding does not trip
this check: the sampler rounds the parameters to 6 digits *before* it calibrates, so the
stored parameters are exactly those it calibrated, and recomputing reproduces its b* and
ratio up to the search's floating-point noise (about 1e-7); only their own rounding
(at most 5e-6 relative) remains. Calibrating unrounded parameters instead would add the
parameters' rounding, amplified through the model, and could exceed 1e-5.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from apsim.cohort.calibration import calibrate, has_steady_state
from apsim.documents import DocumentError, parse_yaml
from apsim.errors import InputError
from apsim.inputs import read_small_file
from apsim.sim.model import VARIANTS
from apsim.sim.params import PARAMETER_NAMES, PatientParameters

FORMAT = 1
#: Relative difference allowed between a stored b* or carb ratio and the recomputed one.
MATCH_RTOL = 1e-5
#: Significant digits of every stored number.
DIGITS = 6
#: Most patients a cohort file may hold (1000 patients are about 0.45 MB, under apsim's 1 MiB limit).
MAX_PATIENTS = 1000
#: Unit of every number of a patient (the simulator's, :data:`apsim.sim.PARAMETER_NAMES`).
UNITS: dict[str, str] = {
    "weight_kg": "kg",
    "b_star_U_h": "U/h",
    "carb_ratio_g_per_U": "g/U",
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
}
U_H_PER_MU_MIN = 60.0 / 1000.0

_REQUIRED = ("format", "variant", "size", "patients")
_RECORD = ("seed", "priors", "candidates", "redraws", "units")  # optional: how it was sampled
_PATIENT_KEYS = ("name", "weight_kg", "b_star_U_h", "carb_ratio_g_per_U", "params")
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,31}")


def round_significant(values: np.ndarray | float) -> np.ndarray:
    """``values`` rounded to :data:`DIGITS` significant digits (as the file prints them)."""
    return np.array([float(f"{v:.{DIGITS}g}") for v in np.atleast_1d(values).astype(float)])


@dataclass(frozen=True, eq=False)
class Cohort:
    """Named virtual patients with their calibration; arrays are float64 of shape (n,).

    ``params`` is a :class:`apsim.sim.PatientParameters` batch in the order of ``names``;
    ``b_star_mU_min`` [mU/min] and ``carb_ratio_g_per_U`` [g/U] come from each patient's
    own model under ``variant``. ``seed``, ``candidates`` and ``redraws`` record the sampling
    (None for a file that does not record them).
    """

    names: tuple[str, ...]
    weights_kg: np.ndarray
    params: PatientParameters
    b_star_mU_min: np.ndarray
    carb_ratio_g_per_U: np.ndarray
    variant: str
    seed: int | None = None
    candidates: int | None = None
    redraws: Mapping[str, int] | None = field(default=None)

    @property
    def n(self) -> int:
        """Number of patients."""
        return len(self.names)

    @property
    def b_star_U_h(self) -> np.ndarray:
        """b* in U/h."""
        return self.b_star_mU_min * U_H_PER_MU_MIN

    def total_daily_insulin_U_day(self, daily_carbs_g: float) -> np.ndarray:
        """24·b* [U/h] + daily_carbs_g / carb ratio: basal plus the meal boluses of a day [U/day]."""
        return 24.0 * self.b_star_U_h + daily_carbs_g / self.carb_ratio_g_per_U

    def select(self, names: Sequence[str]) -> Cohort:
        """The patients ``names``, in that order (an InputError lists unknown names)."""
        index = {name: i for i, name in enumerate(self.names)}
        unknown = [name for name in names if name not in index]
        if unknown:
            raise InputError(f"unknown patient(s) {', '.join(unknown)}; the cohort has {', '.join(self.names)}")
        rows = np.array([index[name] for name in names], dtype=int)
        return Cohort(
            tuple(names), self.weights_kg[rows], self.params.take(rows), self.b_star_mU_min[rows],
            self.carb_ratio_g_per_U[rows], self.variant, self.seed, self.candidates, self.redraws,
        )


# --- writing --------------------------------------------------------------------------------


def _number(value: float) -> str:
    """A float with DIGITS significant digits, spelt so that YAML 1.1 reads it as a float
    (PyYAML needs a dot in the mantissa: 1.0e-05, not 1e-05)."""
    text = repr(float(f"{float(value):.{DIGITS}g}"))
    mantissa, e, exponent = text.partition("e")
    return f"{mantissa}.0e{exponent}" if e and "." not in mantissa else text


def cohort_text(cohort: Cohort, priors: str | None = None) -> str:
    """The cohort file's text (YAML) for ``cohort``; ``priors`` names the priors' source."""
    lines = [
        "# A virtual patient cohort of apsim (docs/cohort.md), written by `apsim cohort sample`.",
        f"# Numbers have {DIGITS} significant digits. Loading recomputes every b* and carb ratio from",
        f"# the parameters under the variant and refuses a relative difference beyond {MATCH_RTOL:g}.",
        f"format: {FORMAT}",
        f"variant: {cohort.variant}",
    ]
    if cohort.seed is not None:
        lines.append(f"seed: {int(cohort.seed)}")
    lines.append(f"size: {cohort.n}")
    if priors is not None:
        lines.append(f"priors: {json.dumps(priors)}")
    if cohort.candidates is not None:
        lines.append(f"candidates: {int(cohort.candidates)}")
    if cohort.redraws is not None:
        lines.append("redraws: {" + ", ".join(f"{k}: {int(v)}" for k, v in cohort.redraws.items()) + "}")
    lines.append("units:")
    lines += [f"  {key}: {json.dumps(unit)}" for key, unit in UNITS.items()]
    lines.append("patients:")
    for i, name in enumerate(cohort.names):
        lines += [
            f"- name: {name}",
            f"  weight_kg: {_number(cohort.weights_kg[i])}",
            f"  b_star_U_h: {_number(cohort.b_star_U_h[i])}",
            f"  carb_ratio_g_per_U: {_number(cohort.carb_ratio_g_per_U[i])}",
            "  params:",
        ]
        lines += [f"    {p}: {_number(getattr(cohort.params, p)[i])}" for p in PARAMETER_NAMES]
    return "\n".join(lines) + "\n"


# --- reading --------------------------------------------------------------------------------


def _positive(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value) and value > 0


def _count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _header_problems(data: dict) -> list[str]:
    """Problems of the keys outside ``patients``."""
    problems = [f"missing key {key!r}" for key in _REQUIRED if key not in data]
    known = (*_REQUIRED, *_RECORD)
    problems += [f"unknown key {key!r}; a cohort file has {', '.join(known)}" for key in data if key not in known]
    if "format" in data and data["format"] != FORMAT:
        problems.append(f"format: {data['format']!r}; this apsim reads cohort format {FORMAT}")
    if "variant" in data and data["variant"] not in VARIANTS:
        problems.append(f"variant: {data['variant']!r} is not a model variant ({', '.join(VARIANTS)})")
    for key in ("size", "seed", "candidates"):
        if key in data and not _count(data[key]):
            problems.append(f"{key}: {data[key]!r} is not a non-negative integer")
    if "priors" in data and not isinstance(data["priors"], str):
        problems.append("priors: not a text")
    redraws = data.get("redraws", {})
    if not isinstance(redraws, dict) or not all(isinstance(k, str) and _count(v) for k, v in redraws.items()):
        problems.append("redraws: not a mapping of names to non-negative integers")
    units = data.get("units", UNITS)
    if not isinstance(units, dict):
        problems.append("units: not a mapping")
    else:
        problems += [
            f"units.{key}: {units[key]!r}; apsim cohorts store {key} in {unit}"
            for key, unit in UNITS.items() if key in units and units[key] != unit
        ]
        problems += [f"units: unknown key {key!r}" for key in units if key not in UNITS]
    return problems


def _patient_problems(i: int, patient: Any, seen: dict[str, int]) -> list[str]:
    """Problems of the i-th entry of ``patients`` (``seen``: names of earlier entries)."""
    if not isinstance(patient, dict):
        return [f"patients[{i}]: not a mapping of {', '.join(_PATIENT_KEYS)}"]
    name = patient.get("name")
    valid_name = isinstance(name, str) and _NAME.fullmatch(name) is not None
    who = f"patient {name}" if valid_name else f"patients[{i}]"
    problems = [f"{who}: missing key {key!r}" for key in _PATIENT_KEYS if key not in patient]
    problems += [f"{who}: unknown key {key!r}" for key in patient if key not in _PATIENT_KEYS]
    if "name" in patient and not valid_name:
        problems.append(f"{who}: name {name!r} is not a letter followed by up to 31 letters, digits or _")
    elif valid_name and name in seen:
        problems.append(f"{who}: duplicate name (also patients[{seen[name]}])")
    if valid_name:
        seen.setdefault(name, i)
    for key in ("weight_kg", "b_star_U_h", "carb_ratio_g_per_U"):
        if key in patient and not _positive(patient[key]):
            problems.append(f"{who}: {key}: {patient[key]!r} is not a positive number")
    params = patient.get("params", {})
    if not isinstance(params, dict):
        return [*problems, f"{who}: params: not a mapping of parameter names to numbers"]
    problems += [f"{who}: params: missing {p}" for p in PARAMETER_NAMES if p not in params]
    problems += [
        f"{who}: params: unknown parameter {p!r}; known: {', '.join(PARAMETER_NAMES)}"
        for p in params if p not in PARAMETER_NAMES
    ]
    problems += [
        f"{who}: params.{p}: {v!r} is not a positive number" for p, v in params.items()
        if p in PARAMETER_NAMES and not _positive(v)
    ]
    return problems


def _mismatch(who: str, key: str, stored: float, recomputed: float, unit: str) -> str | None:
    """Why ``stored`` does not match ``recomputed`` (relative difference above MATCH_RTOL), or None."""
    if math.isfinite(recomputed) and abs(stored - recomputed) <= MATCH_RTOL * abs(recomputed):
        return None
    shown = f"{recomputed:.6g} {unit}" if math.isfinite(recomputed) else "no finite value"
    return (
        f"{who}: {key}: {stored:g} {unit} does not match its parameters, which give {shown} under the "
        f"variant (relative tolerance {MATCH_RTOL:g})"
    )


def parse_cohort(data: Any, source: str = "cohort") -> Cohort:
    """The cohort of a parsed cohort file (``data``), checked as :func:`load_cohort` does.

    ``source`` prefixes every problem line (the file's path).
    """
    def refuse(problems: list[str]) -> InputError:
        return InputError(*(f"{source}: {line}" for line in problems))

    if not isinstance(data, dict):
        raise refuse(["not a cohort file (a YAML mapping with format, variant, size and patients)"])
    problems = _header_problems(data)
    patients = data.get("patients", [])
    if not isinstance(patients, list) or not patients:
        problems.append("patients: not a non-empty list of patients")
        patients = []
    elif len(patients) > MAX_PATIENTS:
        raise refuse([f"patients: {len(patients)} patients; a cohort holds at most {MAX_PATIENTS}"])
    elif _count(data.get("size")) and data["size"] != len(patients):
        problems.append(f"size: {data['size']} but the file lists {len(patients)} patients")
    seen: dict[str, int] = {}
    for i, patient in enumerate(patients):
        problems += _patient_problems(i, patient, seen)
    if problems:
        raise refuse(problems)

    variant = data["variant"]
    names = tuple(p["name"] for p in patients)
    columns = {name: np.array([float(p["params"][name]) for p in patients]) for name in PARAMETER_NAMES}
    params = PatientParameters(**columns)
    steady = has_steady_state(params, variant)
    problems = [
        f"patient {name}: its parameters have no steady state at 108 mg/dL under {variant} (EGP0 does not exceed "
        "the insulin-independent losses)" for name, ok in zip(names, steady) if not ok
    ]
    if problems:
        raise refuse(problems)
    with np.errstate(all="ignore"):
        b_star, ratio = calibrate(params, variant)
    for i, (name, patient) in enumerate(zip(names, patients)):
        who = f"patient {name}"
        problems.append(_mismatch(who, "b_star_U_h", float(patient["b_star_U_h"]), b_star[i] * U_H_PER_MU_MIN, "U/h"))
        problems.append(_mismatch(who, "carb_ratio_g_per_U", float(patient["carb_ratio_g_per_U"]), ratio[i], "g/U"))
    problems = [line for line in problems if line]
    if problems:
        raise refuse(problems)
    return Cohort(
        names=names,
        weights_kg=np.array([float(p["weight_kg"]) for p in patients]),
        params=params,
        b_star_mU_min=b_star,
        carb_ratio_g_per_U=ratio,
        variant=variant,
        seed=data.get("seed"),
        candidates=data.get("candidates"),
        redraws=data.get("redraws"),
    )


def load_cohort(path: str | Path) -> Cohort:
    """The checked cohort of the file ``path`` (module docstring); an InputError names every
    problem on its own line: unreadable YAML, missing or unknown keys, duplicate names,
    non-positive values, or a b* or carb ratio that its parameters do not reproduce.

    The cohort's b* and carb ratios are the recomputed values (they match the stored ones
    within :data:`MATCH_RTOL`).
    """
    path = Path(path)
    text = read_small_file(path)
    try:
        data = parse_yaml(text.decode("utf-8"))
    except DocumentError as err:  # an alias bomb, a too-deep document, a key given twice
        raise InputError(f"{path}: {err}") from None
    except (yaml.YAMLError, UnicodeDecodeError, RecursionError) as err:
        reason = " ".join(str(err).split()) or type(err).__name__
        raise InputError(f"{path}: not readable as YAML ({reason})") from None
    return parse_cohort(data, str(path))
