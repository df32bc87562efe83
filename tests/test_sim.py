"""Tests of apsim.sim: parameters, steady state and b*, and the production integrator against
a tight-tolerance scipy reference (SPEC §1 accuracy contract)."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from apsim.envs.closed_loop import ClosedLoop
from apsim.scenario import default_scenario
from apsim.sim import (
    MGDL_PER_MMOLL,
    PARAMETER_NAMES,
    STATE_NAMES,
    PatientParameters,
    Simulator,
    derivatives,
    optimal_basal,
    steady_state,
)

WEIGHTS_KG = (50.0, 70.0, 100.0)
DAY_MIN = 1440
HORIZON_MIN = 2160  # 36 h
DEFAULT_MEALS = ((8 * 60, 40.0), (12 * 60, 80.0), (18 * 60, 60.0), (22 * 60, 30.0))
CARB_RATIO_G_PER_U = 30.0
M_WG = 180.1577

# SPEC §1 parameter table: the fixed values and the per-kg coefficients.
SPEC_FIXED = {
    "A_G": 0.8,
    "k12": 0.066,
    "k_a1": 0.006,
    "k_a2": 0.06,
    "k_a3": 0.03,
    "k_e": 0.138,
    "tau_D": 40.0,
    "tau_S": 55.0,
    "S_IT": 51.2e-4,
    "S_ID": 8.2e-4,
    "S_IE": 520e-4,
}
SPEC_PER_KG = {"EGP0": 0.0161, "F01": 0.0097, "V_G": 0.16, "V_I": 0.12}


# --- the reference: SPEC §1 written out by hand, solved with solve_ivp ----------------------


def spec_params(weight_kg: float) -> dict[str, float]:
    """One patient's parameters straight from the SPEC §1 table."""
    return {**SPEC_FIXED, **{k: v * weight_kg for k, v in SPEC_PER_KG.items()}}


def spec_rhs(y, d_g_min: float, u_mU_min: float, p: dict[str, float]) -> list[float]:
    """dy/dt of the 10 states (SPEC §1), written independently of apsim.sim."""
    D1, D2, S1, S2, I, x1, x2, x3, Q1, Q2 = y
    D = 1000.0 * d_g_min / M_WG
    G = Q1 / p["V_G"]
    f01c = p["F01"] if G >= 4.5 else p["F01"] * G / 4.5
    f_r = 0.003 * (G - 9.0) * p["V_G"] if G >= 9.0 else 0.0
    return [
        p["A_G"] * D - D1 / p["tau_D"],
        (D1 - D2) / p["tau_D"],
        u_mU_min - S1 / p["tau_S"],
        (S1 - S2) / p["tau_S"],
        S2 / p["tau_S"] / p["V_I"] - p["k_e"] * I,
        -p["k_a1"] * x1 + p["S_IT"] * p["k_a1"] * I,
        -p["k_a2"] * x2 + p["S_ID"] * p["k_a2"] * I,
        -p["k_a3"] * x3 + p["S_IE"] * p["k_a3"] * I,
        D2 / p["tau_D"] - f01c - f_r - x1 * Q1 + p["k12"] * Q2 + max(p["EGP0"] * (1.0 - x3), 0.0),
        x1 * Q1 - (p["k12"] + x2) * Q2,
    ]


def reference_bg(y0: np.ndarray, carbs: np.ndarray, insulin: np.ndarray, p: dict[str, float]) -> np.ndarray:
    """Plasma glucose [mg/dL] at the end of each minute, from RK45 (rtol = atol = 1e-8) run
    minute by minute with the inputs held constant over each minute (SPEC §1)."""
    y = np.array(y0, dtype=float)
    out = np.empty(carbs.size)
    for minute, (d, u) in enumerate(zip(carbs, insulin)):
        sol = solve_ivp(lambda t, x: spec_rhs(x, d, u, p), (0.0, 1.0), y, method="RK45", rtol=1e-8, atol=1e-8)
        assert sol.success
        y = sol.y[:, -1]
        out[minute] = y[8] / p["V_G"] * MGDL_PER_MMOLL
    return out


def default_day_inputs(b_star: float, minutes: int = HORIZON_MIN) -> tuple[np.ndarray, np.ndarray]:
    """The four default meals (eaten within one minute) with their boluses, on top of b*."""
    carbs = np.zeros(minutes)
    insulin = np.full(minutes, b_star)
    for day in range(-(-minutes // DAY_MIN)):
        for minute_of_day, grams in DEFAULT_MEALS:
            t = day * DAY_MIN + minute_of_day
            if t < minutes:
                carbs[t] += grams
                insulin[t] += grams / CARB_RATIO_G_PER_U * 1000.0
    return carbs, insulin


# --- parameters ------------------------------------------------------------------------------


def test_parameters_match_the_spec_table():
    p = PatientParameters.from_weights(np.array(WEIGHTS_KG))
    assert [f.name for f in fields(p)] == list(PARAMETER_NAMES)
    for i, w in enumerate(WEIGHTS_KG):
        for name, value in spec_params(w).items():
            assert getattr(p, name)[i] == pytest.approx(value, rel=1e-15), name


def test_derivatives_match_the_hand_written_equations():
    rng = np.random.default_rng(0)
    weights = np.array([50.0, 70.0, 100.0, 70.0, 70.0, 85.0])
    p = PatientParameters.from_weights(weights)
    state, b = steady_state(p)
    # Random positive states covering the F01c (G < 4.5), renal (G > 9) and EGP-cut-off (x3 > 1) branches.
    state = state * rng.uniform(0.0, 3.0, state.shape)
    state[0:2] = rng.uniform(0.0, 80.0, (2, weights.size))
    state[7, 4] = 1.5
    state[8] = p.V_G * np.array([3.0, 6.0, 12.0, 20.0, 2.0, 8.0])
    carbs = rng.uniform(0.0, 80.0, weights.size)
    insulin = rng.uniform(0.0, 3000.0, weights.size)
    got = derivatives(state, carbs, insulin, p)
    assert got.shape == (10, weights.size)
    for i, w in enumerate(weights):
        want = spec_rhs(state[:, i], carbs[i], insulin[i], spec_params(w))
        np.testing.assert_allclose(got[:, i], want, rtol=1e-12, atol=1e-15)


# --- optimal basal and steady state ----------------------------------------------------------


def test_optimal_basal_of_the_70kg_patient_is_6_43():
    p = PatientParameters.from_weights(70.0)
    b_star = optimal_basal(p)
    state, b_ss = steady_state(p)
    assert b_star.shape == (1,)
    assert abs(b_star[0] - 6.43) < 0.005
    assert b_ss[0] == pytest.approx(b_star[0], rel=1e-14)
    assert state[8, 0] / p.V_G[0] * MGDL_PER_MMOLL == pytest.approx(108.0, rel=1e-12)


def test_optimal_basal_scales_with_weight():
    weights = np.array([40.0, 50.0, 70.0, 85.0, 100.0, 130.0])
    b_star = optimal_basal(PatientParameters.from_weights(weights))
    assert np.all(np.diff(b_star) > 0)
    # EGP0, F01, V_G and V_I all scale with BW, so b* is exactly proportional to BW.
    np.testing.assert_allclose(b_star / weights, b_star[2] / 70.0, rtol=1e-12)


@pytest.mark.parametrize("target_mgdl", [75.0, 90.0, 108.0, 140.0, 170.0, 200.0])
def test_steady_state_at_any_target_has_zero_derivative(target_mgdl):
    p = PatientParameters.from_weights(np.array(WEIGHTS_KG))
    state, b_star = steady_state(p, target_mgdl)
    np.testing.assert_array_equal(b_star, optimal_basal(p, target_mgdl))
    assert state.shape == (len(STATE_NAMES), 3)
    d = derivatives(state, np.zeros(3), b_star, p)
    assert np.max(np.abs(d)) < 1e-9
    np.testing.assert_allclose(state[8] / p.V_G * MGDL_PER_MMOLL, target_mgdl, rtol=1e-12)
    # Not a trivially zero-insulin state, and off it by 10 % the glucose moves.
    assert np.all(b_star > 0)
    assert np.max(np.abs(derivatives(state, np.zeros(3), 1.1 * b_star, p))) > 1e-6


def test_higher_target_needs_less_insulin():
    p = PatientParameters.from_weights(70.0)
    b = [optimal_basal(p, t)[0] for t in (80.0, 108.0, 150.0, 200.0)]
    assert b == sorted(b, reverse=True)


def test_unreachable_target_is_an_error():
    # With EGP0 below the insulin-independent losses no insulin rate holds glucose up.
    p = PatientParameters.from_weights(70.0, {"EGP0": 0.5})
    with pytest.raises(ValueError, match="no basal rate"):
        optimal_basal(p)


@pytest.mark.parametrize("weight_kg", WEIGHTS_KG)
def test_steady_state_does_not_drift_for_24h(weight_kg):
    sim = Simulator(PatientParameters.from_weights(weight_kg))
    np.testing.assert_allclose(sim.glucose_mgdl(), 108.0, rtol=1e-12)
    minutes = DAY_MIN
    bg = sim.advance(np.zeros((1, minutes)), np.full((1, minutes), sim.b_star[0]))
    assert np.max(np.abs(bg - 108.0)) < 0.01


def test_simulator_holds_another_target():
    sim = Simulator(PatientParameters.from_weights(np.array(WEIGHTS_KG)), target_mgdl=150.0)
    bg = sim.advance(np.zeros((3, 600)), np.repeat(sim.b_star[:, None], 600, axis=1))
    assert np.max(np.abs(bg - 150.0)) < 0.01


# --- accuracy against the reference ----------------------------------------------------------


def test_default_day_inputs():
    carbs, insulin = default_day_inputs(6.0)
    meal_minutes = np.flatnonzero(carbs)
    # Day 1's four meals and day 2's 08:00; day 2's 12:00 falls at minute 2160, outside.
    assert meal_minutes.tolist() == [480, 720, 1080, 1320, 1920]
    assert carbs[meal_minutes].tolist() == [40.0, 80.0, 60.0, 30.0, 40.0]
    assert insulin[480] == pytest.approx(6.0 + 40.0 / 30.0 * 1000.0)
    assert np.count_nonzero(insulin != 6.0) == 5


@pytest.mark.parametrize("weight_kg", WEIGHTS_KG)
def test_integrator_matches_solve_ivp_reference_over_36h(weight_kg):
    p = PatientParameters.from_weights(weight_kg)
    sim = Simulator(p)
    carbs, insulin = default_day_inputs(sim.b_star[0])
    bg = sim.advance(carbs[None], insulin[None])[0]
    y0, _ = steady_state(p)
    ref = reference_bg(y0[:, 0], carbs, insulin, spec_params(weight_kg))
    err = np.abs(bg - ref)
    print(f"{weight_kg:.0f} kg: max |production - reference| = {err.max():.2e} mg/dL")
    # The day is a real excursion, not a flat line that any integrator would get right.
    assert ref.max() - ref.min() > 80.0
    assert err.max() < 0.1


def reference_bg_of(y0: np.ndarray, carbs: np.ndarray, insulin: np.ndarray, p: PatientParameters,
                    variant: str) -> np.ndarray:
    """As :func:`reference_bg`, on :func:`apsim.sim.derivatives` of model ``variant`` (one patient)."""
    y = np.array(y0, dtype=float)
    out = np.empty(carbs.size)
    for minute, (d, u) in enumerate(zip(carbs, insulin)):
        def rhs(t, x, d=d, u=u):
            return derivatives(x[:, None], np.array([d]), np.array([u]), p, variant=variant)[:, 0]

        sol = solve_ivp(rhs, (0.0, 1.0), y, method="RK45", rtol=1e-8, atol=1e-8)
        assert sol.success
        y = sol.y[:, -1]
        out[minute] = y[8] / p.V_G[0] * MGDL_PER_MMOLL
    return out


def test_integrator_matches_solve_ivp_reference_over_36h_cambridge():
    """The cambridge variant (SPEC §1) meets the same accuracy contract. The 12:00 bolus is
    skipped, so glucose passes the 14 mmol/L (252 mg/dL) renal threshold."""
    p = PatientParameters.from_weights(70.0)
    sim = Simulator(p, variant="cambridge")
    carbs, insulin = default_day_inputs(sim.b_star[0])
    insulin[12 * 60] = sim.b_star[0]
    bg = sim.advance(carbs[None], insulin[None])[0]
    y0, _ = steady_state(p, variant="cambridge")
    ref = reference_bg_of(y0[:, 0], carbs, insulin, p, "cambridge")
    err = np.abs(bg - ref)
    print(f"cambridge, 70 kg: max |production - reference| = {err.max():.2e} mg/dL")
    assert ref.max() > 14.0 * MGDL_PER_MMOLL + 50.0
    assert err.max() < 0.1
    # The variant matters: the published equations give another day.
    hovorka = Simulator(p).advance(carbs[None], insulin[None])[0]
    assert np.max(np.abs(hovorka - ref)) > 1.0


# --- batching --------------------------------------------------------------------------------


def _random_inputs(rng: np.random.Generator, n: int, minutes: int) -> tuple[np.ndarray, np.ndarray]:
    carbs = np.zeros((n, minutes))
    insulin = rng.uniform(0.0, 30.0, (n, 1)).repeat(minutes, axis=1)
    for i in range(n):
        at = rng.choice(minutes, size=4, replace=False)
        carbs[i, at] = rng.uniform(10.0, 100.0, 4)
        insulin[i, at] += rng.uniform(0.0, 4000.0, 4)
    return carbs, insulin


def test_batched_equals_one_by_one():
    weights = np.array([50.0, 63.5, 70.0, 70.0, 88.0, 100.0])
    rng = np.random.default_rng(1)
    carbs, insulin = _random_inputs(rng, weights.size, 600)
    batch = Simulator(PatientParameters.from_weights(weights))
    bg = batch.advance(carbs, insulin)
    for i, w in enumerate(weights):
        alone = Simulator(PatientParameters.from_weights(w))
        np.testing.assert_array_equal(alone.b_star, batch.b_star[i : i + 1])
        np.testing.assert_array_equal(alone.advance(carbs[i : i + 1], insulin[i : i + 1]), bg[i : i + 1])
        np.testing.assert_array_equal(alone.state, batch.state[i : i + 1])


def test_advancing_in_steps_equals_one_long_call():
    p = PatientParameters.from_weights(np.array(WEIGHTS_KG))
    carbs, insulin = _random_inputs(np.random.default_rng(2), 3, 720)
    whole = Simulator(p)
    bg = whole.advance(carbs, insulin)
    stepped = Simulator(p)
    pieces = [stepped.advance(carbs[:, t : t + 30], insulin[:, t : t + 30]) for t in range(0, 720, 30)]
    np.testing.assert_array_equal(np.concatenate(pieces, axis=1), bg)
    np.testing.assert_array_equal(stepped.state, whole.state)
    np.testing.assert_allclose(whole.glucose_mgdl(), bg[:, -1], rtol=1e-15)


def test_reset_restores_only_the_selected_patients():
    p = PatientParameters.from_weights(np.array(WEIGHTS_KG))
    sim = Simulator(p)
    initial = sim.state.copy()
    sim.advance(*_random_inputs(np.random.default_rng(3), 3, 120))
    moved = sim.state.copy()
    sim.reset(np.array([1]))
    np.testing.assert_array_equal(sim.state[1], initial[1])
    np.testing.assert_array_equal(sim.state[[0, 2]], moved[[0, 2]])
    sim.reset()
    np.testing.assert_array_equal(sim.state, initial)


def test_advance_rejects_mismatched_inputs():
    sim = Simulator(PatientParameters.from_weights(np.array([60.0, 70.0])))
    with pytest.raises(ValueError):
        sim.advance(np.zeros((2, 5)), np.zeros((2, 6)))
    with pytest.raises(ValueError):
        sim.advance(np.zeros((3, 5)), np.zeros((3, 5)))
    with pytest.raises(ValueError):
        sim.state = np.zeros((2, 9))


# --- robustness ------------------------------------------------------------------------------

_SIMS: dict[float, Simulator] = {}

step_inputs = st.tuples(
    st.floats(0.0, 100.0),  # basal rate [mU/min] over the 30-min step
    st.floats(0.0, 150.0),  # meal [g], eaten within one minute
    st.floats(0.0, 20.0),  # bolus [U], within that minute
    st.integers(0, 29),  # the minute of the step it falls in
)


@settings(max_examples=40, deadline=None)
@given(weight_kg=st.sampled_from(WEIGHTS_KG), steps=st.lists(step_inputs, min_size=1, max_size=72))
def test_any_allowed_inputs_keep_glucose_positive_and_state_finite(weight_kg, steps):
    sim = _SIMS.setdefault(weight_kg, Simulator(PatientParameters.from_weights(weight_kg)))
    sim.reset()
    for basal, grams, units, minute in steps:
        carbs = np.zeros((1, 30))
        insulin = np.full((1, 30), basal)
        carbs[0, minute] = grams
        insulin[0, minute] += 1000.0 * units
        bg = sim.advance(carbs, insulin)
        assert np.all(np.isfinite(bg))
        assert np.all(bg > 0.0)
        assert np.all(np.isfinite(sim.state))
        # Masses, insulin and insulin actions are physically non-negative.
        assert np.all(sim.state >= -1e-9)


# --- overrides -------------------------------------------------------------------------------


def test_override_changes_only_the_named_parameter():
    base = PatientParameters.from_weights(np.array([60.0, 80.0]))
    over = PatientParameters.from_weights(np.array([60.0, 80.0]), {"S_IT": 4.0e-3})
    for name in PARAMETER_NAMES:
        if name == "S_IT":
            np.testing.assert_array_equal(over.S_IT, [4.0e-3, 4.0e-3])
        else:
            np.testing.assert_array_equal(getattr(over, name), getattr(base, name))
    # Lower insulin sensitivity needs more insulin at the same target.
    assert np.all(optimal_basal(over) > optimal_basal(base))


def test_weight_scaled_override_is_absolute():
    p = PatientParameters.from_weights(np.array([50.0, 100.0]), {"EGP0": 1.2})
    np.testing.assert_array_equal(p.EGP0, [1.2, 1.2])
    np.testing.assert_array_equal(p.V_G, [8.0, 16.0])


def test_unknown_or_invalid_override_raises():
    with pytest.raises(ValueError, match="S_XX"):
        PatientParameters.from_weights(70.0, {"S_XX": 1.0})
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="tau_D"):
            PatientParameters.from_weights(70.0, {"tau_D": bad})
    for weights in (0.0, -70.0, math.nan, [[70.0]]):
        with pytest.raises(ValueError):
            PatientParameters.from_weights(weights)


def test_scenario_overrides_reach_the_simulated_patient():
    data = default_scenario().model_dump()
    data["patient"]["params"] = {"S_IT": 4.0e-3}
    data["patient"]["weight_kg"] = 80.0
    loop = ClosedLoop(type(default_scenario()).model_validate(data), n=2)
    np.testing.assert_array_equal(loop.sim.params.S_IT, [4.0e-3, 4.0e-3])
    np.testing.assert_allclose(loop.sim.params.V_G, [0.16 * 80.0] * 2)
    expected = optimal_basal(PatientParameters.from_weights([80.0] * 2, {"S_IT": 4.0e-3}))
    np.testing.assert_array_equal(loop.b_star, expected)
