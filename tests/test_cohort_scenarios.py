"""Scenarios with a cohort (issue 13, phase B): the split, training patients drawn per
episode, evaluation over patients, per-patient results, and records that carry the cohort."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers import read_rows, run_apsim

from apsim.agents.baselines import BasalPolicy
from apsim.envs import T1DVectorEnv
from apsim.envs.closed_loop import ClosedLoop
from apsim.episode.seeding import evaluation_rngs
from apsim.errors import InputError
from apsim.runs.evaluation import evaluate_policy
from apsim.scenario import Scenario, default_scenario, load_scenario

ROOT = Path(__file__).resolve().parents[1]
COHORT = ROOT / "scenarios" / "cohort30.yaml"


def write_split(folder: Path, train: object = "p00-p03", test: object = "p04-p05", **changes) -> Path:
    """A short cohort scenario next to a copy of cohort30.yaml: 12 h, one 50 g meal at 02:00."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(COHORT, folder / "cohort30.yaml")
    data = default_scenario().model_dump(mode="json")
    data.pop("patient")
    data.update({"name": "split", "duration_min": 720, "meals": {**data["meals"], "daily": [
        {"time": "02:00", "carbs_g": 50}]}, "patients": {"cohort": "cohort30.yaml", "train": train, "test": test}})
    data.update(changes)
    path = folder / "split.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def split(tmp_path_factory) -> Scenario:
    return load_scenario(write_split(tmp_path_factory.mktemp("split")))


# --- the split --------------------------------------------------------------------------------


def test_the_loader_reads_the_cohort_next_to_the_scenario(split):
    assert split.patients.train == ["p00", "p01", "p02", "p03"] and split.patients.test == ["p04", "p05"]
    assert [m.name for m in split.patients.members][:3] == ["p00", "p01", "p02"] and len(split.patients.members) == 30
    assert split.patients.variant == "hovorka2004"
    # A record's dump reads back without the file: the members travel with the scenario.
    assert Scenario.model_validate(split.model_dump(mode="json")) == split


@pytest.mark.parametrize(("train", "test", "message"), [
    (["p00", "nobody"], "p04-p05", "unknown patient(s) nobody"),
    ("p00-p04", "p04-p05", "train and test overlap: p04"),
    ("p00-p03", [], "test: names no patient"),
    ("p03-p00", "p04-p05", "a range needs two ends"),
    ("p00..p03", "p04-p05", "neither a list of patient names nor a range"),
])
def test_a_bad_split_exits_2_with_one_line(tmp_path, train, test, message):
    path = write_split(tmp_path, train, test)
    code, _, err = run_apsim("scenario", "validate", path)
    assert code == 2 and message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_patient_and_patients_are_exclusive_and_the_cohort_file_must_exist(tmp_path):
    path = write_split(tmp_path / "a", patient={"weight_kg": 80})
    code, _, err = run_apsim("scenario", "validate", path)
    assert code == 2 and "mutually exclusive" in err
    path = write_split(tmp_path / "b")
    (tmp_path / "b" / "cohort30.yaml").unlink()
    code, _, err = run_apsim("scenario", "validate", path)
    assert code == 2 and "patients.cohort" in err and "not found" in err


def test_a_cohort_of_another_variant_is_refused(tmp_path):
    path = write_split(tmp_path, model={"variant": "cambridge"})
    with pytest.raises(InputError, match="calibrated for model variant hovorka2004"):
        load_scenario(path)


# --- training: one training patient per episode ---------------------------------------------------


def test_training_episodes_draw_training_patients_from_a_child_stream(split):
    env = T1DVectorEnv(num_envs=8, scenario=split, mode="train")
    env.reset(seed=3)
    first = env.core.loop.patient_names()
    again = T1DVectorEnv(num_envs=8, scenario=split, mode="train")
    again.reset(seed=3)
    assert again.core.loop.patient_names() == first  # deterministic
    seen = set(first)
    for _ in range(60):  # 24 steps per episode: several resets per slot
        env.step(np.zeros(8, dtype=np.int64))
        seen |= set(env.core.loop.patient_names())
    assert seen <= set(split.patients.train) and len(seen) >= 3  # never a held-out patient


def test_the_patient_draw_shifts_none_of_the_episodes_draws(split):
    """The meals of a cohort episode are those a single-patient scenario draws from the same
    generator; only the bolus differs, by the patients' carb ratios."""
    single = default_scenario().model_copy(update={"duration_min": 720, "meals": split.meals})
    plain, cohort = ClosedLoop(single, 2), ClosedLoop(split, 2)
    plain.reset(np.arange(2), evaluation_rngs(5, 2))
    cohort.reset(np.arange(2), evaluation_rngs(5, 2), patients=np.array([0, 7]))
    assert np.array_equal(plain.carbs, cohort.carbs)
    ratios = np.array([split.patients.members[i].carb_ratio_g_per_U for i in (0, 7)])
    given = plain.bolus.sum(axis=1) * single.bolus.carb_ratio_g_per_U / ratios
    assert np.allclose(cohort.bolus.sum(axis=1), given)
    assert not np.allclose(cohort.b_star[0], cohort.b_star[1])  # two patients side by side


def test_a_resumed_environment_keeps_its_patients(split):
    env = T1DVectorEnv(num_envs=3, scenario=split, mode="train")
    env.reset(seed=1)
    for _ in range(30):
        env.step(np.ones(3, dtype=np.int64))
    twin = T1DVectorEnv(num_envs=3, scenario=split, mode="train")
    twin.reset(seed=8)
    twin.set_state(env.get_state())
    for _ in range(30):
        a, b = env.step(np.full(3, 2)), twin.step(np.full(3, 2))
        assert np.array_equal(a[0], b[0])
    assert env.core.loop.patient_names() == twin.core.loop.patient_names()


# --- evaluation over patients ---------------------------------------------------------------------


def test_evaluation_runs_every_patient_on_the_same_paired_episodes(split):
    result = evaluate_policy(BasalPolicy(), split, episodes=3, seed=1000)
    assert result.patients == ["p04"] * 3 + ["p05"] * 3
    assert list(result.draw) == [0, 1, 2, 0, 1, 2]
    carbs = result.trajectory["carbs_g"]
    assert np.array_equal(carbs[:3], carbs[3:])  # episode k of each patient: the same meals
    assert not np.array_equal(result.trajectory["bg_mgdl"][:3], result.trajectory["bg_mgdl"][3:])
    every = evaluate_policy(BasalPolicy(), split, episodes=1, seed=1000, patients="all")
    assert every.patients == [f"p0{i}" for i in range(6)]


def test_evaluate_writes_per_patient_results_and_keeps_bg_episodes(tmp_path):
    path = write_split(tmp_path)
    code, out, err = run_apsim("evaluate", "--algo", "basal", "--scenario", path, "--episodes", "3",
                               "--bg-episodes", "1", "--out", tmp_path / "e", "--json")
    assert code == 0, err
    summary = json.loads(out)
    assert summary["patients"] == 2 and summary["episodes"] == 6
    patients = read_rows(tmp_path / "e" / "patients.csv")
    episodes = read_rows(tmp_path / "e" / "episodes.csv")
    assert [p["patient"] for p in patients] == ["p04", "p05"]
    for p in patients:
        mine = [float(e["tir"]) for e in episodes if e["patient"] == p["patient"]]
        assert float(p["tir"]) == pytest.approx(np.mean(mine), abs=1e-3) and int(p["episodes"]) == 3
    means = [float(p["tir"]) for p in patients]
    assert summary["tir_patient_sd"] == pytest.approx(np.std(means, ddof=1), abs=1e-3)
    bg = read_rows(tmp_path / "e" / "bg.csv")
    assert sorted({(r["episode"], r["patient"]) for r in bg}) == [("0", "p04"), ("3", "p05")]
    record = json.loads((tmp_path / "e" / "config.json").read_text())
    assert record["patients"] == "test" and record["bg_episodes"] == 1
    code, _, err = run_apsim("report", tmp_path / "e", "--out", tmp_path / "report")
    assert code == 0, err  # the report reads the evaluation, its kept episodes included


def test_patients_needs_a_cohort_and_a_known_split(tmp_path):
    code, _, err = run_apsim("evaluate", "--algo", "basal", "--patients", "test", "--episodes", "1",
                             "--out", tmp_path / "x")
    assert code == 2 and "not a cohort" in err
    path = write_split(tmp_path)
    code, _, err = run_apsim("evaluate", "--algo", "basal", "--scenario", path, "--patients", "some",
                             "--episodes", "1", "--out", tmp_path / "y")
    assert code == 2 and "expected train, test or all" in err


def test_a_run_trained_on_a_cohort_evaluates_without_the_cohort_file(tmp_path):
    path = write_split(tmp_path / "files")
    code, _, err = run_apsim("train", "--algo", "dqn", "--scenario", path, "--steps", "120", "--eval-every", "60",
                             "--set", "learning_starts=40", "--out", tmp_path / "run")
    assert code == 0, err
    curve = read_rows(tmp_path / "run" / "eval_curve.csv")
    assert len(curve) == 2 * 5  # 5 episodes of training patients at each of 2 evaluations
    shutil.rmtree(tmp_path / "files")  # the record holds the cohort
    code, out, err = run_apsim("evaluate", "--run", tmp_path / "run", "--episodes", "1", "--patients", "all",
                               "--out", tmp_path / "e", "--json")
    assert code == 0, err
    assert json.loads(out)["patients"] == 6


# --- shipped files and experiments ------------------------------------------------------------------


def test_the_shipped_split_and_experiment_4():
    from apsim.experiments.models import load_experiment

    split = load_scenario(ROOT / "scenarios" / "cohort30-split.yaml")
    assert split.patients.train == [f"p{i:02d}" for i in range(20)]
    assert split.patients.test == [f"p{i:02d}" for i in range(20, 30)]
    assert split.model_dump(exclude={"name", "patients", "patient"}) == \
        default_scenario().model_dump(exclude={"name", "patients", "patient"})
    experiment, scenario = load_experiment(ROOT / "scenarios" / "experiment4.yaml")
    assert scenario == split and experiment.evaluation.patients == "test"
    assert experiment.algorithms[:2] == ["basal", "oracle"] and len(experiment.algorithms) == 10


def test_an_experiment_on_a_cohort_trains_on_train_and_judges_test(tmp_path):
    write_split(tmp_path)
    (tmp_path / "exp.yaml").write_text(yaml.safe_dump({
        "name": "tiny-cohort", "scenario": "split.yaml", "algorithms": ["basal", "dqn"], "seeds": [0], "steps": 80,
        "overrides": {"all": {"learning_starts": 40}},
        "evaluation": {"episodes": 2, "seed": 1000, "patients": "test", "bg_episodes": 1, "stress": []}}))
    code, _, err = run_apsim("experiment", tmp_path / "exp.yaml", "--out", tmp_path / "out")
    assert code == 0, err
    for run in ("basal-seed0-skip0", "dqn-seed0-skip0"):
        rows = read_rows(tmp_path / "out" / "eval" / run / "patients.csv")
        assert [r["patient"] for r in rows] == ["p04", "p05"]
    assert (tmp_path / "out" / "report" / "index.md").is_file()


def test_round2_experiment4_keeps_its_frozen_scenario_and_every_training():
    """docs/results/round2-cohort-lsq: its experiment file and frozen scenario (round 2's
    least-squares cohort inline) match every committed training record, so rerunning it
    re-evaluates the models and rebuilds the report without retraining any."""
    from apsim.experiments.models import load_experiment
    from apsim.experiments.runner import plan_jobs
    from apsim.plugins import collect_algorithms, make_plugin_manager
    from apsim.runs.rundir import RunDir

    root = ROOT / "docs" / "results" / "round2-cohort-lsq"
    experiment, scenario = load_experiment(root / "experiment.yaml")
    assert scenario.patients.members and scenario.patients.members[0].carb_ratio_g_per_U == pytest.approx(9.5684, abs=1e-4)
    jobs = plan_jobs(experiment, scenario, collect_algorithms(make_plugin_manager(autoload=False)), root)
    trainings = [run for job in jobs for run in job.runs if run.learning]
    assert len(trainings) == 24
    for run in trainings:
        assert RunDir(run.train_dir).status() == "complete", run.train_dir
        assert (run.train_dir / "model.pt").is_file()
