"""The observation and its extras (SPEC §3, ``control.observe``; apsim.envs.observation).

IOB convention checked here (that of :class:`apsim.envs.observation.ObservationExtras`): at
the start of minute M, the insulin delivered above b* within minute m < M counts with the
fraction f(M − m) of the exponential action curve, f(t) = 0 for t ≥ D.
"""

from __future__ import annotations

import math
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from apsim.agents import algorithm
from apsim.agents.presets import PRESETS
from apsim.envs import T1DEnv, T1DVectorEnv
from apsim.envs.closed_loop import ClosedLoop
from apsim.envs.observation import (
    IOB_PEAK_MIN,
    iob_fraction,
    observation_bounds,
    observation_names,
    observation_size,
)
from apsim.errors import InputError
from apsim.policy import Patients
from apsim.scenario import Scenario, load_scenario
from apsim.sim import PatientParameters, optimal_basal
from helpers import changed

THESIS = load_scenario("thesis")
ALL = ["iob", "bolus", "time_of_day"]


def thesis_with(extras=(), iob_duration_min=None, **top) -> Scenario:
    """The thesis scenario with observation extras and optional nested changes."""
    observe = {"control__observe__extras": list(extras)}
    if iob_duration_min is not None:
        observe["control__observe__iob_duration_min"] = iob_duration_min
    return changed(THESIS, **observe, **top)


def closed_form_iob(t: np.ndarray, D: float = 300.0, tp: float = IOB_PEAK_MIN) -> np.ndarray:
    """The docstring's formula, written out again: τ = t_p(1 − t_p/D)/(1 − 2t_p/D), a = 2τ/D,
    S = 1/(1 − a + (1 + a)e^(−D/τ)), IOB(t) = 1 − S(1 − a)((t²/(τD(1 − a)) − t/τ − 1)e^(−t/τ) + 1)."""
    tau = tp * (1 - tp / D) / (1 - 2 * tp / D)
    a = 2 * tau / D
    S = 1 / (1 - a + (1 + a) * math.exp(-D / tau))
    t = np.asarray(t, dtype=np.float64)
    value = 1 - S * (1 - a) * ((t**2 / (tau * D * (1 - a)) - t / tau - 1) * np.exp(-t / tau) + 1)
    return np.where(t < D, value, 0.0)


def run_loop(scenario: Scenario, multiples, seed: int = 0):
    """Drive a recording ClosedLoop of one patient with rates multiples × b*: the observations
    after reset and after each step, and the loop (for its trajectory)."""
    loop = ClosedLoop(scenario, 1, record=True)
    loop.reset(np.array([0]), [np.random.default_rng(seed)])
    observations = [loop.observation()[0]]
    for multiple in multiples:
        loop.step(np.array([multiple * loop.b_star[0]]))
        observations.append(loop.observation()[0])
    return np.array(observations), loop


def expected_iob_U(loop: ClosedLoop, minute: int, D: float = 300.0) -> float:
    """Σ over the pump record of minutes m < minute: ((basal − b*) + bolus)·f(minute − m) [U]."""
    t = loop.trajectory
    m = np.arange(minute)
    excess = (t["basal_mU_min"][0, :minute] - loop.b_star[0]) + t["bolus_mU"][0, :minute]
    return float(np.sum(excess * closed_form_iob(minute - m, D)) / 1000.0)


# --- sizes, order and the space -------------------------------------------------------------


def test_without_extras_the_observation_is_the_studys_34_values():
    assert THESIS.control.observe.extras == []
    assert observation_size(THESIS) == 34
    env = T1DEnv(THESIS)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (34,) == env.observation_space.shape and obs in env.observation_space
    low, high = observation_bounds(THESIS, 10_000.0)
    np.testing.assert_array_equal(env.observation_space.low, low)
    np.testing.assert_array_equal(env.observation_space.high, high)
    np.testing.assert_array_equal(high, [10_000.0] * 30 + [100.0] * 4)
    np.testing.assert_array_equal(low, 0.0)
    assert observation_names(THESIS)[0] == "cgm_t-29" and observation_names(THESIS)[-1] == "basal_t-0"


@pytest.mark.parametrize(
    ("listed", "size", "names"),
    [
        (["iob", "time_of_day"], 37, ["iob_U", "tod_sin", "tod_cos"]),
        (["time_of_day", "iob"], 37, ["iob_U", "tod_sin", "tod_cos"]),
        (["iob", "bolus", "time_of_day"], 39, ["iob_U", "last_bolus_U", "minutes_since_bolus", "tod_sin", "tod_cos"]),
        (["time_of_day", "bolus", "iob"], 39, ["iob_U", "last_bolus_U", "minutes_since_bolus", "tod_sin", "tod_cos"]),
        (["bolus"], 36, ["last_bolus_U", "minutes_since_bolus"]),
    ],
)
def test_extras_come_in_a_fixed_order_whatever_the_file_lists(listed, size, names):
    s = thesis_with(listed)
    assert s.control.observe.extras == [e for e in ALL if e in listed]
    assert observation_size(s) == size
    assert observation_names(s)[34:] == names and len(observation_names(s)) == size
    env = T1DEnv(s)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (size,) == env.observation_space.shape and obs.dtype == np.float32
    assert obs in env.observation_space
    np.testing.assert_allclose(obs[:30], 108.0, rtol=1e-6)
    # 4 steps without basal, then read the values by name
    for _ in range(4):
        obs, *_ = env.step(0)
    values = dict(zip(observation_names(s), obs, strict=True))
    b_star = env.core.b_star[0]
    if "iob" in listed:
        expected = -b_star * closed_form_iob(120 - np.arange(120)).sum() / 1000.0
        assert values["iob_U"] == pytest.approx(expected, rel=1e-5) and values["iob_U"] < 0
    if "time_of_day" in listed:
        assert (values["tod_sin"], values["tod_cos"]) == pytest.approx((0.5, math.sqrt(3) / 2), abs=1e-6)  # 02:00
    if "bolus" in listed:
        assert (values["last_bolus_U"], values["minutes_since_bolus"]) == (0.0, 120.0)
    assert obs in env.observation_space


def test_the_same_scenario_with_the_extras_in_another_order():
    assert thesis_with(["time_of_day", "bolus", "iob"]) == thesis_with(ALL)


# --- the insulin action curve ---------------------------------------------------------------


def test_iob_fraction_is_the_closed_form_curve():
    curve = iob_fraction(300)
    assert curve.shape == (300,)  # t = 1 .. 300 min
    assert curve[0] > 0.9995 and curve[0] < 1.0  # one minute after a dose nearly all of it is left
    assert abs(curve[-1]) < 1e-12  # nothing at the duration
    assert np.all(np.diff(curve) < 0)  # strictly decreasing
    # t = 100 min by hand: τ = 75·0.75/0.5 = 112.5, a = 0.75, S = 1/(0.25 + 1.75 e^(−8/3))
    tau, a = 112.5, 0.75
    S = 1 / (0.25 + 1.75 * math.exp(-300 / 112.5))
    by_hand = 1 - S * (1 - a) * ((100**2 / (tau * 300 * (1 - a)) - 100 / tau - 1) * math.exp(-100 / tau) + 1)
    assert curve[99] == pytest.approx(by_hand, rel=1e-12)
    assert curve[99] == pytest.approx(0.52186, abs=1e-5)
    np.testing.assert_allclose(curve, closed_form_iob(np.arange(1, 301)), rtol=1e-12, atol=1e-15)
    # the peak of activity (the steepest fall) is at t_p = 75 min
    assert int(np.argmax(-np.diff(curve))) + 1 in (74, 75, 76)


@pytest.mark.parametrize("D", [180, 300, 480])
def test_iob_fraction_for_other_durations(D):
    curve = iob_fraction(D)
    assert curve.shape == (D,) and abs(curve[-1]) < 1e-12 and np.all(np.diff(curve) < 0)
    np.testing.assert_allclose(curve, closed_form_iob(np.arange(1, D + 1), D), rtol=1e-12, atol=1e-15)


# --- IOB from the pump record ---------------------------------------------------------------


def test_iob_is_zero_at_reset_and_stays_zero_under_b_star_without_boluses():
    s = thesis_with(["iob"], meals__daily=[])
    observations, loop = run_loop(s, [1.0] * 72)
    assert not loop.trajectory["bolus_mU"].any()
    np.testing.assert_array_equal(observations[:, 34], 0.0)


def test_iob_goes_negative_under_zero_basal():
    s = thesis_with(["iob"], meals__daily=[])
    observations, loop = run_loop(s, [0.0] * 14)
    iob = observations[:, 34].astype(np.float64)
    b_star = loop.b_star[0]
    assert iob[0] == 0.0
    assert np.all(np.diff(iob[:11]) < 0)  # more negative while the missing insulin piles up
    full = -b_star * closed_form_iob(np.arange(1, 301)).sum() / 1000.0  # 300 min without basal
    np.testing.assert_allclose(iob[10:], full, rtol=1e-5)  # past the duration it stays there
    assert iob[1] == pytest.approx(-b_star * closed_form_iob(np.arange(1, 31)).sum() / 1000.0, rel=1e-5)


def test_iob_after_a_reset_forgets_the_last_episode():
    s = thesis_with(["iob", "bolus"])
    loop = ClosedLoop(s, 2)
    loop.reset(np.array([0, 1]), [np.random.default_rng(0), np.random.default_rng(1)])
    for _ in range(20):
        loop.step(np.zeros(2))
    assert np.all(loop.observation()[:, 34] != 0.0)
    loop.reset(np.array([1]), [np.random.default_rng(2)])
    obs = loop.observation()
    assert obs[1, 34] == 0.0 and tuple(obs[1, 35:37]) == (0.0, 0.0)
    assert obs[0, 34] != 0.0  # the other patient keeps its record


def test_a_meal_bolus_shows_up_in_iob_right_after_it_and_decays():
    # one-minute steps, so the observation right after the bolus minute is seen
    s = thesis_with(["iob"], duration_min=720, control__step_min=1,
                    meals__daily=[{"time": "01:00", "carbs_g": 60}])
    observations, loop = run_loop(s, [1.0] * 720)
    [m] = np.flatnonzero(loop.trajectory["bolus_mU"][0])
    bolus_U = loop.trajectory["bolus_mU"][0, m] / 1000.0
    iob = observations[:, 34].astype(np.float64)
    assert bolus_U > 1.0
    np.testing.assert_array_equal(iob[: m + 1], 0.0)  # nothing before (basal at b*), nor during the minute
    assert iob[m + 1] == pytest.approx(bolus_U, rel=1e-3)  # right after: about the whole bolus
    assert iob[m + 1] <= bolus_U
    assert np.all(np.diff(iob[m + 1 : m + 300]) < 0)  # then it decays
    assert iob[m + 120] == pytest.approx(bolus_U * closed_form_iob(120.0), rel=1e-5)
    assert iob[m + 1] > iob[m + 60] > iob[m + 180] > 0.0
    np.testing.assert_allclose(iob[m + 300 :], 0.0, atol=1e-9)  # gone after the 5 h duration


def test_iob_equals_the_sum_over_the_pump_record():
    """Random rates of 0, 1 and 3 b* with meal boluses, over the whole episode."""
    s = thesis_with(ALL)
    multiples = np.asarray(s.control.actions, float)[np.random.default_rng(3).integers(0, 3, 72)]
    observations, loop = run_loop(s, multiples, seed=4)
    assert np.count_nonzero(loop.trajectory["bolus_mU"]) >= 5
    expected = [expected_iob_U(loop, 30 * k) for k in range(73)]
    np.testing.assert_allclose(observations[:, 34], expected, rtol=1e-5, atol=1e-6)
    assert min(expected) < 0 < max(expected)


def test_iob_uses_the_scenarios_duration():
    s = thesis_with(["iob"], iob_duration_min=180)
    multiples = np.asarray(s.control.actions, float)[np.random.default_rng(5).integers(0, 3, 40)]
    observations, loop = run_loop(s, multiples, seed=6)
    expected = [expected_iob_U(loop, 30 * k, D=180.0) for k in range(41)]
    np.testing.assert_allclose(observations[:, 34], expected, rtol=1e-5, atol=1e-6)
    other = [expected_iob_U(loop, 30 * k, D=300.0) for k in range(41)]
    assert not np.allclose(observations[:, 34], other, rtol=1e-3)


# --- bolus and time of day ----------------------------------------------------------------


def test_bolus_extra_is_the_last_bolus_and_the_minutes_since_it():
    s = thesis_with(["bolus"])
    observations, loop = run_loop(s, [1.0] * 72, seed=2)
    bolus = loop.trajectory["bolus_mU"][0]
    given = np.flatnonzero(bolus)
    assert given.size >= 5  # day 2's 12:00 meal happens only when moved to 11:30
    for k, obs in enumerate(observations):
        minute = 30 * k
        before = given[given < minute]
        if before.size == 0:
            expected = (0.0, float(minute))  # no bolus yet: 0 U and the elapsed minutes
        else:
            expected = (bolus[before[-1]] / 1000.0, float(minute - before[-1]))
        assert tuple(obs[34:36]) == pytest.approx(expected, rel=1e-6), minute
    assert observations[0, 34:36].tolist() == [0.0, 0.0]
    assert observations[given[0] // 30, 34] == 0.0 and observations[given[0] // 30 + 1, 34] > 0.0


def test_time_of_day_is_the_sin_and_cos_of_the_clock():
    s = thesis_with(["time_of_day"])
    observations, _ = run_loop(s, [1.0] * 72)
    tod = observations[:, 34:36].astype(np.float64)
    assert tuple(tod[0]) == (0.0, 1.0)  # 00:00
    np.testing.assert_allclose(tod[12], (1.0, 0.0), atol=1e-6)  # 06:00
    np.testing.assert_allclose(tod[24], (0.0, -1.0), atol=1e-6)  # 12:00
    np.testing.assert_allclose(tod[36], (-1.0, 0.0), atol=1e-6)  # 18:00
    np.testing.assert_allclose(tod[48], (0.0, 1.0), atol=1e-6)  # 24:00: day 2 starts again
    minutes = 30 * np.arange(73)
    np.testing.assert_allclose(tod, np.stack([np.sin(2 * np.pi * minutes / 1440), np.cos(2 * np.pi * minutes / 1440)], 1),
                               atol=1e-6)


# --- envs: state round trip and the env checker ----------------------------------------------


def test_state_round_trip_with_extras_continues_identically():
    s = thesis_with(ALL)
    actions = np.random.default_rng(7).integers(0, 3, (60, 3))
    venv = T1DVectorEnv(3, scenario=s, mode="train")
    venv.reset(seed=0)
    for a in actions[:20]:
        venv.step(a)
    state = venv.get_state()

    def continue_from(env):
        out = []
        for a in actions[20:]:
            obs, rew, term, trunc, _ = env.step(a)
            out.append((obs.copy(), rew.copy(), term.copy(), trunc.copy()))
        return out

    first = continue_from(venv)
    assert any(np.any(o[0][:, 34] != 0.0) for o in first)
    venv.set_state(state)
    again = continue_from(venv)
    fresh = T1DVectorEnv(3, scenario=s, mode="train")
    fresh.reset(seed=99)
    for a in actions[::-1][:25]:  # a different history, so the extras differ before set_state
        fresh.step(a)
    fresh.set_state(state)
    restored = continue_from(fresh)
    for a, b, c in zip(first, again, restored, strict=True):
        for x, y, z in zip(a, b, c, strict=True):
            np.testing.assert_array_equal(x, y)
            np.testing.assert_array_equal(x, z)


def test_check_env_passes_with_all_extras():
    env = gymnasium.make("apsim/T1D-v0", scenario=thesis_with(ALL))
    assert isinstance(env.unwrapped, T1DEnv)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)
    assert env.observation_space.shape == (39,)


# --- a DQN policy sizes its input from the observation ----------------------------------


def patients_of(scenario: Scenario, n: int = 4) -> Patients:
    params = PatientParameters.from_weights(np.full(n, scenario.patient.weight_kg))
    return Patients(b_star=optimal_basal(params), params=params, scenario=scenario)


def test_a_dqn_policy_takes_the_extras_and_refuses_other_observations():
    s = thesis_with(["iob", "time_of_day"])
    policy = algorithm.DQNPolicy(PRESETS["dqn"].make_config(), s)
    assert policy.obs_dim == 37
    shift, scale = algorithm.observation_normalisation(s)
    assert shift.shape == scale.shape == (37,) and np.all(scale > 0)
    with pytest.raises(InputError) as info:
        policy.reset(patients_of(THESIS))
    assert "37" in str(info.value) and "34" in str(info.value)
    with pytest.raises(InputError):
        policy.reset(patients_of(thesis_with(ALL)))  # 39 values
    assert algorithm.DQNPolicy(PRESETS["dqn"].make_config(), THESIS).obs_dim == 34

    patients = patients_of(s)
    policy.reset(patients)
    venv = T1DVectorEnv(4, scenario=s, mode="eval")
    obs, _ = venv.reset(seed=0)
    rates = policy.act(obs)
    assert rates.shape == (4,)
    multiples = rates / patients.b_star
    assert np.all(np.isin(np.round(multiples, 9), s.control.actions))


@pytest.mark.parametrize("duration", [60, 150, 160])
def test_every_iob_duration_a_scenario_accepts_builds_an_env(duration):
    from pydantic import ValidationError

    try:
        s = thesis_with(["iob"], iob_duration_min=duration)
    except ValidationError:
        return  # rejected as input: fine
    T1DEnv(s).reset(seed=0)  # accepted: then it must work


def test_the_dose_window_is_the_pump_record_reversed_bit_for_bit():
    """IOB weighs the excess insulin of minutes M−1, M−2, ..., M−D (zero before the
    episode's start). The window built by slices equals a plain element-by-element
    reference exactly, for one and several patients, at the start, inside the first D
    minutes, at D and after, so the IOB in every observation keeps its bits."""
    from apsim.envs.observation import ObservationExtras

    rng = np.random.default_rng(3)
    for n in (1, 4):
        extras = ObservationExtras(thesis_with(["iob"]), n)
        D = extras.curve.size
        extras.excess[:] = rng.normal(0, 50, extras.excess.shape) * (rng.random(extras.excess.shape) < 0.3)
        for minutes in ([0] * n, [1] * n, [D - 1] * n, [D] * n, [D + 7] * n, rng.integers(0, 2160, n)):
            minute = np.asarray(minutes, np.int64)
            reference = np.zeros((n, D))
            for i in range(n):
                for age in range(1, D + 1):
                    if minute[i] - age >= 0:
                        reference[i, age - 1] = extras.excess[i, minute[i] - age]
            window = extras._doses(minute)
            assert window.tobytes() == reference.tobytes()
            assert extras.values(minute)[:, 0].tobytes() == (reference @ extras.curve / 1000.0).tobytes()
