"""Days that vary (issue 24): per-meal draws, their streams, the stress keys and their errors."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import yaml

from apsim.agents.baselines import BasalPolicy
from apsim.episode import sample_meal_plan
from apsim.episode.meals import MINUTES_PER_DAY
from apsim.episode.seeding import evaluation_rng
from apsim.runs.evaluation import evaluate_policy, write_bg_csv
from apsim.scenario import Scenario, load_scenario
from helpers import changed, run_apsim

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"
REALISTIC = SCENARIOS / "realistic-day.yaml"


def realistic() -> Scenario:
    return load_scenario(REALISTIC)


def plans(scenario: Scenario, episodes: int, seed: int = 1000):
    return [sample_meal_plan(scenario, evaluation_rng(seed, k)) for k in range(episodes)]


def plan_digest(scenario: Scenario) -> str:
    """sha256 of episodes 0-7's meal plans (seed 1000) and of the episode stream after them."""
    digest = hashlib.sha256()
    for k in range(8):
        rng = evaluation_rng(1000, k)
        plan = sample_meal_plan(scenario, rng)
        for values in (plan.minutes, plan.carbs_g, plan.bolus_mU, plan.skipped):
            digest.update(np.ascontiguousarray(values).tobytes())
        digest.update(rng.random(4).tobytes())
    return digest.hexdigest()


# Measured with apsim 0.2's code (before days that vary), bolus skip 0.3: the round-2 days keep
# their draws bit for bit, and the stream the CGM noise draws from afterwards.
ROUND2_PLAN_DIGESTS = {
    "fixed-day": "029a486a86300bfbeb0d2d377037f974b051ab9c4dcb28e978605582c54ca98d",
    "thesis": "029a486a86300bfbeb0d2d377037f974b051ab9c4dcb28e978605582c54ca98d",
    "thesis-code": "b50de24a294726f13b7610f2d113042a8e87c121ebd1f3bee1a4cd479aada6cf",
}
# bg.csv of `apsim evaluate --algo basal --episodes 2 --skip-bolus 0.3`, apsim 0.2's code.
ROUND2_BG_DIGESTS = {
    "fixed-day": "a8260a5e4efa518d276921e32dee1562bab28a191975ebde68d7895c10b69ada",
    "thesis-code": "782ec247933c1d74f1e69a32808bbae887e07fc8e0d49d6d79d292c19a350ee1",
}


@pytest.mark.parametrize("name", sorted(ROUND2_PLAN_DIGESTS))
def test_round2_days_keep_their_draws_bit_for_bit(name):
    assert plan_digest(load_scenario(name).with_skip_prob(0.3)) == ROUND2_PLAN_DIGESTS[name]


@pytest.mark.parametrize("name", sorted(ROUND2_BG_DIGESTS))
def test_round2_days_keep_their_bg_csv_byte_for_byte(name, tmp_path):
    """What `apsim evaluate --algo basal --episodes 2 --skip-bolus 0.3` writes as bg.csv."""
    result = evaluate_policy(BasalPolicy(), load_scenario(name).with_skip_prob(0.3), episodes=2, seed=1000)
    path = write_bg_csv(tmp_path / "bg.csv", result)
    assert hashlib.sha256(path.read_bytes()).hexdigest() == ROUND2_BG_DIGESTS[name]


def test_fixed_day_is_the_round2_default_day():
    fixed = load_scenario("fixed-day")
    assert [(m.time, m.carbs_g) for m in fixed.meals.daily] == [("08:00", 40), ("12:00", 80), ("18:00", 60),
                                                                 ("22:00", 30)]
    assert fixed.meals.carbs_noise_g == 20 and fixed.meals.time_shifts_min == [-30, 0, 30]
    assert not fixed.meals.varies
    assert fixed.control.observe.extras == ["iob", "time_of_day"] and fixed.reward.kind == "gaussian-safe"


def test_realistic_day_is_simglucoses_random_day():
    s = realistic()
    assert s.meals.varies and s.meals.carbs_noise_g == 0 and s.meals.time_shifts_min == [0]
    table = [(m.time, m.time_sd_min, m.window, m.carbs_g, m.carbs_sd_g, m.prob, m.announce_prob)
             for m in s.meals.daily]
    assert table == [
        ("07:00", 60, ("05:00", "09:00"), 45, 10, 0.95, None),
        ("09:30", 30, ("09:00", "10:00"), 10, 5, 0.3, 0.5),
        ("12:00", 60, ("10:00", "14:00"), 70, 10, 0.95, None),
        ("15:00", 30, ("14:00", "16:00"), 10, 5, 0.3, 0.5),
        ("18:00", 60, ("16:00", "20:00"), 80, 10, 0.95, None),
        ("21:30", 30, ("20:00", "23:00"), 10, 5, 0.3, 0.5),
    ]


def test_a_fixed_seed_gives_the_same_days_and_days_differ():
    s = realistic()
    first, again = plans(s, 20), plans(s, 20)
    for a, b in zip(first, again, strict=True):
        for field in ("minutes", "carbs_g", "bolus_mU", "skipped", "announced"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    # Day 2 is drawn afresh: its breakfast is not day 1's breakfast moved by a day.
    breakfasts = [(p.minutes[p.minutes < 540], p.minutes[(p.minutes >= 1440) & (p.minutes < 1440 + 540)]) for p in first]
    assert any(d1.size and d2.size and d2[0] - 1440 != d1[0] for d1, d2 in breakfasts)


def test_drawn_days_follow_their_distributions():
    s = realistic()
    drawn = plans(s, 600)
    counts = np.zeros(6)
    snack_announced = []
    for p in drawn:
        minute_of_day = p.minutes[p.minutes < MINUTES_PER_DAY]
        carbs = p.carbs_g[p.minutes < MINUTES_PER_DAY]
        announced = p.announced[p.minutes < MINUTES_PER_DAY]
        for i, meal in enumerate(s.meals.daily):
            low, high = meal.window_minutes
            inside = (minute_of_day >= low) & (minute_of_day <= high)
            # windows 09:00-10:00 and 10:00-14:00 share a minute; tell meals apart by amount range too
            mine = inside & (carbs <= meal.largest_carbs_g) & (carbs >= 0)
            counts[i] += bool(mine.any())
            if i % 2:
                snack_announced += list(announced[mine])
    # The windows of the main meals hold only that main meal: its eaten share is its prob.
    for i in (0, 2, 4):
        assert abs(counts[i] / len(drawn) - 0.95) < 0.03, (i, counts[i])
    assert abs(np.mean(snack_announced) - 0.5) < 0.1
    everything = np.concatenate([p.carbs_g for p in drawn])
    assert everything.min() >= 0 and everything.max() <= 80 + 40
    # Announced meals carry boluses, unannounced ones none.
    for p in drawn[:50]:
        assert np.all(p.bolus_mU[~p.announced] == 0) and np.all(p.bolus_mU[p.announced] > 0)


def test_meal_times_stay_inside_their_windows():
    s = changed(realistic(), meals__daily=[{"time": "07:00", "time_sd_min": 300, "window": ["05:00", "09:00"],
                                           "carbs_g": 40}])
    minutes = np.concatenate([p.minutes for p in plans(s, 300)]) % MINUTES_PER_DAY
    assert minutes.min() >= 300 and minutes.max() <= 540
    assert minutes.min() < 310 and minutes.max() > 530  # a wide SD reaches both edges


def test_changing_one_meals_prob_leaves_every_other_draw():
    s = realistic()
    rarer = changed(s, meals__daily=[dict(m.model_dump(), prob=0.1) if i == 1 else m.model_dump()
                                     for i, m in enumerate(s.meals.daily)])
    snack_window = s.meals.daily[1].window_minutes
    for k in range(30):
        a, b = sample_meal_plan(s, evaluation_rng(1000, k)), sample_meal_plan(rarer, evaluation_rng(1000, k))

        def others(p):
            mod = p.minutes % MINUTES_PER_DAY
            keep = ~((mod >= snack_window[0]) & (mod <= snack_window[1]) & (p.carbs_g <= 30))
            return p.minutes[keep], p.carbs_g[keep], p.bolus_mU[keep]

        for x, y in zip(others(a), others(b), strict=True):
            np.testing.assert_array_equal(x, y)
        # ... and the episode's own stream (the CGM noise draws from it next) is where it was.
        ra, rb = evaluation_rng(1000, k), evaluation_rng(1000, k)
        sample_meal_plan(s, ra), sample_meal_plan(rarer, rb)
        assert ra.random() == rb.random()


def hand_day(**meals) -> Scenario:
    """One 08:00 meal of 40 g with no noise, 36 h, error-free counting, ratio 20 g/U."""
    data = {"name": "hand", "meals": {"daily": [{"time": "08:00", "carbs_g": 40}], "carbs_noise_g": 0,
                                      "time_shifts_min": [0], **meals},
            "bolus": {"carb_ratio_g_per_U": 20, "carb_error": 0.0}}
    return Scenario.model_validate(data)


def test_stress_offset_moves_meals_and_boluses_and_drops_those_past_the_end():
    plan = sample_meal_plan(hand_day(offset_min=75), evaluation_rng(0, 0))
    assert plan.minutes.tolist() == [480 + 75, 1440 + 480 + 75]
    assert plan.bolus_mU.tolist() == [2000.0, 2000.0]
    late = sample_meal_plan(hand_day(offset_min=720), evaluation_rng(0, 0))
    assert late.minutes.tolist() == [1200]  # day 2's 08:00 moved to 20:00 of day 2 is past 36 h
    early = sample_meal_plan(hand_day(offset_min=-600), evaluation_rng(0, 0))
    assert early.minutes.tolist() == [1440 + 480 - 600]  # day 1's meal would be before 00:00


def test_stress_carbs_scale_scales_meals_and_the_boluses_that_count_them():
    plan = sample_meal_plan(hand_day(carbs_scale=1.3), evaluation_rng(0, 0))
    np.testing.assert_allclose(plan.carbs_g, [52.0, 52.0])
    np.testing.assert_allclose(plan.bolus_mU, [2600.0, 2600.0])


def test_stress_extra_meal_is_unannounced_on_every_day():
    plan = sample_meal_plan(hand_day(extra=[{"time": "15:00", "carbs_g": 40}, {"time": "03:00", "carbs_g": 40}]),
                            evaluation_rng(0, 0))
    order = np.argsort(plan.minutes, kind="stable")
    assert plan.minutes[order].tolist() == [180, 480, 900, 1440 + 180, 1440 + 480]  # day 2's 15:00 is past 36 h
    assert plan.bolus_mU[order].tolist() == [0.0, 2000.0, 0.0, 0.0, 2000.0]
    assert plan.announced[order].tolist() == [False, True, False, False, True]


def test_stress_keys_draw_nothing():
    base, stressed = load_scenario("fixed-day"), changed(load_scenario("fixed-day"), meals__offset_min=75,
                                                         meals__carbs_scale=1.3,
                                                         meals__extra=[{"time": "15:00", "carbs_g": 40}])
    for k in range(5):
        ra, rb = evaluation_rng(1000, k), evaluation_rng(1000, k)
        a, b = sample_meal_plan(base, ra), sample_meal_plan(stressed, rb)
        assert ra.random() == rb.random()
        nominal = b.announced
        np.testing.assert_allclose(b.carbs_g[nominal][: a.carbs_g.size], 1.3 * a.carbs_g[a.minutes + 75 < 2160])


def problems(tmp_path: Path, meals: dict, **sections) -> list[str]:
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump({"name": "s", "meals": meals, **sections}))
    code, out, err = run_apsim("scenario", "validate", path)
    assert code == 2, (out, err)
    assert "Traceback" not in err
    return [line for line in err.splitlines() if line.strip()]


def meal(**keys) -> dict:
    return {"time": "08:00", "carbs_g": 40, **keys}


@pytest.mark.parametrize(("keys", "located", "says"), [
    ({"prob": 1.5}, "meals.daily.0.prob", "less than or equal to 1"),
    ({"prob": -0.1}, "meals.daily.0.prob", "greater than or equal to 0"),
    ({"announce_prob": 2}, "meals.daily.0.announce_prob", "less than or equal to 1"),
    ({"time_sd_min": -5}, "meals.daily.0.time_sd_min", "greater than or equal to 0"),
    ({"carbs_sd_g": -1}, "meals.daily.0.carbs_sd_g", "greater than or equal to 0"),
    ({"window": ["09:00", "10:00"]}, "meals.daily.0.window", "excludes the meal's mean time 08:00"),
    ({"window": ["22:00", "06:00"], "time": "23:00"}, "meals.daily.0.window", "leaves the day"),
    ({"window": ["05:00", "25:00"]}, "meals.daily.0.window.1", "between 00:00 and 24:00"),
])
def test_per_meal_keys_have_per_field_errors(tmp_path, keys, located, says):
    (line,) = problems(tmp_path, {"daily": [meal(**keys)], "carbs_noise_g": 0, "time_shifts_min": [0]})
    assert located in line and says in line, line


@pytest.mark.parametrize(("meals_level", "located"), [
    ({"carbs_noise_g": 20}, "meals.carbs_noise_g"),
    ({"time_shifts_min": [-30, 0, 30]}, "meals.time_shifts_min"),
])
def test_mixing_meal_schemas_is_one_error(tmp_path, meals_level, located):
    (line,) = problems(tmp_path, {"daily": [meal(prob=0.9)], **meals_level})
    assert located in line and "cannot be combined with per-meal keys" in line and "meals.daily.0" in line


def test_a_day_that_varies_dumps_and_reloads_to_itself():
    s = realistic()
    assert Scenario.model_validate(s.model_dump(mode="json")) == s


def test_largest_bolus_check_bounds_a_varying_meal_at_four_sd(tmp_path):
    # 200 g alone would need 200 x 1.3 / 10 = 26 U, inside the bound; mean + 4 SD is 320 g.
    (line,) = problems(tmp_path, {"daily": [meal(carbs_g=200, carbs_sd_g=30)]}, bolus={"carb_ratio_g_per_U": 10})
    assert "largest meal bolus" in line and "(320 + 0) g" in line
