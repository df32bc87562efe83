"""Hostile cohort members, cohort files, name ranges and arms (issue 22, items 3, 4, 5 and 10).

Members arrive three ways, inline in a scenario's ``patients.members``, from a cohort file,
or from a run record's ``config.json``, and each goes through the same check
(:func:`apsim.cohort.member_problems`): bad ones exit 2 with one line naming the member and
the field, no traceback, and the user's files untouched. Each test runs under an alarm, so a
hang fails instead of blocking the suite.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from apsim.agents.baselines import BasalPolicy
from apsim.cohort import PRIORS_SOURCE, calibrate, cohort_text, load_cohort, sample_cohort
from apsim.errors import InputError
from apsim.experiments.models import Experiment, arm_scenarios, load_experiment
from apsim.runs.evaluation import evaluate_policy
from apsim.runs.rundir import RunDir
from apsim.scenario import Scenario, default_scenario, load_scenario, validate_model
from apsim.sim import optimal_basal
from helpers import deadline, read_rows, run_apsim

DEADLINE_S = 60  # a hang guard, not a speed goal
ROOT = Path(__file__).resolve().parents[1]
ROUND2_RUN = ROOT / "docs" / "results" / "round2-cohort-lsq" / "train" / "dqn-seed0"


@pytest.fixture(autouse=True)
def hang_guard():
    """Fail any test of this module that takes longer than DEADLINE_S (a hang, a blow-up)."""
    with deadline(DEADLINE_S):
        yield


@pytest.fixture(scope="module")
def cohort_file(tmp_path_factory) -> Path:
    """A 4-patient cohort (seed 7) next to nothing else."""
    folder = tmp_path_factory.mktemp("cohort")
    path = folder / "c4.yaml"
    path.write_text(cohort_text(sample_cohort(4, 7), PRIORS_SOURCE), encoding="utf-8")
    return path


def split_data(cohort: str, train: object = "p00-p02", test: object = ("p03",), **changes) -> dict:
    """A 12-hour scenario with one 50 g meal on the cohort file ``cohort``."""
    data = default_scenario().model_dump(mode="json")
    data.pop("patient")
    data.update({"name": "split", "duration_min": 720, "meals": {**data["meals"], "daily": [
        {"time": "02:00", "carbs_g": 50}]}, "patients": {"cohort": cohort, "train": train, "test": list(test)}})
    data.update(changes)
    return data


def write_yaml(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def refused(folder: Path, *args) -> list[str]:
    """``apsim ARGS``: exit 2, nothing on stdout, no traceback, nothing under ``folder`` changed."""
    before = snapshot(folder)
    code, out, err = run_apsim(*args)
    assert code == 2 and out == "" and "Traceback" not in err, (code, out, err)
    assert snapshot(folder) == before
    return err.strip().splitlines()


@pytest.fixture(scope="module")
def inline(cohort_file) -> dict:
    """The scenario on ``cohort_file`` as ``apsim scenario show --json`` prints it: members inline."""
    folder = cohort_file.parent
    code, out, err = run_apsim("scenario", "show", write_yaml(folder / "split.yaml", split_data("c4.yaml")), "--json")
    assert code == 0, err
    data = json.loads(out)
    assert len(data["patients"]["members"]) == 4 and data["patients"]["calibration"]["rule"] == "safe-bolus"
    return data


# --- item 3: members inline or in a run record go through the cohort's checks -------------------


def _member(data: dict, i: int) -> dict:
    return data["patients"]["members"][i]


@pytest.mark.parametrize("edit, where, says", [
    (lambda d: _member(d, 1).update(b_star_mU_min=1e-5), "members.1.b_star_mU_min", "outside the plausible range"),
    (lambda d: _member(d, 2).update(carb_ratio_g_per_U=1e-4), "members.2.carb_ratio_g_per_U",
     "outside the plausible range"),
    (lambda d: _member(d, 2).update(carb_ratio_g_per_U=_member(d, 2)["carb_ratio_g_per_U"] * 1.01),
     "members.2.carb_ratio_g_per_U", "does not match its parameters"),
    (lambda d: _member(d, 0).update(b_star_mU_min=_member(d, 0)["b_star_mU_min"] * 0.9),
     "members.0.b_star_mU_min", "does not match its parameters"),
    (lambda d: _member(d, 3)["params"].update(EGP0=0.6, F01=0.7), "members.3.params", "no steady state"),
    (lambda d: _member(d, 3).update(name="p00"), "members.3.name", "duplicate name 'p00'"),
    (lambda d: _member(d, 1).update(name="p01,x"), "members.1.name", "is not a patient name"),
    (lambda d: _member(d, 1).update(name="p01\nx"), "members.1.name", "is not a patient name"),
    (lambda d: _member(d, 1).update(name="../p01"), "members.1.name", "is not a patient name"),
    (lambda d: _member(d, 0)["params"].update(S_IT=_member(d, 0)["params"]["S_IT"] * 1000), "members.0.params.S_IT",
     "outside the plausible range"),
    (lambda d: _member(d, 0).update(weight_kg=1e9), "members.0.weight_kg", "outside the plausible range"),
    (lambda d: _member(d, 0)["params"].pop("V_G"), "members.0.params", "missing V_G"),
    (lambda d: d["patients"].update(calibration={"rule": "least-squares", "meal_g": 50.0, "horizon_min": 360}),
     "members.0.carb_ratio_g_per_U", "rule least-squares"),
    (lambda d: d["patients"].pop("calibration"), "members.0.carb_ratio_g_per_U", "rule least-squares"),
    (lambda d: d["patients"].update(variant=None), "patients.variant", "members need the variant"),
    (lambda d: d["patients"].update(family="uva"), "patients.family", "not a model family"),
])
def test_inline_members_are_checked_like_a_cohort_file(tmp_path, inline, edit, where, says):
    data = json.loads(json.dumps(inline))
    edit(data)
    path = write_yaml(tmp_path / "inline.yaml", data)
    lines = refused(tmp_path, "scenario", "validate", path)
    assert any(where in line and says in line for line in lines), lines
    assert all(line.startswith("• ") for line in lines), lines


def test_inline_members_that_pass_are_the_files(tmp_path, inline):
    """Unchanged, the printed members validate: the check refuses tampering, not members."""
    code, out, err = run_apsim("scenario", "validate", write_yaml(tmp_path / "inline.yaml", inline))
    assert code == 0, err
    assert "cohort c4.yaml (4 patients: 3 train, 1 test)" in out


@pytest.fixture
def round2_run(tmp_path) -> Path:
    """A copy of a round-2 training run (experiment 4: least-squares members, no family or rule)."""
    run = tmp_path / "run"
    shutil.copytree(ROUND2_RUN, run)
    return run


def test_a_tampered_run_record_is_refused(tmp_path, round2_run):
    """A carb ratio of 0.5 g/U and a b* of 50 mU/min written into a run's config.json."""
    record = json.loads((round2_run / "config.json").read_text())
    members = record["scenario"]["patients"]["members"]
    members[20].update(carb_ratio_g_per_U=0.5)
    members[21].update(b_star_mU_min=50.0)
    (round2_run / "config.json").write_text(json.dumps(record))
    lines = refused(tmp_path, "evaluate", "--run", round2_run, "--episodes", "1", "--out", tmp_path / "e")
    assert any("members.20.carb_ratio_g_per_U" in line and "patient p20" in line for line in lines), lines
    assert any("members.21.b_star_mU_min" in line and "does not match" in line for line in lines), lines


def test_a_round_2_run_record_still_loads_and_boluses_under_its_own_rule(round2_run):
    """Its members are checked under least squares and keep their round-2 ratios: p05, the
    same patient in round 2's cohort30 and today's, boluses 50/CR_lsq there and 50/CR_safe here."""
    record = RunDir(round2_run).read_training_record()
    old = validate_model(Scenario, record.scenario, "config.json")
    assert old.patients.calibration["rule"] == "least-squares" and "calibration" not in json.loads(
        (round2_run / "config.json").read_text())["scenario"]["patients"]
    new = load_scenario(ROOT / "scenarios" / "cohort30-split.yaml")
    a, b = old.patients.member("p05"), new.patients.member("p05")
    assert a.params == b.params and a.b_star_mU_min == pytest.approx(b.b_star_mU_min, rel=1e-12)
    assert b.carb_ratio_g_per_U > 1.2 * a.carb_ratio_g_per_U  # the safe ratio is larger
    boluses = []
    same_day = new.model_copy(update={"meals": old.meals})  # the shipped split now runs the new default's day
    for scenario in (old, same_day):
        result = evaluate_policy(BasalPolicy(), scenario, episodes=1, seed=1000, patients="train")
        boluses.append(result.trajectory["bolus_mU"][result.patients.index("p05")].sum())
    assert boluses[0] / boluses[1] == pytest.approx(b.carb_ratio_g_per_U / a.carb_ratio_g_per_U, rel=1e-9)


# --- item 4: extreme but self-consistent cohort files ---------------------------------------------


def _consistent(data: dict, i: int) -> None:
    """Patient i's stored b* (and ratio, where it can be computed) made to match its edited
    parameters, so only the bounds table can refuse it."""
    from apsim.sim import PatientParameters

    p = data["patients"][i]
    params = PatientParameters(**{k: np.array([v]) for k, v in p["params"].items()})
    with np.errstate(all="ignore"):
        p["b_star_U_h"] = float(optimal_basal(params)[0]) * 0.06
        ratio = calibrate(params)[1][0]
    if np.isfinite(ratio) and ratio > 0:
        p["carb_ratio_g_per_U"] = float(ratio)


@pytest.mark.parametrize("edit, field", [
    (lambda p: p["params"].update(S_IT=p["params"]["S_IT"] * 1000), "params.S_IT"),  # b* 0.0005 U/h
    (lambda p: p["params"].update(V_G=1e-3), "params.V_G"),
    (lambda p: p.update(weight_kg=1e9), "weight_kg"),
])
def test_extreme_but_self_consistent_cohort_files_are_refused(tmp_path, cohort_file, edit, field):
    data = yaml.safe_load(cohort_file.read_text())
    edit(data["patients"][1])
    _consistent(data, 1)
    path = write_yaml(tmp_path / "extreme.yaml", data)
    lines = refused(tmp_path, "cohort", "show", path)
    assert any(line.startswith(f"error: {path}: patient p01: {field}: ") for line in lines), lines
    assert all(line.startswith(f"error: {path}: patient p01: ") and "outside the plausible range" in line
               for line in lines), lines
    split = write_yaml(tmp_path / "split.yaml", split_data("extreme.yaml"))
    assert lines == refused(tmp_path, "scenario", "validate", split)  # the loader reads the file the same way


# --- names such as adult#001, and ranges of them -------------------------------------------------


def test_names_like_adult_001_and_ranges_of_them_work_end_to_end(tmp_path, cohort_file):
    text = cohort_file.read_text()
    for i in range(4):
        text = text.replace(f"- name: p0{i}\n", f"- name: adult#00{i + 1}\n")
    (tmp_path / "adults.yaml").write_text(text)
    assert load_cohort(tmp_path / "adults.yaml").names == ("adult#001", "adult#002", "adult#003", "adult#004")
    path = write_yaml(tmp_path / "split.yaml", split_data("adults.yaml", "adult#001-adult#003", ["adult#004"]))
    scenario = load_scenario(path)
    assert scenario.patients.train == ["adult#001", "adult#002", "adult#003"]
    code, _, err = run_apsim("evaluate", "--algo", "basal", "--scenario", path, "--episodes", "1",
                             "--patients", "all", "--out", tmp_path / "e")
    assert code == 0, err
    assert [r["patient"] for r in read_rows(tmp_path / "e" / "patients.csv")] == [f"adult#00{i}" for i in range(1, 5)]
    assert {r["patient"] for r in read_rows(tmp_path / "e" / "bg.csv")} == {f"adult#00{i}" for i in range(1, 5)}


# --- item 5: ranges are counted before they are expanded, names counted in linear time ------------


@pytest.mark.parametrize("train, says", [
    ("p00000-p99999", "names 100000 patients; a cohort holds at most 1000"),
    ("p00000000000-p99999999999", "names 100000000000 patients; a cohort holds at most 1000"),
    ("p" * 1_000_000, "a text of 1000000 characters is neither a list of patient names nor a range"),
    ([f"p{i:05d}" for i in range(1001)], "at most 1000 items"),
], ids=["100000", "1e11", "long-text", "long-list"])
def test_a_huge_split_is_refused_at_once(tmp_path, cohort_file, train, says):
    shutil.copy(cohort_file, tmp_path / "c4.yaml")
    path = write_yaml(tmp_path / "split.yaml", split_data("c4.yaml", train=train))
    start = time.perf_counter()
    lines = refused(tmp_path, "scenario", "validate", path)
    assert time.perf_counter() - start < 10
    assert any("patients.train" in line and says in line for line in lines), lines


def test_a_thousand_repeated_or_unknown_names_are_counted_once(tmp_path, cohort_file):
    shutil.copy(cohort_file, tmp_path / "c4.yaml")
    train = ["p00"] * 500 + [f"q{i:03d}" for i in range(500)]
    path = write_yaml(tmp_path / "split.yaml", split_data("c4.yaml", train=train))
    start = time.perf_counter()
    lines = refused(tmp_path, "scenario", "validate", path)
    assert time.perf_counter() - start < 10
    assert "• patients.train: names p00 more than once" in lines
    assert "• patients.train: unknown patient(s) q000, q001, q002, q003, q004, q005, q006, q007, q008, q009 and " \
           "490 more (not in c4.yaml)" in lines


# --- item 10: an arm's cohort is loaded, or refused -----------------------------------------------


@pytest.fixture
def arms_folder(tmp_path, cohort_file) -> Path:
    shutil.copy(cohort_file, tmp_path / "c4.yaml")
    (tmp_path / "ext.yaml").write_text(cohort_text(sample_cohort(4, 8), PRIORS_SOURCE), encoding="utf-8")
    write_yaml(tmp_path / "split.yaml", split_data("c4.yaml"))
    return tmp_path


def _experiment(folder: Path, arms: dict) -> Path:
    return write_yaml(folder / "ex.yaml", {"name": "arms", "scenario": "split.yaml", "algorithms": ["basal"],
                                          "seeds": [0], "steps": 10, "arms": arms})


@pytest.mark.parametrize("override", [
    {"patients.cohort": "ext.yaml"},
    {"patients": {"cohort": "ext.yaml", "train": ["p00", "p01"], "test": "p02-p03"}},
], ids=["dotted", "mapping"])
def test_an_arms_cohort_is_the_one_it_names(arms_folder, override):
    experiment, scenario = load_experiment(_experiment(arms_folder, {"base": {}, "ext": override}))
    arms = arm_scenarios(experiment, scenario)
    ext, base = load_cohort(arms_folder / "ext.yaml"), load_cohort(arms_folder / "c4.yaml")
    assert arms["ext"].patients.cohort == "ext.yaml"
    assert [m.b_star_mU_min for m in arms["ext"].patients.members] == list(ext.b_star_mU_min)
    assert [m.b_star_mU_min for m in arms["base"].patients.members] == list(base.b_star_mU_min)
    assert arms["ext"].patients.members[0].b_star_mU_min != arms["base"].patients.members[0].b_star_mU_min


def test_an_arms_missing_or_unread_cohort_is_refused(arms_folder):
    path = _experiment(arms_folder, {"ext": {"patients.cohort": "missing.yaml"}})
    with pytest.raises(InputError) as info:
        load_experiment(path)
    assert info.value.problems == [f"• arms.ext.patients.cohort: 'missing.yaml' not found next to {path}"]
    # A caller that bypasses load_experiment cannot run the scenario's cohort under the arm's name.
    experiment = Experiment.model_validate(yaml.safe_load(_experiment(arms_folder, {"ext": {
        "patients.cohort": "ext.yaml"}}).read_text()))
    with pytest.raises(InputError, match=r"arms\.ext\.patients\.cohort: 'ext.yaml' was not read"):
        arm_scenarios(experiment, load_scenario(arms_folder / "split.yaml"))
