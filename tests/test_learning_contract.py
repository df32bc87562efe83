"""Every registered learning algorithm, through the public plugin contract only.

The algorithms come from a plugin manager with entry-point autoloading off: the built-ins,
registered through the same hook as third-party plugins, and never an installed plugin, so
what is installed cannot change this suite. For each of them:

- it learns the optimal action of a contextual bandit that looks like the T1D environment
  (34-value observations, the scenario's discrete actions), driven through
  ``TrainablePolicy.learn(session)`` and judged through ``Policy.act`` in mU/min (a
  contract check kept cheap with small networks; learning with bootstrapping is tested on
  a chain with known values in ``test_learning_chain.py``);
- ``apsim train`` runs it for a few hundred steps on the real environment and
  ``apsim evaluate --run`` evaluates the result.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from apsim.agents.loop import configure_torch
from apsim.agents.presets import PRESETS
from apsim.plugins import collect_algorithms, make_plugin_manager
from apsim.policy import Patients, TrainingSession
from apsim.scenario import load_scenario
from apsim.sim import PatientParameters, optimal_basal
from helpers import run_apsim

REGISTRY = collect_algorithms(make_plugin_manager(autoload=False))
LEARNING = [spec.name for spec in REGISTRY.specs() if spec.kind == "learning"]
SCENARIO = load_scenario("thesis")  # the study's 34-value observation, which the bandit imitates
N_ACTIONS = len(SCENARIO.control.actions)
OBS_DIM = SCENARIO.control.bg_history_min + SCENARIO.control.action_history
B_STAR = float(optimal_basal(PatientParameters.from_weights(SCENARIO.patient.weight_kg))[0])

#: Settings that make a DQN-family agent learn the bandit in a few hundred steps; only the
#: ones an algorithm's config actually has are applied.
FAST = {"batch_size": 32, "buffer_size": 2000, "learning_starts": 64, "target_update_interval": 20,
        "eps_decay": 200, "lr": 3e-3, "hidden_size": 32, "hidden_layers": 2}
STEPS = 600
#: A C51 support matched to the bandit's returns in [−1, 1] (on the T1D env it follows from the reward).
BANDIT_SUPPORT = {"v_min": -2.0, "v_max": 2.0}


def context_observation(context: int) -> np.ndarray:
    """A T1D-shaped observation: CGM readings at 58, 108 or 158 mg/dL, rates at b*."""
    obs = np.empty(OBS_DIM, np.float32)
    obs[: SCENARIO.control.bg_history_min] = 108.0 + 50.0 * (context - 1)
    obs[SCENARIO.control.bg_history_min :] = B_STAR
    return obs


class GlucoseBandit(gym.Env):
    """One-step episodes: the glucose level names the rewarded action (+1, else −1)."""

    observation_space = gym.spaces.Box(0.0, 10_000.0, (OBS_DIM,), np.float32)
    action_space = gym.spaces.Discrete(N_ACTIONS)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.context = int(self.np_random.integers(N_ACTIONS))
        return context_observation(self.context), {}

    def step(self, action):
        reward = 1.0 if int(action) == self.context else -1.0
        return context_observation(self.context), reward, True, False, {}


def fast_config(spec):
    fields = spec.config.model_fields
    values = {k: v for k, v in FAST.items() if k in fields}
    if spec.config().model_dump().get("distributional"):
        values.update(BANDIT_SUPPORT)
    return spec.config.model_validate(values)


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    configure_torch(1)


def test_the_suite_covers_the_built_in_algorithms_only():
    assert LEARNING == list(PRESETS)
    assert {REGISTRY.get(name).package for name in LEARNING} == {"apsim"}


@pytest.mark.parametrize("name", LEARNING)
def test_every_learning_algorithm_learns_a_glucose_bandit_through_the_contract(name):
    spec = REGISTRY.get(name)
    policy = spec.factory(fast_config(spec), SCENARIO, 0)
    curve = []
    session = TrainingSession(
        scenario=SCENARIO,
        total_steps=STEPS,
        seed=0,
        make_env=lambda num_envs=1, action_mode="discrete": gym.vector.SyncVectorEnv(
            [GlucoseBandit] * num_envs, autoreset_mode=AutoresetMode.SAME_STEP
        ),
        record_episode=lambda *row: curve.append(row),
        save_checkpoint=lambda state: None,
        checkpoint_every=None,
    )
    policy.learn(session)
    assert len(curve) == STEPS  # one-step episodes, all recorded

    b_star = np.full(N_ACTIONS, B_STAR)
    params = PatientParameters.from_weights(np.full(N_ACTIONS, SCENARIO.patient.weight_kg))
    policy.reset(Patients(b_star=b_star, params=params, scenario=SCENARIO))
    rates = policy.act(np.stack([context_observation(c) for c in range(N_ACTIONS)]))
    expected = np.asarray(SCENARIO.control.actions) * B_STAR  # context c rewards action c
    np.testing.assert_allclose(rates, expected)


@pytest.mark.parametrize("name", LEARNING)
def test_cli_smoke_run_of_every_learning_algorithm(name, tmp_path):
    run = tmp_path / name
    code, _, err = run_apsim("train", "--algo", name, "--steps", "200", "--out", run, "--checkpoint-every", "100")
    assert code == 0, err
    assert {"config.json", "model.pt", "learning_curve.csv", "learning_curve.png"} <= {p.name for p in run.iterdir()}
    code, _, err = run_apsim("evaluate", "--run", run, "--episodes", "2", "--json")
    assert code == 0, err
    assert (run / "eval-seed1000" / "summary.csv").is_file()
