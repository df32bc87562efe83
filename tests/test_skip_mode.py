"""Tests of the meal plan's settings (SPEC §2): ``bolus.skip_mode`` and ``meals.repeat_daily``.

``per_episode`` skips at most one bolus per episode from a child stream of the episode's
generator, so everything else the episode draws stays paired with ``per_bolus``; the
``per_bolus`` episodes themselves are unchanged by the new settings.
"""

from __future__ import annotations

import numpy as np
import pytest

from apsim.envs.closed_loop import ClosedLoop
from apsim.episode import sample_cgm_noise, sample_meal_plan
from apsim.episode.meals import SKIP_TAG, skip_stream
from apsim.episode.seeding import evaluation_rng
from apsim.scenario import Scenario

DAY_MIN = 1440


def scenario(skip_prob: float = 0.0, skip_mode: str = "per_bolus", repeat_daily: bool = True, **top) -> Scenario:
    """The study's 36 h meals and boluses (the schema's defaults) with the given settings."""
    return Scenario.model_validate({
        "name": "meals",
        "meals": {"repeat_daily": repeat_daily},
        "bolus": {"skip_prob": skip_prob, "skip_mode": skip_mode},
        **top,
    })


def plan_and_noise(s: Scenario, seed: int, episode: int):
    """The meal plan of evaluation episode ``episode`` and the CGM error drawn after it."""
    rng = evaluation_rng(seed, episode)
    plan = sample_meal_plan(s, rng)
    return plan, sample_cgm_noise(s.duration_min, rng), rng.random()


# --- per_bolus: unchanged --------------------------------------------------------------------

# Computed with apsim before skip_mode and repeat_daily existed, for SeedSequence([1000, k]).
BEFORE = {
    0: {
        "minutes": [480, 750, 1110, 1290, 1890],
        "carbs_g": [40.855429519002506, 84.15367388025318, 58.83767189289016, 18.129917701787154,
                    41.1503610248021],
        "bolus_mU": [1119.9126108610214, 3015.615517745152, 2140.833383085618, 748.9375435608275,
                     1762.4127203787345],
        "skipped_at_0.5": [True, True, True, True, False],
        "noise": [15.891106098859677, 14.500548048580816, 6.577787536369121, 3.730475418221457],
    },
    1: {
        "minutes": [510, 720, 1050, 1350, 1890],
        "carbs_g": [46.82472340743795, 62.793296246371455, 52.98063204834036, 35.17996823317222,
                    59.733875054976615],
        "bolus_mU": [1954.1811334526933, 2030.5984946127455, 1476.6691182205532, 822.8633724349362,
                     1609.286500927956],
        "skipped_at_0.5": [False, True, False, False, False],
        "noise": [-8.614395543318322, -5.539486405417894, 12.080783073711926, 10.089266613952244],
    },
}


@pytest.mark.parametrize("episode", [0, 1])
@pytest.mark.parametrize("skip_prob", [0.0, 0.5])
def test_per_bolus_episodes_are_unchanged(episode, skip_prob):
    before = BEFORE[episode]
    plan, noise, _ = plan_and_noise(scenario(skip_prob), 1000, episode)
    skipped = np.array(before["skipped_at_0.5"]) if skip_prob else np.zeros(5, dtype=bool)
    assert plan.minutes.tolist() == before["minutes"]
    np.testing.assert_allclose(plan.carbs_g, before["carbs_g"], rtol=1e-14)
    np.testing.assert_array_equal(plan.skipped, skipped)
    np.testing.assert_allclose(plan.bolus_mU, np.where(skipped, 0.0, before["bolus_mU"]), rtol=1e-14)
    np.testing.assert_allclose(noise[[0, 7, 100, 2160]], before["noise"], rtol=1e-14)


# --- per_episode -----------------------------------------------------------------------------


@pytest.mark.parametrize("repeat_daily", [True, False])
def test_per_episode_skips_exactly_one_bolus_with_probability_1(repeat_daily):
    s = scenario(1.0, "per_episode", repeat_daily)
    chosen = []
    for k in range(300):
        plan, _, _ = plan_and_noise(s, 1000, k)
        assert plan.skipped.sum() == 1
        (index,) = np.flatnonzero(plan.skipped)
        assert plan.bolus_mU[index] == 0.0 and np.all(plan.bolus_mU[~plan.skipped] > 0.0)
        chosen.append(index)
    # Uniform among the meals eaten: every one of day 1's four meals gets chosen often.
    counts = np.bincount(chosen, minlength=4)[:4]
    assert np.all(counts > 300 / (4 if not repeat_daily else 6) / 2), counts


def test_per_episode_skips_nothing_with_probability_0():
    s = scenario(0.0, "per_episode")
    for k in range(100):
        plan, _, _ = plan_and_noise(s, 1000, k)
        assert not plan.skipped.any() and np.all(plan.bolus_mU > 0.0)


def test_per_episode_skips_an_episode_with_probability_skip_prob():
    s = scenario(0.3, "per_episode")
    skipped = [plan_and_noise(s, 2024, k)[0].skipped.sum() for k in range(1000)]
    assert set(skipped) <= {0, 1}
    assert 0.3 - 0.05 < np.mean(skipped) < 0.3 + 0.05  # ±3.4 binomial SDs


@pytest.mark.parametrize("skip_prob", [0.1, 0.5, 1.0])
def test_per_episode_is_paired_with_per_bolus_but_for_the_skipped_bolus(skip_prob):
    """Meals, boluses, the CGM error drawn after them and the next draw are those of the
    per_bolus episode without skips; only the skipped bolus differs."""
    per_episode, no_skips = scenario(skip_prob, "per_episode"), scenario(0.0)
    n_skipped = 0
    for k in range(60):
        a, noise_a, next_a = plan_and_noise(per_episode, 1000, k)
        b, noise_b, next_b = plan_and_noise(no_skips, 1000, k)
        np.testing.assert_array_equal(a.minutes, b.minutes)
        np.testing.assert_array_equal(a.carbs_g, b.carbs_g)
        np.testing.assert_array_equal(a.bolus_mU[~a.skipped], b.bolus_mU[~a.skipped])
        np.testing.assert_array_equal(noise_a, noise_b)
        assert next_a == next_b
        n_skipped += int(a.skipped.sum())
    assert n_skipped > 0


def test_per_episode_skips_stay_paired_across_skip_probs():
    """One uniform draw decides: an episode skipped at 0.1 is skipped at 0.4, the same bolus."""
    low, high = scenario(0.1, "per_episode"), scenario(0.4, "per_episode")
    for k in range(200):
        a = plan_and_noise(low, 1000, k)[0]
        b = plan_and_noise(high, 1000, k)[0]
        if a.skipped.any():
            np.testing.assert_array_equal(a.skipped, b.skipped)


def test_per_episode_leaves_the_closed_loop_paired():
    """In the closed loop (noise sensor), per_episode changes one bolus minute and nothing else."""
    top = {"sensor": {"kind": "noise"}}
    a = ClosedLoop(scenario(1.0, "per_episode", **top), n=4)
    b = ClosedLoop(scenario(0.0, **top), n=4)
    for loop in (a, b):
        loop.reset(np.arange(4), [evaluation_rng(1000, k) for k in range(4)])
    np.testing.assert_array_equal(a.noise, b.noise)
    np.testing.assert_array_equal(a.carbs, b.carbs)
    differs = a.bolus != b.bolus
    assert np.all(differs.sum(axis=1) == 1)
    assert np.all(a.bolus[differs] == 0.0) and np.all(b.bolus[differs] > 0.0)


def test_the_skip_stream_is_a_pure_function_of_the_generator_state():
    rng = evaluation_rng(1000, 3)
    state = rng.bit_generator.state
    child = skip_stream(rng)
    assert rng.bit_generator.state == state  # read without drawing
    value = state["state"]["state"]
    words = [(value >> (32 * i)) & 0xFFFFFFFF for i in range(4)]
    by_hand = np.random.Generator(np.random.PCG64(np.random.SeedSequence([*words, SKIP_TAG])))
    assert child.random(3).tolist() == by_hand.random(3).tolist()
    # A generator restored to that state (a resumed run) gets the same skip.
    s = scenario(0.5, "per_episode")
    restored = np.random.Generator(np.random.PCG64())
    restored.bit_generator.state = evaluation_rng(1000, 3).bit_generator.state
    np.testing.assert_array_equal(sample_meal_plan(s, restored).skipped,
                                  sample_meal_plan(s, evaluation_rng(1000, 3)).skipped)


def test_per_episode_refuses_a_generator_that_is_not_pcg64():
    with pytest.raises(TypeError, match="PCG64"):
        sample_meal_plan(scenario(0.5, "per_episode"), np.random.Generator(np.random.MT19937(0)))
    # per_bolus works with any generator.
    sample_meal_plan(scenario(0.5), np.random.Generator(np.random.MT19937(0)))


# --- repeat_daily ----------------------------------------------------------------------------


def test_repeat_daily_false_drops_day_two_meals_and_keeps_the_draws():
    every_day, day_one = scenario(0.3), scenario(0.3, repeat_daily=False)
    for k in range(100):
        a, noise_a, next_a = plan_and_noise(every_day, 1000, k)
        b, noise_b, next_b = plan_and_noise(day_one, 1000, k)
        assert a.minutes.size in (5, 6) and np.any(a.minutes >= DAY_MIN)
        assert b.minutes.size == 4 and np.all(b.minutes < DAY_MIN)
        # Day 1's meals are the same meals, with the same boluses and skips.
        for field in ("minutes", "carbs_g", "bolus_mU", "skipped"):
            np.testing.assert_array_equal(getattr(b, field), getattr(a, field)[:4])
        np.testing.assert_array_equal(noise_a, noise_b)
        assert next_a == next_b


def test_repeat_daily_false_keeps_day_one_meals_by_day_not_by_minute():
    """A day-1 meal moved past midnight is still day 1's; a day-2 meal moved before it is not."""
    meals = {"daily": [{"time": "00:10", "carbs_g": 20}, {"time": "23:50", "carbs_g": 20}],
             "time_shifts_min": [-30, 30], "repeat_daily": False}
    day_one = Scenario.model_validate({"name": "midnight", "meals": meals})
    every_day = Scenario.model_validate({"name": "midnight", "meals": {**meals, "repeat_daily": True}})
    seen_one, seen_every = set(), set()
    for k in range(100):
        seen_one |= set(sample_meal_plan(day_one, evaluation_rng(7, k)).minutes.tolist())
        seen_every |= set(sample_meal_plan(every_day, evaluation_rng(7, k)).minutes.tolist())
    assert seen_one == {40, 1400, 1460}
    assert {1420, 1480} <= seen_every  # day 2's 00:10 (minute 1450) moved either way
