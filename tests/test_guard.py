"""The low-glucose guard (SPEC §3, "Guard"): its rule, its effect on an overdosing policy,
that it leaves a policy alone in range, and how scenarios, the CLI and runs carry it."""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import changed, read_rows, run_apsim

from apsim.agents.baselines import BasalPolicy
from apsim.envs import T1DVectorEnv, builtin_guards, resolve_guard
from apsim.envs.lgs import LgsConfig, LowGlucoseSuspend
from apsim.errors import InputError
from apsim.runs.evaluation import evaluate_policy
from apsim.scenario import Scenario, default_scenario

B_STAR = 1.5  # a programmed basal rate [mU/min] for the unit tests


def lgs(history: list[float] | np.ndarray, **options) -> LowGlucoseSuspend:
    """An lgs guard of one patient whose window holds ``history`` (oldest first) [mg/dL]."""
    guard = LowGlucoseSuspend(LgsConfig(**options), 1)
    guard.reset(np.array([0]), np.array([history[0]]), np.array([B_STAR]))
    for reading in history[1:]:
        guard.observe(np.array([reading]))
    return guard


def line(start: float, slope: float, minutes: int = 20) -> np.ndarray:
    """Readings start, start + slope, ... over ``minutes`` minutes [mg/dL]."""
    return start + slope * np.arange(minutes)


# --- the rule ---------------------------------------------------------------------------------


def test_the_trend_is_the_least_squares_line_through_the_window():
    guard = lgs(line(150.0, -0.8))
    slope, projected = guard.trend()
    assert slope[0] == pytest.approx(-0.8)
    assert projected[0] == pytest.approx(150.0 - 0.8 * 19 - 0.8 * 30)  # 30 min past the latest reading
    noisy = line(150.0, -0.8) + np.tile([1.0, -1.0], 10)
    assert lgs(noisy).trend()[0][0] == pytest.approx(np.polyfit(np.arange(20), noisy, 1)[0])


@pytest.mark.parametrize(("history", "requested", "delivered", "why"), [
    (line(69.0, 0.0), 4.0, 0.0, "below suspend_mgdl"),
    (line(130.0, -1.5), 4.0, 0.0, "in range but projected to 76.0 < 80 within 30 min"),
    (line(118.0, -0.05), 4.0, B_STAR, "below 120 and falling slowly: capped at b*"),
    (line(118.0, -0.05), 1.0, 1.0, "capped at b*, but asking for less"),
    (line(100.0, 0.5), 4.0, 4.0, "rising"),
    (line(200.0, -0.5), 4.0, 4.0, "falling, but above 120 and projected well above 80"),
])
def test_lgs_suspends_caps_or_delivers(history, requested, delivered, why):
    assert lgs(history).rate(np.array([requested]))[0] == pytest.approx(delivered), why


def test_options_are_validated():
    with pytest.raises(ValueError, match="cap_mgdl"):
        LgsConfig(cap_mgdl=60)
    spec = builtin_guards().spec("lgs")
    with pytest.raises(InputError) as err:
        spec.options({"suspend_mgdl": -1, "window_min": 1, "horizon": 30})
    assert sorted(p.split(":")[0] for p in err.value.problems) == [
        "guard.horizon", "guard.suspend_mgdl", "guard.window_min"]


# --- the guarded closed loop --------------------------------------------------------------------


class ConstantMultiple:
    """A deliberately overdosing policy: a constant multiple of each patient's b*."""

    def __init__(self, multiple: float):
        self.multiple = multiple

    def reset(self, patients) -> None:
        self.rates = self.multiple * np.asarray(patients.b_star, dtype=np.float64)

    def act(self, observations: np.ndarray) -> np.ndarray:
        return self.rates.copy()


def no_meals() -> Scenario:
    """The default scenario without meals: the patients start at their steady state and
    nothing but the policy moves their glucose."""
    return changed(default_scenario(), meals__daily=[])


def summary(scenario: Scenario, policy, guard: str | None, episodes: int) -> dict:
    result = evaluate_policy(policy, resolve_guard(scenario.with_guard(guard)), episodes=episodes, seed=1000)
    row = result.summary("test")
    row["per_episode_guarded"] = result.episode_metrics()["guarded_minutes"]
    return row


def test_the_guard_prevents_level2_events_of_an_overdosing_policy_without_meals():
    unguarded = summary(no_meals(), ConstantMultiple(3.0), None, episodes=4)
    guarded = summary(no_meals(), ConstantMultiple(3.0), "lgs", episodes=4)
    assert unguarded["hypo54_events"] >= 1
    assert guarded["hypo54_events"] == 0 and guarded["tbr54_mean"] == 0.0
    assert unguarded["guarded_minutes"] == 0
    assert guarded["guarded_minutes"] > 0 and np.all(guarded["per_episode_guarded"] > 0)


def test_the_guard_cuts_minutes_below_54_by_four_fifths_on_the_default_scenario():
    unguarded = summary(default_scenario(), ConstantMultiple(3.0), None, episodes=10)
    guarded = summary(default_scenario(), ConstantMultiple(3.0), "lgs", episodes=10)
    assert unguarded["tbr54_mean"] > 1.0  # the policy really overdoses
    assert guarded["tbr54_mean"] <= 0.2 * unguarded["tbr54_mean"]
    assert guarded["guarded_minutes"] == guarded["per_episode_guarded"].sum() > 0


def test_the_guard_leaves_a_policy_untouched_while_glucose_is_well_in_range():
    """Basal without meals holds 108 mg/dL: flat, far above every threshold but the cap's,
    and never falling, so the guarded run is the unguarded one, bit for bit."""
    plain = evaluate_policy(BasalPolicy(), no_meals(), episodes=3, seed=1000)
    guarded = evaluate_policy(BasalPolicy(), resolve_guard(no_meals().with_guard("lgs")), episodes=3, seed=1000)
    assert not guarded.trajectory["guarded"].any()
    for name, values in plain.trajectory.items():
        assert np.array_equal(values, guarded.trajectory[name]), name


def test_an_idle_guard_gives_the_unguarded_trajectories_with_meals_and_noise():
    """A guard whose thresholds nothing reaches changes nothing, even though it steps the
    simulator minute by minute (noise sensor, default meals)."""
    scenario = changed(default_scenario(), sensor__kind="noise")
    idle = Scenario.model_validate({**scenario.model_dump(), "guard": {
        "kind": "lgs", "suspend_mgdl": 5, "predicted_mgdl": 5, "cap_mgdl": 5}})
    plain = evaluate_policy(BasalPolicy(), scenario, episodes=3, seed=7)
    guarded = evaluate_policy(BasalPolicy(), idle, episodes=3, seed=7)
    for name, values in plain.trajectory.items():
        assert np.array_equal(values, guarded.trajectory[name]), name


def test_training_sees_the_delivered_rates_and_keeps_the_chosen_action():
    scenario = resolve_guard(no_meals().with_guard("lgs"))
    env = T1DVectorEnv(num_envs=2, scenario=scenario, mode="train")
    obs, info = env.reset(seed=0)
    b_star = info["b_star"]
    rates = []
    for _ in range(8):  # 3b* every step: glucose falls until the guard steps in
        obs, _, _, _, info = env.step(np.array([2, 2]))
        rates.append(info["basal_mU_min"])
    rates = np.array(rates)
    assert np.all(rates[0] > b_star)  # at 108 mg/dL and flat, the first minutes are not guarded
    assert np.all(rates <= 3 * b_star) and np.all(rates[-1] < b_star) and np.all(info["guarded_minutes"] > 0)
    history = obs[:, 30:34]  # the observation's rate history: the delivered step means
    assert np.allclose(history, rates[-4:].T)


def test_guard_state_is_checkpointed_with_the_environment():
    scenario = resolve_guard(no_meals().with_guard("lgs"))
    env = T1DVectorEnv(num_envs=2, scenario=scenario, mode="train")
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.array([2, 2]))
    state = env.get_state()
    twin = T1DVectorEnv(num_envs=2, scenario=scenario, mode="train")
    twin.reset(seed=99)
    twin.set_state(state)
    for _ in range(4):
        a, b = env.step(np.array([2, 1])), twin.step(np.array([2, 1]))
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[4]["guarded_minutes"], b[4]["guarded_minutes"])


# --- scenarios and the command line --------------------------------------------------------------


def test_scenarios_name_a_guard_in_full_or_by_shorthand():
    assert default_scenario().guard is None
    short = Scenario.model_validate({**default_scenario().model_dump(), "guard": "lgs"})
    assert short.guard.kind == "lgs" and short.guard.options == {}
    full = resolve_guard(short)
    assert full.guard.options == LgsConfig().model_dump()
    assert resolve_guard(full) == full
    assert short.with_guard("none").guard is None
    assert Scenario.model_validate({**default_scenario().model_dump(), "guard": "none"}).guard is None


def write_scenario(tmp_path, guard) -> str:
    path = tmp_path / "guarded.json"
    path.write_text(json.dumps({**default_scenario().model_dump(mode="json"), "name": "guarded", "guard": guard}))
    return str(path)


def test_bad_guard_options_exit_2_with_one_line_each(tmp_path):
    path = write_scenario(tmp_path, {"kind": "lgs", "suspend_mgdl": -1, "window_min": "x"})
    code, _, err = run_apsim("scenario", "validate", path)
    assert code == 2 and "Traceback" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 2 and any("guard.suspend_mgdl" in line for line in lines) and \
        any("guard.window_min" in line for line in lines)
    code, _, err = run_apsim("evaluate", "--algo", "basal", "--guard", "nope", "--episodes", "1",
                             "--out", tmp_path / "x")
    assert code == 2 and "unknown guard 'nope'" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_evaluate_guard_writes_the_guard_and_the_overrides(tmp_path):
    code, out, err = run_apsim("evaluate", "--algo", "basal", "--guard", "lgs", "--episodes", "2",
                               "--out", tmp_path / "g", "--json")
    assert code == 0, err
    record = json.loads((tmp_path / "g" / "config.json").read_text())
    assert record["scenario"]["guard"] == {"kind": "lgs", **LgsConfig().model_dump()}
    rows = read_rows(tmp_path / "g" / "bg.csv")
    assert list(rows[0])[-2:] == ["guarded", "patient"]
    per_episode = [int(r["guarded_minutes"]) for r in read_rows(tmp_path / "g" / "episodes.csv")]
    assert sum(per_episode) == sum(int(r["guarded"]) for r in rows) == json.loads(out)["guarded_minutes"]


def test_a_guard_in_the_scenario_is_turned_off_with_guard_none(tmp_path):
    path = write_scenario(tmp_path, "lgs")
    for flag, expected in ((), {"kind": "lgs", **LgsConfig().model_dump()}), (("--guard", "none"), None):
        target = tmp_path / f"eval{len(flag)}"
        code, _, err = run_apsim("evaluate", "--algo", "basal", "--scenario", path, "--episodes", "1",
                                 "--out", target, *flag)
        assert code == 0, err
        assert json.loads((target / "config.json").read_text())["scenario"]["guard"] == expected


def test_train_guard_is_recorded_and_evaluate_run_keeps_it_unless_told(tmp_path):
    code, _, err = run_apsim("train", "--algo", "dqn", "--steps", "150", "--guard", "lgs", "--eval-every", "0",
                             "--set", "learning_starts=50", "--out", tmp_path / "run")
    assert code == 0, err
    full = {"kind": "lgs", **LgsConfig().model_dump()}
    assert json.loads((tmp_path / "run" / "config.json").read_text())["scenario"]["guard"] == full
    for flag, expected in ((), full), (("--guard", "none"), None):
        target = tmp_path / f"eval{len(flag)}"
        code, _, err = run_apsim("evaluate", "--run", tmp_path / "run", "--episodes", "1", "--out", target, *flag)
        assert code == 0, err
        assert json.loads((target / "config.json").read_text())["scenario"]["guard"] == expected
    code, _, err = run_apsim("train", "--algo", "oracle", "--steps", "10", "--out", tmp_path / "oracle")
    assert code == 2 and "nothing to train" in err and not (tmp_path / "oracle").exists()


def test_the_shipped_guarded_default_is_the_default_plus_lgs():
    from pathlib import Path

    from apsim.scenario import load_scenario

    guarded = load_scenario(Path(__file__).resolve().parents[1] / "scenarios" / "default-lgs.yaml")
    assert guarded.model_dump(exclude={"name", "guard"}) == default_scenario().model_dump(exclude={"name", "guard"})
    assert guarded == resolve_guard(default_scenario().with_guard("lgs")).model_copy(update={"name": "default-lgs"})
