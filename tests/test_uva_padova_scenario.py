"""The UVA/Padova family through scenarios, envs and the oracle (SPEC §1, "A second model family").

A scenario selects it with ``model: {family: uva-padova}`` and names one of simglucose's
patients; everything above the simulator runs it unchanged: the closed loop eats at
``meals.rate_g_min``, the env passes gymnasium's checker, the plant state the oracle copies
continues exactly, and the oracle's choice is a brute-force search's. Earlier scenarios dump
as before, and bad combinations exit 2 with one line each.
"""

from __future__ import annotations

import itertools
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from apsim.agents.oracle import OracleConfig, OraclePolicy
from apsim.envs import ENV_ID
from apsim.envs.closed_loop import ClosedLoop
from apsim.envs.rewards import builtin_rewards
from apsim.episode import clip_basal
from apsim.policy import EpisodeFuture, Patients, PlantState
from apsim.scenario import Scenario, load_scenario
from apsim.scenario.loading import builtin_names
from apsim.scenario.patients import expand_names
from apsim.sim import UvaPadovaSimulator, make_simulator
from apsim.sim.uva_padova import simglucose_patients
from apsim.sim.uva_padova.patients import simglucose_u2ss
from helpers import changed, run_apsim

ROOT = Path(__file__).resolve().parents[1]
UVA = Scenario.model_validate({
    "name": "uva-adult001", "duration_min": 720, "model": {"family": "uva-padova"},
    "patient": {"name": "adult#001"}, "meals": {"rate_g_min": 5, "daily": [{"time": "02:00", "carbs_g": 60}],
                                                "carbs_noise_g": 0, "time_shifts_min": [0]},
    "bolus": {"carb_ratio_g_per_U": 10, "carb_error": 0.0},
})


def scenario_files() -> list[Path]:
    files = [ROOT / "src" / "apsim" / "scenario" / "builtin" / f"{name}.yaml" for name in builtin_names()]
    shipped = [p for p in sorted((ROOT / "scenarios").glob("*.yaml")) if "experiment" not in p.name]
    earlier = [p for p in shipped if "\nformat: " not in p.read_text(encoding="utf-8")  # not cohorts ...
               and "family: uva-padova" not in p.read_text(encoding="utf-8")]  # ... nor uva-padova scenarios
    return files + earlier


@pytest.mark.parametrize("path", scenario_files(), ids=lambda p: p.name)
def test_earlier_scenarios_dump_without_the_new_keys(path):
    scenario = load_scenario(path)
    data = scenario.model_dump(mode="json")
    assert "family" not in data["model"] and "name" not in data["patient"] and "rate_g_min" not in data["meals"]
    assert scenario.model.family == "hovorka" and scenario.meals.rate_g_min is None
    assert Scenario.model_validate(data) == scenario


def test_the_new_keys_are_dumped_when_set_and_read_back():
    data = UVA.model_dump(mode="json")
    assert data["model"]["family"] == "uva-padova" and data["patient"]["name"] == "adult#001"
    assert data["meals"]["rate_g_min"] == 5.0
    assert Scenario.model_validate(data) == UVA


def test_a_uva_padova_patient_has_its_own_weight_and_its_u2ss_as_b_star():
    bw = float(simglucose_patients(["adult#001"]).params.BW[0])
    assert UVA.optimal_basal_mU_min == pytest.approx(simglucose_u2ss(["adult#001"])[0] * bw / 6.0, rel=1e-9)
    params = UVA.patient_parameters(3)
    assert params.n == 3 and np.all(params.BW == bw)
    assert UVA.patient.label == "adult#001"
    code, out, _ = run_apsim("scenario", "validate", write(UVA.model_dump(mode="json")))
    assert code == 0 and "uva-padova patient adult#001 (102 kg)" in out


def write(data: dict, path: Path | None = None) -> Path:
    import tempfile

    import yaml

    path = path or Path(tempfile.mkdtemp()) / "s.yaml"
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


@pytest.mark.parametrize("changes, fragment", [
    ({"patient": {}}, "patient.name: a uva-padova scenario names one of simglucose's patients"),
    ({"patient": {"name": "adult#011"}}, "patient.name: not one of simglucose's patients: adult#011"),
    ({"model": {"family": "uva-padova", "variant": "cambridge"}}, "variant cambridge is a variant of the hovorka"),
    ({"patient": {"name": "adult#001", "weight_kg": 80}}, "patient.weight_kg: a uva-padova patient's weight"),
    ({"patient": {"name": "adult#001", "params": {"S_IT": 0.005}}}, "patient.params: overrides Hovorka"),
    ({"model": {"family": "hovorka"}}, "patient.name: names a simglucose patient, which needs model.family"),
    ({"meals": {"rate_g_min": 5, "duration_min": 10}}, "meals.rate_g_min: give either meals.rate_g_min or"),
    ({"meals": {"rate_g_min": 0}}, "meals.rate_g_min"),
])
def test_bad_combinations_exit_2_with_one_line(tmp_path, changes, fragment):
    data = {**UVA.model_dump(mode="json"), **changes}
    code, _, err = run_apsim("scenario", "validate", write(data, tmp_path / "s.yaml"))
    assert code == 2, err
    assert fragment in err, err
    assert "Traceback" not in err


def test_the_closed_loop_eats_at_the_rate_and_starts_at_gb():
    loop = ClosedLoop(UVA, n=2, record=True)
    assert isinstance(loop.sim, UvaPadovaSimulator)
    loop.reset(np.arange(2), list(np.random.default_rng(0).spawn(2)))
    gb = float(simglucose_patients(["adult#001"]).params.Gb[0])
    np.testing.assert_allclose(loop.trajectory["bg_mgdl"][:, 0], gb)
    for _ in range(loop.n_steps):
        loop.step(loop.b_star)
    carbs = loop.trajectory["carbs_g"][0]
    np.testing.assert_array_equal(carbs[120:132], [5.0] * 12)
    assert carbs.sum() == 60.0 and loop.trajectory["bolus_mU"][0, 120] == 6000.0
    assert loop.trajectory["bg_mgdl"][0].max() > gb + 20
    assert loop.patient_names() == ["adult#001", "adult#001"]


def test_the_env_passes_gymnasiums_checker():
    env = gymnasium.make(ENV_ID, scenario=UVA)
    assert isinstance(env.unwrapped.core.loop.sim, UvaPadovaSimulator)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    env.close()


def test_a_copied_plant_state_continues_the_loop_exactly():
    loop = ClosedLoop(UVA, n=1)
    loop.reset(np.arange(1), [np.random.default_rng(1)])
    for _ in range(4):
        loop.step(loop.b_star)
    predictor = make_simulator(loop.sim.params.take([0]))
    predictor.state = loop.sim.state.copy()  # minute 120: the meal starts in the next step
    minutes = np.arange(120, 240)
    expected = predictor.advance(loop.carbs[:, minutes], 2.0 * loop.b_star[:, None] + loop.bolus[:, minutes])
    actual = np.concatenate([loop.step(2.0 * loop.b_star).bg_mgdl for _ in range(4)], axis=1)
    np.testing.assert_array_equal(actual, expected)


def test_the_oracle_choice_on_uva_padova_patients_is_the_brute_force_argmin():
    scenario = changed(UVA, duration_min=720)
    params = simglucose_patients(["adult#001", "child#001"]).params
    patients = Patients(b_star=make_simulator(params).b_star, params=params, scenario=scenario)
    config = OracleConfig(depth=2, horizon_min=120, cost="gaussian")
    loop = ClosedLoop(scenario, n=1)
    loop.reset(np.arange(1), [np.random.default_rng(2)])
    carbs, bolus = np.repeat(loop.carbs, 2, axis=0), np.repeat(loop.bolus, 2, axis=0)
    oracle = OraclePolicy(config)
    oracle.reset(patients)
    oracle.reveal(EpisodeFuture(carbs_g_min=carbs.copy(), bolus_mU=bolus.copy()))
    minute = 110  # the meal at 120 falls inside the horizon
    state = np.empty((2, 16))
    for p in range(2):
        sim = make_simulator(params.take([p]))
        sim.advance(carbs[p : p + 1, :minute], patients.b_star[p] + bolus[p : p + 1, :minute])
        state[p] = sim.state[0]
    rates = oracle.act_clairvoyant(np.zeros((2, 1)), PlantState(minute=np.full(2, minute), model_state=state.copy()))
    reward = builtin_rewards().get(config.cost)
    for p in range(2):
        options = clip_basal(np.asarray(scenario.control.actions) * patients.b_star[p], scenario.pump.max_basal_mU_min)
        costs = []
        for sequence in itertools.product(range(len(options)), repeat=2):
            held = [sequence[min(j // 30, 1)] for j in range(120)]
            sim = make_simulator(params.take([p]))
            sim.state = state[p][None]
            window = slice(minute, minute + 120)
            glucose = sim.advance(carbs[p : p + 1, window], (options[held] + bolus[p, window])[None])[0]
            costs.append(-sum(float(reward(glucose[None, b * 30 : (b + 1) * 30], scenario.reward)[0]) for b in range(4)))
        best = list(itertools.product(range(len(options)), repeat=2))[int(np.argmin(costs))]
        assert rates[p] == pytest.approx(options[best[0]], rel=1e-12)


def test_a_range_of_simglucose_names_expands():
    assert expand_names("adult#001-adult#007") == [f"adult#{i:03d}" for i in range(1, 8)]
    with pytest.raises(ValueError, match="neither a list"):
        expand_names("adult#001-child#003")
