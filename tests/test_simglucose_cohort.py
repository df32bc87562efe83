"""simglucose's 30 patients as a cohort of the uva-padova family (issue 26, items 2 and 4):
the committed file and its generator, loading with every b* recomputed, refusals of a
tampered file, the adults' split, and the cohort through the closed loop, the agents'
normalisation and the oracle."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers import read_rows, run_apsim

from apsim.agents.algorithm import observation_normalisation
from apsim.agents.baselines import BasalPolicy
from apsim.agents.oracle import OracleConfig, OraclePolicy
from apsim.cohort import load_cohort
from apsim.cohort.bounds import PARAMETERS
from apsim.cohort.simglucose import simglucose_cohort_text
from apsim.envs.closed_loop import GLUCOSE_FLOOR_MGDL
from apsim.runs.evaluation import evaluate_policy
from apsim.scenario import Scenario, load_scenario
from apsim.sim.uva_padova import UvaPadovaParameters, simglucose_patients, steady_state
from apsim.sim.uva_padova.patients import simglucose_u2ss

ROOT = Path(__file__).resolve().parents[1]
COHORT = ROOT / "scenarios" / "simglucose30.yaml"
ADULTS = ROOT / "scenarios" / "simglucose-adults.yaml"
ADULT_NAMES = [f"adult#{i:03d}" for i in range(1, 11)]


@pytest.fixture(scope="module")
def adults() -> Scenario:
    return load_scenario(ADULTS)


def short_adults(adults: Scenario, duration_min: int = 480) -> Scenario:
    """The adults scenario over ``duration_min`` minutes with one 50 g meal at 02:00 (eaten at 5 g/min)."""
    data = adults.model_dump(mode="json")
    data["duration_min"] = duration_min
    data["meals"]["daily"] = [{"time": "02:00", "carbs_g": 50}]
    return Scenario.model_validate(data)


# --- the file and its generator ----------------------------------------------------------------


def test_the_generator_writes_the_committed_file_byte_for_byte(tmp_path):
    assert simglucose_cohort_text().encode("utf-8") == COHORT.read_bytes()
    out = tmp_path / "again.yaml"
    code, stdout, _ = run_apsim("cohort", "simglucose", "--out", out)
    assert code == 0 and out.read_bytes() == COHORT.read_bytes()
    assert stdout.startswith("30 patients (uva-padova simglucose, rule given)")
    code, _, err = run_apsim("cohort", "simglucose", "--out", out)  # no silent replacement
    assert code == 2 and "--overwrite" in err


def test_the_file_holds_simglucose_s_patients_exactly_with_b_star_their_u2ss():
    cohort = load_cohort(COHORT)
    shipped = simglucose_patients()
    assert cohort.family == "uva-padova" and cohort.rule.rule == "given" and cohort.names == shipped.names
    assert isinstance(cohort.params, UvaPadovaParameters)
    assert np.array_equal(cohort.params.as_matrix(), shipped.params.as_matrix())  # stored exactly, not rounded
    assert np.array_equal(cohort.weights_kg, shipped.params.BW)
    # b* recomputed on loading: each patient's own steady-state basal at Gb, simglucose's u2ss x BW / 6.
    assert np.array_equal(cohort.b_star_mU_min, steady_state(shipped.params)[1])
    np.testing.assert_allclose(cohort.b_star_mU_min, simglucose_u2ss() * shipped.params.BW / 6.0, rtol=1e-9)
    assert np.array_equal(cohort.carb_ratio_g_per_U, shipped.carb_ratio_g_per_U)  # Quest.csv's CR, given
    np.testing.assert_allclose(cohort.correction_factor_mgdl_per_U, shipped.correction_factor_mgdl_per_U, rtol=5e-6)


def test_every_shipped_patient_lies_inside_the_family_s_bounds():
    params = simglucose_patients().params
    bounds = PARAMETERS["uva-padova"]
    assert set(bounds) == set(params.__dataclass_fields__)
    for name, bound in bounds.items():
        for value in getattr(params, name):
            assert bound.problem(float(value)) is None, (name, value)


def _tampered(tmp_path: Path, patient: str, key: str, value: str) -> Path:
    """A copy of the cohort file with ``key`` of ``patient`` set to ``value`` (text edit)."""
    text = COHORT.read_text(encoding="utf-8")
    start = text.index(f"- name: {patient}\n")
    end = text.find("\n- name: ", start + 1)
    block = text[start:end]
    changed = re.sub(rf"(?m)^(\s+{re.escape(key)}: ).*$", lambda m: m.group(1) + value, block, count=1)
    assert changed != block
    path = tmp_path / "simglucose30.yaml"
    path.write_text(text[:start] + changed + text[end:], encoding="utf-8")
    return path


@pytest.mark.parametrize(("patient", "key", "value", "expected"), [
    ("adult#008", "b_star_U_h", "1.2", r"patient adult#008: b_star_U_h: 1.2 U/h does not match its parameters, "
                                       r"which give 1.14142 U/h"),
    ("adult#008", "kp1", "4.8", r"patient adult#008: b_star_U_h: 1.14142 U/h does not match its parameters"),
    ("adult#008", "kp1", "1.0", r"patient adult#008: params: no steady state at its basal glucose Gb under "
                                r"simglucose \(no positive basal insulin holds its basal glucose Gb\)"),
    ("child#003", "Vmx", "0.5", r"patient child#003: params.Vmx: 0.5 .* outside the plausible range"),
    ("adult#001", "BW", "100.0", r"patient adult#001: params.BW: 100 kg is not the patient's weight_kg, 102.32 kg"),
    ("adult#001", "correction_factor_mgdl_per_U", "0.1", r"patient adult#001: correction_factor_mgdl_per_U: 0.1 "
                                                         r"mg/dL/U is outside the plausible range"),
])
def test_a_tampered_file_is_refused_with_one_line_and_exit_2(tmp_path, patient, key, value, expected):
    path = _tampered(tmp_path, patient, key, value)
    code, out, err = run_apsim("cohort", "show", path)
    lines = err.strip().splitlines()
    assert code == 2 and out == "" and len(lines) == 1 and "Traceback" not in err, err
    assert re.search(expected, lines[0]), lines[0]
    # A scenario naming the tampered file is refused the same way.
    shutil.copy(ADULTS, tmp_path / "adults.yaml")
    code, _, err = run_apsim("scenario", "validate", tmp_path / "adults.yaml")
    assert code == 2 and len(err.strip().splitlines()) == 1 and re.search(expected, err), err


# --- the adults scenario -------------------------------------------------------------------------


def test_the_ranges_select_exactly_the_seven_and_the_three_adults(adults):
    assert adults.patients.train == ADULT_NAMES[:7] and adults.patients.test == ADULT_NAMES[7:]
    assert adults.patients.names("all") == ADULT_NAMES
    assert adults.model.family == adults.patients.family == "uva-padova"
    assert len(adults.patients.members) == 30 and adults.meals.rate_g_min == 5
    assert adults.control.observe.extras == ["iob"] and adults.reward.kind == "gaussian-safe"
    assert Scenario.model_validate(adults.model_dump(mode="json")) == adults  # a run record reads back


def test_the_observation_is_scaled_by_the_training_adults_median_b_star(adults):
    _, scale = observation_normalisation(adults)
    rates = scale[adults.control.bg_history_min:][:adults.control.action_history]
    expected = np.median(simglucose_patients(ADULT_NAMES[:7]).b_star_mU_min)
    np.testing.assert_allclose(rates, expected, rtol=1e-6)


def test_basal_on_the_held_out_adults_is_deterministic_and_runs_each_patient(adults):
    scenario = short_adults(adults)
    one = evaluate_policy(BasalPolicy(), scenario, episodes=2, seed=1000, patients="test")
    two = evaluate_policy(BasalPolicy(), scenario, episodes=2, seed=1000, patients="test")
    assert one.patients == two.patients == [name for name in ADULT_NAMES[7:] for _ in range(2)]
    for name in one.trajectory:
        assert np.array_equal(one.trajectory[name], two.trajectory[name]), name
    held_out = simglucose_patients(ADULT_NAMES[7:])
    # Each episode starts at its own patient's basal glucose and is given that patient's b*, and
    # its meal bolus is 50 g (x the counting error) over that patient's own carb ratio.
    np.testing.assert_allclose(one.trajectory["bg_mgdl"][::2, 0], held_out.params.Gb, rtol=1e-9)
    np.testing.assert_allclose(one.b_star[::2], held_out.b_star_mU_min, rtol=1e-12)
    np.testing.assert_allclose(one.trajectory["basal_mU_min"][::2, :].max(axis=1), held_out.b_star_mU_min)
    bolus_U = one.trajectory["bolus_mU"][::2].sum(axis=1) / 1000.0
    assert np.all(np.abs(bolus_U * held_out.carb_ratio_g_per_U / 50.0 - 1.0) <= 0.3 + 1e-9)
    assert np.array_equal(one.trajectory["carbs_g"][0, 120:131], [5.0] * 10 + [0.0])  # 50 g at 5 g/min
    assert np.all(np.isfinite(one.trajectory["bg_mgdl"])) and one.trajectory["bg_mgdl"].min() > 40


def test_the_oracle_copies_a_uva_padova_cohort_s_plant(adults):
    scenario = short_adults(adults, 240)
    result = evaluate_policy(OraclePolicy(OracleConfig(horizon_min=90, depth=2)), scenario, episodes=1, seed=1000,
                             patients="test")
    b_star = simglucose_patients(ADULT_NAMES[7:]).b_star_mU_min
    rates = result.trajectory["basal_mU_min"][:, ::30]
    multiples = rates / b_star[:, None]
    assert np.all(np.isclose(multiples[..., None], [0.0, 1.0, 3.0]).any(axis=-1)), multiples
    assert len(set(np.round(multiples.ravel(), 9))) > 1  # it acts, not only b*


def test_evaluate_and_show_on_the_adults_scenario_from_the_cli(tmp_path, adults):
    shutil.copy(COHORT, tmp_path / "simglucose30.yaml")
    data = yaml.safe_load(ADULTS.read_text(encoding="utf-8"))
    data.update({"duration_min": 240, "meals": {"daily": [{"time": "01:00", "carbs_g": 40}], "rate_g_min": 5}})
    path = tmp_path / "adults.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    code, out, _ = run_apsim("scenario", "show", ADULTS)
    assert code == 0 and "adult#001-adult#007" not in out and "family: uva-padova" in out
    assert "hovorka2004" not in out  # the Hovorka family's variant is not shown for another family
    code, out, _ = run_apsim("scenario", "show", "default")
    assert code == 0 and "model: {variant: hovorka2004}" in out  # but it is for a Hovorka model
    code, _, err = run_apsim("evaluate", "--algo", "basal", "--scenario", path, "--patients", "all",
                             "--episodes", "1", "--out", tmp_path / "all")
    assert code == 0, err
    assert [row["patient"] for row in read_rows(tmp_path / "all" / "patients.csv")] == ADULT_NAMES


class _Overdose(BasalPolicy):
    """Five times each patient's b*, all day: drives a uva-padova patient's glucose mass to zero."""

    def act(self, observations: np.ndarray) -> np.ndarray:
        return 5.0 * super().act(observations)


def test_glucose_held_at_zero_by_the_model_is_recorded_at_the_floor_and_scored(adults):
    scenario = short_adults(adults, 720)
    result = evaluate_policy(_Overdose(), scenario, episodes=1, seed=1000, patients=["adult#009"])
    bg = result.trajectory["bg_mgdl"]
    assert bg.min() == GLUCOSE_FLOOR_MGDL and (bg == GLUCOSE_FLOOR_MGDL).sum() > 60  # hours at the floor
    metrics = result.episode_metrics()
    assert metrics["tbr54"][0] > 10 and np.isfinite(metrics["lbgi"][0])
