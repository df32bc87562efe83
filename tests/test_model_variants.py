"""Tests of the model variants (SPEC §1), ``sensor.metrics_on`` (SPEC §2) and the
``thesis-code`` scenario that uses them with the other settings of the source study's code."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from apsim import metrics
from apsim.agents.algorithm import observation_normalisation
from apsim.agents.baselines import BasalPolicy
from apsim.envs.closed_loop import ClosedLoop
from apsim.runs.evaluation import EvaluationResult, evaluate_policy
from apsim.scenario import Scenario, load_scenario
from apsim.sim import MGDL_PER_MMOLL, VARIANTS, PatientParameters, Simulator, derivatives, optimal_basal, steady_state
from apsim.sim.model import f01c, renal_clearance

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
M_WG = 180.1577


def cambridge_rhs(y, d_g_min: float, u_mU_min: float, p: PatientParameters, i: int) -> list[float]:
    """dy/dt of patient ``i`` under the cambridge variant, written out from SPEC §1."""
    P = {name: float(getattr(p, name)[i]) for name in ("A_G", "k12", "k_a1", "k_a2", "k_a3", "k_e", "tau_D",
                                                       "tau_S", "S_IT", "S_ID", "S_IE", "EGP0", "F01", "V_G", "V_I")}
    D1, D2, S1, S2, I, x1, x2, x3, Q1, Q2 = y
    G = Q1 / P["V_G"]
    f01c_ = P["F01"] / 0.85 * G / (G + 1.0)
    f_r = 0.003 * (G - 14.0) * P["V_G"] if G >= 14.0 else 0.0
    return [
        P["A_G"] * 1000.0 * d_g_min / M_WG - D1 / P["tau_D"],
        (D1 - D2) / P["tau_D"],
        u_mU_min - S1 / P["tau_S"],
        (S1 - S2) / P["tau_S"],
        S2 / P["tau_S"] / P["V_I"] - P["k_e"] * I,
        -P["k_a1"] * x1 + P["S_IT"] * P["k_a1"] * I,
        -P["k_a2"] * x2 + P["S_ID"] * P["k_a2"] * I,
        -P["k_a3"] * x3 + P["S_IE"] * P["k_a3"] * I,
        D2 / P["tau_D"] - f01c_ - f_r - x1 * Q1 + P["k12"] * Q2 + max(P["EGP0"] * (1.0 - x3), 0.0),
        x1 * Q1 - (P["k12"] + x2) * Q2,
    ]


# --- equations -------------------------------------------------------------------------------


def test_cambridge_losses_by_hand():
    F01, V_G = np.full(6, 0.679), np.full(6, 11.2)
    G = np.array([1.0, 3.0, 4.5, 6.0, 14.0, 20.0])
    np.testing.assert_allclose(
        f01c(F01, G, "cambridge"),
        [0.679 / 0.85 / 2.0, 0.679 / 0.85 * 0.75, 0.679 / 0.85 * 4.5 / 5.5, 0.679 / 0.85 * 6.0 / 7.0,
         0.679 / 0.85 * 14.0 / 15.0, 0.679 / 0.85 * 20.0 / 21.0], rtol=1e-14)
    np.testing.assert_allclose(renal_clearance(V_G, G, "cambridge"), [0, 0, 0, 0, 0, 0.003 * 6.0 * 11.2], rtol=1e-14)
    # At 12 mmol/L the published equations already clear glucose through the kidneys.
    assert renal_clearance(V_G[:1], np.array([12.0]), "cambridge")[0] == 0.0
    assert renal_clearance(V_G[:1], np.array([12.0]))[0] == pytest.approx(0.003 * 3.0 * 11.2)
    # The published equations are unchanged: flat above 4.5 mmol/L, linear below.
    np.testing.assert_allclose(f01c(F01, G), [0.679 / 4.5, 0.679 * 3.0 / 4.5, 0.679, 0.679, 0.679, 0.679])


def test_cambridge_derivatives_match_the_hand_written_equations():
    rng = np.random.default_rng(5)
    weights = np.array([50.0, 70.0, 100.0, 70.0, 85.0])
    p = PatientParameters.from_weights(weights)
    state, _ = steady_state(p, variant="cambridge")
    state = state * rng.uniform(0.0, 3.0, state.shape)
    state[0:2] = rng.uniform(0.0, 80.0, (2, weights.size))
    state[7, 3] = 1.5  # EGP cut off
    state[8] = p.V_G * np.array([2.0, 6.0, 13.0, 16.0, 25.0])  # both sides of the 14 mmol/L threshold
    carbs, insulin = rng.uniform(0.0, 80.0, weights.size), rng.uniform(0.0, 3000.0, weights.size)
    got = derivatives(state, carbs, insulin, p, variant="cambridge")
    for i in range(weights.size):
        np.testing.assert_allclose(got[:, i], cambridge_rhs(state[:, i], carbs[i], insulin[i], p, i),
                                   rtol=1e-12, atol=1e-15)
    assert np.max(np.abs(got - derivatives(state, carbs, insulin, p))) > 1e-3


def test_unknown_variant_is_an_error():
    p = PatientParameters.from_weights(70.0)
    with pytest.raises(ValueError, match="unknown model variant 'hovorka2008'"):
        optimal_basal(p, variant="hovorka2008")
    with pytest.raises(ValueError, match="unknown model variant"):
        Simulator(p, variant="hovorka2008")
    assert VARIANTS == ("hovorka2004", "cambridge")


# --- b* and the steady state -----------------------------------------------------------------


@pytest.mark.parametrize("target_mgdl", [90.0, 108.0, 150.0, 270.0])
def test_cambridge_b_star_is_a_steady_state(target_mgdl):
    p = PatientParameters.from_weights(np.array([50.0, 70.0, 100.0]))
    state, b_star = steady_state(p, target_mgdl, variant="cambridge")
    np.testing.assert_array_equal(b_star, optimal_basal(p, target_mgdl, variant="cambridge"))
    np.testing.assert_allclose(state[8] / p.V_G * MGDL_PER_MMOLL, target_mgdl, rtol=1e-12)
    assert np.max(np.abs(derivatives(state, np.zeros(3), b_star, p, variant="cambridge"))) < 1e-9
    # It is this variant's steady state, not the published equations' one.
    assert np.max(np.abs(derivatives(state, np.zeros(3), b_star, p))) > 1e-4


def test_cambridge_b_star_of_the_70kg_patient():
    """At 6 mmol/L cambridge loses (1/0.85)·6/7 = 1.0084 × F01, so it needs a little less insulin."""
    p = PatientParameters.from_weights(70.0)
    b_cambridge, b_published = optimal_basal(p, variant="cambridge")[0], optimal_basal(p)[0]
    assert b_cambridge == pytest.approx(6.3656, abs=5e-4)
    assert b_published == pytest.approx(6.43, abs=0.005)


def test_cambridge_simulator_holds_its_steady_state_for_24h():
    sim = Simulator(PatientParameters.from_weights(np.array([50.0, 70.0, 100.0])), variant="cambridge")
    np.testing.assert_array_equal(sim.b_star, optimal_basal(sim.params, variant="cambridge"))
    bg = sim.advance(np.zeros((3, 1440)), np.repeat(sim.b_star[:, None], 1440, axis=1))
    assert np.max(np.abs(bg - 108.0)) < 0.01


# --- the scenario's variant reaches every b* -------------------------------------------------


def cambridge_scenario(**top) -> Scenario:
    return Scenario.model_validate({"name": "cambridge", "model": {"variant": "cambridge"}, **top})


def test_the_scenario_variant_reaches_the_closed_loop_and_the_agent():
    s = cambridge_scenario()
    b_star = optimal_basal(PatientParameters.from_weights(70.0), variant="cambridge")[0]
    assert s.optimal_basal_mU_min == pytest.approx(b_star, rel=1e-14)
    loop = ClosedLoop(s, n=2)
    assert loop.sim.variant == "cambridge"
    np.testing.assert_allclose(loop.b_star, b_star, rtol=1e-14)
    _, scale = observation_normalisation(s)
    rates = slice(s.control.bg_history_min, s.control.bg_history_min + s.control.action_history)
    np.testing.assert_allclose(scale[rates], b_star, rtol=1e-6)
    published = Scenario.model_validate({"name": "published"})
    assert ClosedLoop(published, n=1).sim.variant == "hovorka2004"
    assert published.optimal_basal_mU_min == pytest.approx(6.43, abs=0.005)


def test_steady_state_validation_uses_the_scenario_variant():
    # EGP0 is above F01 (a steady state under the published equations) but below
    # cambridge's loss at 6 mmol/L, 1.0084 × F01.
    params = {"EGP0": 0.703, "F01": 0.7}
    Scenario.model_validate({"name": "ok", "patient": {"params": params}, "pump": {"max_basal_mU_min": 100}})
    with pytest.raises(ValidationError) as info:
        cambridge_scenario(patient={"params": params})
    (error,) = info.value.errors()
    assert error["loc"] == ("patient", "params")
    assert "EGP0 does not exceed the insulin-independent losses (here EGP0 = 0.703 mmol/min" in error["msg"]


def test_the_pump_check_uses_the_scenario_variant():
    # 6.4 mU/min lies between cambridge's b* (6.37) and the published one (6.43).
    cambridge_scenario(pump={"max_basal_mU_min": 6.4})
    with pytest.raises(ValidationError, match="below the patient's optimal basal rate b\\* = 6.43"):
        Scenario.model_validate({"name": "published", "pump": {"max_basal_mU_min": 6.4}})


# --- metrics_on ------------------------------------------------------------------------------


def synthetic_result(metrics_on: str) -> EvaluationResult:
    """Two episodes whose plasma glucose sits at 120 and whose CGM reads 200 half of the time."""
    s = Scenario.model_validate({"name": "m", "sensor": {"kind": "lag", "metrics_on": metrics_on}})
    d = s.duration_min
    cgm = np.full((2, d), 120.0)
    cgm[:, : d // 2] = 200.0
    trajectory = {"bg_mgdl": np.full((2, d), 120.0), "cgm_mgdl": cgm, "basal_mU_min": np.full((2, d), 6.4),
                  "bolus_mU": np.zeros((2, d)), "carbs_g": np.zeros((2, d)), "guarded": np.zeros((2, d))}
    return EvaluationResult(s, 1000, trajectory, np.zeros(2), np.full(2, 6.4), [s.patient.label] * 2)


def test_metrics_on_cgm_use_the_cgm_column():
    cgm, plasma = synthetic_result("cgm"), synthetic_result("plasma")
    assert cgm.summary("basal")["mu"] == pytest.approx(160.0)
    assert cgm.summary("basal")["tir_mean_trace"] == pytest.approx(50.0)
    np.testing.assert_allclose(cgm.episode_metrics()["mean_bg"], 160.0)
    assert plasma.summary("basal")["mu"] == pytest.approx(120.0)
    assert plasma.summary("basal")["tir_mean_trace"] == pytest.approx(100.0)
    np.testing.assert_allclose(plasma.episode_metrics()["mean_bg"], 120.0)


# --- the thesis-code scenario ----------------------------------------------------------------


def test_thesis_code_scenario_is_what_the_study_code_ran():
    s = load_scenario(SCENARIOS / "thesis-code.yaml")
    builtin = Path(str(resources.files("apsim.scenario") / "builtin" / "thesis-code.yaml"))
    assert builtin.read_text(encoding="utf-8") == (SCENARIOS / "thesis-code.yaml").read_text(encoding="utf-8")
    assert load_scenario("thesis-code") == s
    assert s.name == "thesis-code"
    assert s.model.variant == "cambridge"
    assert (s.sensor.kind, s.sensor.metrics_on) == ("lag", "cgm")
    assert s.meals.repeat_daily is False and s.bolus.skip_mode == "per_episode"
    assert (s.reward.kind, s.reward.penalty, s.reward.terminate) == ("gaussian", None, "never")
    # Everything else is the thesis scenario.
    thesis = load_scenario(SCENARIOS / "thesis.yaml").model_dump()
    code = s.model_dump()
    for key in ("duration_min", "patient", "pump", "control"):
        assert code[key] == thesis[key], key
    assert {k: v for k, v in code["meals"].items() if k != "repeat_daily"} == \
        {k: v for k, v in thesis["meals"].items() if k != "repeat_daily"}


def test_thesis_code_evaluation_reports_the_sensor_signal():
    s = load_scenario("thesis-code")
    result = evaluate_policy(BasalPolicy(), s, episodes=3, seed=1000)
    t = result.trajectory
    assert np.all(t["cgm_mgdl"] > 39.0)  # minute 0 included: no unrecorded zeros
    assert np.all(t["carbs_g"][:, 1440:] == 0.0)  # day 1's meals only
    assert np.max(np.abs(t["cgm_mgdl"] - t["bg_mgdl"])) > 5.0  # the lag
    row = result.summary("basal")
    assert row["mu"] == pytest.approx(metrics.mean_trace_metrics(t["cgm_mgdl"])["mu"], rel=1e-12)
    assert row["sigma"] == pytest.approx(metrics.mean_trace_metrics(t["cgm_mgdl"])["sigma"], rel=1e-12)
    assert row["sigma"] != pytest.approx(metrics.mean_trace_metrics(t["bg_mgdl"])["sigma"], rel=1e-3)
    b_star = optimal_basal(PatientParameters.from_weights(70.0), variant="cambridge")[0]
    np.testing.assert_allclose(result.b_star, b_star, rtol=1e-14)
