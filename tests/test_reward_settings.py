"""Reward settings (SPEC §3, §4): termination modes, the penalty, ``gaussian-safe``, round 1's
boolean ``terminate``, C51's support derived from the reward, and PER's weight normalisation.

Termination and penalty rules are checked twice: on hand-built CGM readings (the env's loop
is replaced by one that returns them, so every edge of the rule is reached), and on the
simulated thesis patient.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from apsim.agents import algorithm
from apsim.agents.config import DQNFamilyConfig
from apsim.agents.distributional import resolve_support, support_bounds
from apsim.agents.presets import PRESETS
from apsim.agents.prioritized import PrioritizedReplayBuffer
from apsim.agents.replay import Transitions
from apsim.envs import RewardRegistry, T1DEnv, T1DVectorEnv, builtin_rewards
from apsim.envs.closed_loop import StepReadings
from apsim.envs.core import EnvCore
from apsim.envs.rewards import gaussian_reward, gaussian_safe_reward
from apsim.errors import InputError
from apsim.plugins import AUTOLOAD_ENV
from apsim.scenario import Scenario, load_scenario
from apsim.scenario.models import ScenarioDeprecationWarning
from helpers import run_apsim

THESIS = load_scenario("thesis")  # the study's text: gaussian, -1000, out_of_range
GAMMA = 0.99


def thesis_with(**reward) -> Scenario:
    """The thesis scenario with changed reward settings (not the default scenario, which may
    follow the reward study)."""
    data = THESIS.model_dump()
    data["reward"].update(reward)
    return Scenario.model_validate(data)


def gaussian_per_minute(g: np.ndarray) -> np.ndarray:
    return np.exp(-0.5 * ((g - 108.0) / 30.0) ** 2)


# --- the rules on hand-built readings ------------------------------------------------------

# One row of 30 CGM readings per patient; the comment says where the step's last reading is.
ROWS = {
    "in range": [108.0] * 30,
    "spike inside the step, back in range": [108.0] * 10 + [250.0] * 10 + [150.0] * 10,
    "dip inside the step, back in range": [108.0] * 10 + [30.0] * 10 + [100.0] * 10,
    "at 180 (inside)": [150.0] * 29 + [180.0],
    "at 70 (inside)": [90.0] * 29 + [70.0],
    "above 180": [150.0] * 29 + [181.0],
    "below 70": [90.0] * 29 + [69.0],
    "at 400 (inside extreme)": [300.0] * 29 + [400.0],
    "at 40 (inside extreme)": [60.0] * 29 + [40.0],
    "above 400": [300.0] * 29 + [401.0],
    "below 40": [60.0] * 29 + [39.0],
}
NAMES = list(ROWS)
CGM = np.array([ROWS[name] for name in NAMES])
LAST = CGM[:, -1]
OUT_OF_RANGE = (LAST < 70) | (LAST > 180)
EXTREME = (LAST < 40) | (LAST > 400)


def stepped(scenario: Scenario, mode: str, cgm: np.ndarray = CGM):
    """One step of an EnvCore whose loop returns ``cgm``: (reward, terminated, truncated)."""
    core = EnvCore(scenario, cgm.shape[0], mode=mode)
    core.loop.step = lambda rates: StepReadings(bg_mgdl=cgm, cgm_mgdl=cgm, basal_mU_min=rates,
                                                guarded=np.zeros(cgm.shape, dtype=bool))
    reward, terminated, truncated, _ = core.step(np.ones(cgm.shape[0], dtype=np.int64))
    return reward, terminated, truncated


def by_name(flags: np.ndarray) -> set[str]:
    return {name for name, flag in zip(NAMES, flags, strict=True) if flag}


@pytest.mark.parametrize(
    ("terminate", "expected"),
    [("never", np.zeros(len(NAMES), bool)), ("out_of_range", OUT_OF_RANGE), ("extreme", EXTREME)],
)
def test_training_termination_follows_the_last_reading(terminate, expected):
    _, terminated, truncated = stepped(thesis_with(terminate=terminate), "train")
    assert by_name(terminated) == by_name(expected)
    assert not truncated.any()


def test_the_modes_end_different_steps():
    assert by_name(OUT_OF_RANGE) == {"above 180", "below 70", "at 400 (inside extreme)", "at 40 (inside extreme)",
                                     "above 400", "below 40"}
    assert by_name(EXTREME) == {"above 400", "below 40"}


@pytest.mark.parametrize("terminate", ["never", "out_of_range", "extreme"])
def test_evaluation_never_terminates_whatever_the_mode(terminate):
    reward, terminated, _ = stepped(thesis_with(terminate=terminate), "eval")
    assert not terminated.any()
    # the penalty still applies in evaluation
    np.testing.assert_array_equal(reward[OUT_OF_RANGE], -1000.0)


@pytest.mark.parametrize("terminate", ["never", "out_of_range", "extreme"])
@pytest.mark.parametrize("mode", ["train", "eval"])
def test_a_penalty_replaces_the_reward_outside_range_mgdl_whatever_the_termination(terminate, mode):
    reward, _, _ = stepped(thesis_with(terminate=terminate, penalty=-7.5), mode)
    np.testing.assert_array_equal(reward[OUT_OF_RANGE], -7.5)
    np.testing.assert_allclose(reward[~OUT_OF_RANGE], gaussian_per_minute(CGM[~OUT_OF_RANGE]).mean(axis=1), rtol=1e-12)
    assert np.all(reward[~OUT_OF_RANGE] > 0)


def test_the_penalty_uses_range_mgdl_not_extreme_mgdl():
    s = thesis_with(terminate="extreme", penalty=-3.0, range_mgdl=(80.0, 160.0), extreme_mgdl=(50.0, 300.0))
    cgm = np.array([[108.0] * 29 + [165.0], [108.0] * 29 + [75.0], [108.0] * 29 + [155.0], [108.0] * 29 + [301.0]])
    reward, terminated, _ = stepped(s, "train", cgm)
    np.testing.assert_array_equal(reward[[0, 1, 3]], -3.0)
    assert reward[2] == pytest.approx(gaussian_reward(cgm[2:3], s.reward)[0])
    np.testing.assert_array_equal(terminated, [False, False, False, True])


@pytest.mark.parametrize("terminate", ["never", "out_of_range", "extreme"])
def test_penalty_none_leaves_the_reward_untouched(terminate):
    s = thesis_with(penalty=None, terminate=terminate)
    assert s.reward.penalty is None
    reward, terminated, _ = stepped(s, "train")
    np.testing.assert_allclose(reward, gaussian_per_minute(CGM).mean(axis=1), rtol=1e-12)
    assert np.all(reward >= 0)
    # termination does not need a penalty
    expected = {"never": np.zeros(len(NAMES), bool), "out_of_range": OUT_OF_RANGE, "extreme": EXTREME}[terminate]
    np.testing.assert_array_equal(terminated, expected)


def test_termination_range_of_each_mode():
    assert thesis_with(terminate="never").reward.termination_range_mgdl is None
    assert thesis_with(terminate="out_of_range").reward.termination_range_mgdl == (70.0, 180.0)
    assert thesis_with(terminate="extreme").reward.termination_range_mgdl == (40.0, 400.0)
    assert thesis_with(terminate="extreme", extreme_mgdl=(30, 500)).reward.termination_range_mgdl == (30.0, 500.0)


# --- the rules on the simulated patient ----------------------------------------------------


def recording_registry():
    """The built-in rewards, each also keeping the CGM readings it was given."""
    seen: list[np.ndarray] = []
    registry = RewardRegistry()
    for name, fn in (("gaussian", gaussian_reward), ("gaussian-safe", gaussian_safe_reward)):
        def recorder(cgm, settings, fn=fn):
            seen.append(np.array(cgm, copy=True))
            return fn(cgm, settings)
        registry.register(name, recorder, "recording")
    return registry, seen


def episode(scenario: Scenario, action: int, mode: str = "train", seed: int = 0):
    """One episode of a T1DEnv: (last CGM reading of each step, rewards, (terminated, truncated))."""
    registry, seen = recording_registry()
    env = T1DEnv(scenario, mode=mode, rewards=registry)
    env.reset(seed=seed)
    rewards, flags = [], []
    for _ in range(100):
        _, reward, terminated, truncated, _ = env.step(action)
        rewards.append(reward)
        flags.append((terminated, truncated))
        if terminated or truncated:
            break
    readings = np.concatenate(seen)
    return readings[:, -1], np.array(rewards), flags, readings


def first_outside(last: np.ndarray, low: float, high: float) -> int:
    return int(np.flatnonzero((last < low) | (last > high))[0])


def test_out_of_range_ends_at_the_first_reading_above_180():
    last, rewards, flags, _ = episode(thesis_with(terminate="out_of_range"), action=0)  # no basal: glucose climbs
    end = len(flags) - 1
    assert flags[-1] == (True, False) and all(f == (False, False) for f in flags[:-1])
    assert end == first_outside(last, 70, 180) and last[end] > 180
    assert rewards[-1] == -1000.0 and np.all(rewards[:-1] > 0)


def test_extreme_runs_past_the_range_and_ends_above_400():
    last, rewards, flags, _ = episode(thesis_with(terminate="extreme"), action=0)
    end = len(flags) - 1
    assert flags[-1] == (True, False) and all(f == (False, False) for f in flags[:-1])
    assert end == first_outside(last, 40, 400) and last[end] > 400
    assert first_outside(last, 70, 180) < end - 5  # out_of_range would have ended it long before
    # penalised outside [70, 180] (the penalty does not depend on the mode), but not ended there
    outside = (last < 70) | (last > 180)
    assert outside[:end].sum() > 5
    np.testing.assert_array_equal(rewards[outside], -1000.0)
    assert np.all(rewards[~outside] > 0)


def test_extreme_ends_below_40_under_too_much_insulin():
    last, _, flags, _ = episode(thesis_with(terminate="extreme"), action=2)  # 3 b*
    end = len(flags) - 1
    assert flags[-1] == (True, False)
    assert end == first_outside(last, 40, 400) and last[end] < 40
    assert first_outside(last, 70, 180) < end


@pytest.mark.parametrize("action", [0, 2])
def test_never_runs_the_whole_episode_in_training(action):
    last, rewards, flags, _ = episode(thesis_with(terminate="never"), action=action)
    assert len(flags) == 72 and flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])
    outside = (last < 70) | (last > 180)
    assert ((last < 40) | (last > 400)).any()  # far outside, and still not terminated
    np.testing.assert_array_equal(rewards[outside], -1000.0)


@pytest.mark.parametrize("terminate", ["out_of_range", "extreme"])
def test_evaluation_runs_the_whole_episode_on_the_patient(terminate):
    last, rewards, flags, _ = episode(thesis_with(terminate=terminate), action=0, mode="eval")
    assert len(flags) == 72 and flags[-1] == (False, True) and not any(t for t, _ in flags)
    assert (last > 400).any()


def first_episode_lengths(scenario: Scenario, n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Steps of each patient's first training episode under b*, and whether it terminated."""
    env = T1DVectorEnv(n, scenario=scenario, mode="train")
    env.reset(seed=0)
    length = np.zeros(n, dtype=np.int64)
    ended = np.zeros(n, dtype=bool)
    terminated_first = np.zeros(n, dtype=bool)
    b_star_action = np.full(n, scenario.control.actions.index(1), dtype=np.int64)
    for _ in range(scenario.n_steps):
        _, _, terminated, truncated, _ = env.step(b_star_action)
        length[~ended] += 1
        terminated_first |= terminated & ~ended
        ended |= terminated | truncated
    assert ended.all()
    return length, terminated_first


def test_a_basal_training_episode_runs_past_20_steps_under_extreme():
    length, terminated = first_episode_lengths(thesis_with(terminate="extreme"))
    assert np.all(length > 20)
    assert np.all(length == 72) and not terminated.any()  # the whole 36 h, truncated by the time limit


def test_under_the_studys_text_a_basal_training_episode_ends_much_sooner():
    s = thesis_with(terminate="out_of_range", penalty=-1000.0)
    assert s.reward == THESIS.reward
    length, terminated = first_episode_lengths(s)
    assert terminated.all()
    assert np.all(length < 36)  # within the first 18 h (SPEC §3 measured 5-27 steps)
    assert length.min() <= 20


# --- gaussian-safe -------------------------------------------------------------------------


def test_gaussian_safe_on_hand_built_readings():
    settings = thesis_with(kind="gaussian-safe").reward
    g60 = math.exp(-0.5 * (48 / 30) ** 2)
    g50 = math.exp(-0.5 * (58 / 30) ** 2)
    g54 = math.exp(-0.5 * (54 / 30) ** 2)
    g70 = math.exp(-0.5 * (38 / 30) ** 2)
    cases = [
        ([108.0] * 30, 1.0),
        ([108.0] * 29 + [60.0], (29 + g60 - 1) / 30),
        ([108.0] * 29 + [50.0], (29 + g50 - 6) / 30),
        ([108.0] * 28 + [60.0, 50.0], (28 + g60 - 1 + g50 - 6) / 30),
        ([50.0] * 30, g50 - 6),
        ([70.0] * 30, g70),  # 70 is not below 70
        ([54.0] * 30, g54 - 1),  # 54 is below 70 but not below 54
        ([138.0] * 30, math.exp(-0.5)),  # highs cost only the Gaussian
    ]
    cgm = np.array([row for row, _ in cases])
    np.testing.assert_allclose(gaussian_safe_reward(cgm, settings), [value for _, value in cases], rtol=1e-12)
    assert builtin_rewards().get("gaussian-safe") is gaussian_safe_reward


def test_gaussian_safe_lies_in_its_declared_bounds():
    rewards = builtin_rewards()
    assert rewards.bounds("gaussian-safe") == (-6.0, 1.0)
    assert rewards.bounds("gaussian") == (0.0, 1.0)
    assert rewards.bounds("risk") is None
    assert rewards.spec("gaussian-safe").bounds == (-6.0, 1.0)
    settings = thesis_with(kind="gaussian-safe").reward
    cgm = np.random.default_rng(0).uniform(10, 600, (2000, 30))
    cgm[:5] = [[10.0] * 30, [600.0] * 30, [108.0] * 30, [53.9] * 30, [69.9] * 30]
    values = gaussian_safe_reward(cgm, settings)
    assert values.min() >= -6.0 and values.max() <= 1.0
    assert values[0] == pytest.approx(math.exp(-0.5 * (98 / 30) ** 2) - 6.0, rel=1e-12) and values[2] == 1.0
    assert values[0] < -5.99  # the lower bound is reached in the limit


def test_gaussian_safe_in_the_env_is_the_per_minute_formula():
    """3 b* with no penalty and no termination: glucose goes low, and every step's reward is
    the per-minute formula computed here, averaged over the readings the env saw."""
    s = thesis_with(kind="gaussian-safe", penalty=None, terminate="never")
    _, rewards, flags, readings = episode(s, action=2)
    assert len(flags) == 72 and readings.shape == (72, 30)
    per_minute = gaussian_per_minute(readings) - 1.0 * (readings < 70) - 5.0 * (readings < 54)
    np.testing.assert_allclose(rewards, per_minute.mean(axis=1), rtol=1e-12, atol=1e-12)
    assert rewards.min() < -5 and rewards.min() >= -6 and rewards.max() <= 1  # deep lows cost the most


def test_registering_bounds():
    registry = RewardRegistry()
    registry.register("r", gaussian_reward, bounds=(-2, 3))
    assert registry.bounds("r") == (-2.0, 3.0)
    registry.register("unbounded", gaussian_reward)
    assert registry.bounds("unbounded") is None
    for bad in [(1.0, 0.0), (0.0, math.inf), (math.nan, 1.0)]:
        with pytest.raises(ValueError, match="bounds"):
            registry.register("bad", gaussian_reward, bounds=bad)
    with pytest.raises(InputError, match="unknown reward"):
        registry.bounds("missing")


# --- round 1's boolean terminate ---------------------------------------------------------


def thesis_file(path: Path, **reward) -> Path:
    data = THESIS.model_dump(mode="json")
    data["reward"].update(reward)
    path.write_text(yaml.safe_dump(data), encoding="utf-8")
    return path


@pytest.mark.parametrize(("value", "mode"), [(True, "out_of_range"), (False, "never")])
def test_a_boolean_terminate_loads_with_one_deprecation_warning(tmp_path, value, mode):
    path = thesis_file(tmp_path / "old.yaml", terminate=value)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        s = load_scenario(path)
    assert s.reward.terminate == mode
    assert len(caught) == 1, [str(w.message) for w in caught]
    [warning] = caught
    assert issubclass(warning.category, ScenarioDeprecationWarning)
    message = str(warning.message)
    assert "\n" not in message
    assert "reward.terminate" in message and f"terminate: {mode}" in message


def test_a_mode_name_loads_without_warnings(tmp_path):
    path = thesis_file(tmp_path / "new.yaml", terminate="extreme")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert load_scenario(path).reward.terminate == "extreme"


def apsim_script() -> str:
    return str(Path(sys.executable).with_name("apsim"))


def test_validate_prints_one_note_for_a_boolean_terminate(tmp_path):
    thesis_file(tmp_path / "old.yaml", terminate=True)
    env = {k: v for k, v in os.environ.items() if k != "APSIM_DEBUG"}
    env[AUTOLOAD_ENV] = "1"
    result = subprocess.run([apsim_script(), "scenario", "validate", "old.yaml"], cwd=tmp_path, env=env,
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert len(result.stdout.splitlines()) == 1 and "valid scenario" in result.stdout
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("note: reward.terminate: true is deprecated") and "out_of_range" in lines[0]
    assert "Traceback" not in result.stderr and "Warning" not in result.stderr


@pytest.mark.parametrize(
    ("section", "key", "value", "field"),
    [
        ("reward", "terminate", "sometimes", "reward.terminate"),
        ("reward", "extreme_mgdl", [400, 40], "reward.extreme_mgdl"),
        ("reward", "penalty", "abc", "reward.penalty"),
        ("observe", "extras", ["foo"], "control.observe.extras"),
        ("observe", "extras", ["iob", "iob"], "control.observe.extras"),
        ("observe", "iob_duration_min", 10, "control.observe.iob_duration_min"),
    ],
)
def test_validate_rejects_bad_values_with_one_line(tmp_path, section, key, value, field):
    data = THESIS.model_dump(mode="json")
    (data["control"]["observe"] if section == "observe" else data[section])[key] = value
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(data), encoding="utf-8")
    code, out, err = run_apsim("scenario", "validate", tmp_path / "bad.yaml")
    assert code == 2, (out, err)
    assert out == "" and "Traceback" not in err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith(f"• {field}")


def test_validate_accepts_penalty_null_and_every_mode(tmp_path):
    for mode in ("never", "out_of_range", "extreme"):
        thesis_file(tmp_path / f"{mode}.yaml", terminate=mode, penalty=None)
        code, out, err = run_apsim("scenario", "validate", tmp_path / f"{mode}.yaml")
        assert code == 0 and err == "", err
        assert "valid scenario" in out
        assert load_scenario(tmp_path / f"{mode}.yaml").reward.penalty is None


# --- C51's support from the reward -------------------------------------------------------


def test_support_of_the_studys_text():
    assert support_bounds(THESIS.reward, (0.0, 1.0), GAMMA) == pytest.approx((-1000.0, 100.0))


def test_support_of_gaussian_safe_without_penalty():
    reward = thesis_with(kind="gaussian-safe", penalty=None).reward
    assert support_bounds(reward, (-6.0, 1.0), GAMMA) == pytest.approx((-600.0, 100.0))
    # a different discount scales both ends
    assert support_bounds(reward, (-6.0, 1.0), 0.9) == pytest.approx((-60.0, 10.0))


@pytest.mark.parametrize("terminate", ["never", "extreme"])
def test_a_penalty_that_does_not_end_the_episode_widens_the_step_range(terminate):
    # every step can be penalised, so the penalty enters one step's range: -1000/(1 - γ)
    reward = thesis_with(terminate=terminate).reward
    assert support_bounds(reward, (0.0, 1.0), GAMMA) == pytest.approx((-100_000.0, 100.0))
    reward = thesis_with(terminate=terminate, penalty=5.0).reward
    assert support_bounds(reward, (0.0, 1.0), GAMMA) == pytest.approx((0.0, 500.0))


def test_a_terminating_penalty_adds_once():
    reward = thesis_with(kind="gaussian-safe").reward  # -1000, out_of_range
    assert support_bounds(reward, (-6.0, 1.0), GAMMA) == pytest.approx((-1600.0, 100.0))


def test_an_unbounded_reward_needs_explicit_support():
    risk = thesis_with(kind="risk").reward
    with pytest.raises(InputError) as info:
        support_bounds(risk, builtin_rewards().bounds("risk"), GAMMA)
    message = str(info.value)
    assert "risk" in message and "v_min" in message and "v_max" in message and "\n" not in message
    config = PRESETS["categorical"].make_config()
    with pytest.raises(InputError, match="v_min"):
        resolve_support(config, risk, None)
    with pytest.raises(InputError, match="v_min"):
        algorithm.DQNPolicy(config, thesis_with(kind="risk"))
    explicit = PRESETS["categorical"].make_config(v_min=-50.0, v_max=20.0)
    assert resolve_support(explicit, risk, None) == explicit


def test_resolve_support_fills_only_missing_ends():
    config = PRESETS["categorical"].make_config(v_min=-50.0)
    resolved = resolve_support(config, THESIS.reward, (0.0, 1.0))
    assert (resolved.v_min, resolved.v_max) == (-50.0, pytest.approx(100.0))
    assert config.v_max is None  # the input config is not changed
    resolved = resolve_support(PRESETS["categorical"].make_config(), THESIS.reward, (0.0, 1.0))
    assert (resolved.v_min, resolved.v_max) == pytest.approx((-1000.0, 100.0))
    with pytest.raises(InputError, match="below"):
        resolve_support(PRESETS["categorical"].make_config(v_min=200.0), THESIS.reward, (0.0, 1.0))
    # a non-distributional config has no support
    dqn = DQNFamilyConfig()
    assert resolve_support(dqn, thesis_with(kind="risk").reward, None) == dqn


@pytest.mark.parametrize(
    ("scenario", "low", "high"),
    [
        (thesis_with(kind="gaussian-safe", penalty=None), -600.0, 100.0),
        (THESIS, -1000.0, 100.0),
    ],
)
def test_a_categorical_policy_gets_the_derived_support(scenario, low, high):
    policy = algorithm.DQNPolicy(PRESETS["categorical"].make_config(), scenario)
    support = policy.network.support
    assert support.numel() == 51
    assert float(support[0]) == pytest.approx(low) and float(support[-1]) == pytest.approx(high)
    assert (policy.network_config.v_min, policy.network_config.v_max) == pytest.approx((low, high))
    assert policy.config.v_min is None  # the preset's config keeps "derive"


# --- PER weights: normalised by the batch maximum -----------------------------------------


def filled_buffer(errors: np.ndarray, eps: float, seed: int = 0) -> PrioritizedReplayBuffer:
    n = errors.size
    buf = PrioritizedReplayBuffer(n, 2, np.random.default_rng(seed), alpha=0.6, eps=eps)
    ids = np.arange(n)
    buf.add(Transitions(obs=np.zeros((n, 2), np.float32), action=ids % 3, reward=ids.astype(np.float32),
                        next_obs=np.zeros((n, 2), np.float32), discount=np.full(n, 0.99, np.float32)))
    buf.update_priorities(ids, errors)
    return buf


def test_per_weights_batch_maximum_is_one():
    # very uneven priorities: |δ| log-uniform over 1e-2 .. 1e3, and a few transitions at δ = 0
    rng = np.random.default_rng(1)
    errors = 10.0 ** rng.uniform(-2, 3, 2000)
    errors[:5] = 0.0
    buf = filled_buffer(errors, eps=DQNFamilyConfig().per_eps)
    for beta in (0.4, 0.7, 1.0):
        for _ in range(5):
            idx, _, weights = buf.sample(128, beta=beta)
            assert weights.dtype == np.float32
            assert weights.max() == 1.0
            assert np.all(weights <= 1.0)
            # w_i ∝ P(i)^-β within the batch
            p_alpha = buf.tree[idx]
            expected = (p_alpha / p_alpha.min()) ** -beta
            np.testing.assert_allclose(weights, expected, rtol=1e-5)
        if beta == 0.4:
            assert weights.min() > 1e-2  # the annealing start keeps every gradient alive


def test_per_weights_do_not_collapse_when_the_rarest_transition_is_not_sampled():
    # round 1 divided by the weight of the globally rarest transition: with ε = 1e-6 and one
    # δ = 0, every weight of a batch without it was ~1e-3 or less.
    errors = np.full(1000, 1.0)
    errors[0] = 0.0
    buf = filled_buffer(errors, eps=1e-6)
    idx, _, weights = buf.sample(64, beta=0.4)
    assert 0 not in idx
    np.testing.assert_array_equal(weights, 1.0)
