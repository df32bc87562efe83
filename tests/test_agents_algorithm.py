"""The DQN family behind the policy contract: an acting policy holds its network only, and the
learner is built for the session's budget."""

import numpy as np
import pytest
import torch

from apsim.agents import algorithm
from apsim.agents.dqn import DQNAgent
from apsim.agents.networks import QNetwork
from apsim.agents.presets import PRESETS
from apsim.agents.replay import ReplayBuffer
from apsim.artifacts.checkpoint import save_checkpoint
from apsim.errors import InputError
from apsim.policy import Patients, TrainingSession
from apsim.scenario import load_scenario
from apsim.sim import PatientParameters, optimal_basal

SCENARIO = load_scenario("thesis")  # the study's 34-value observation, built by observations() below
OBS_DIM = SCENARIO.control.bg_history_min + SCENARIO.control.action_history


def make_policy(name="dqn", seed=0, **overrides):
    return algorithm.DQNPolicy(PRESETS[name].make_config(**overrides), SCENARIO, seed)


def observations(n=8, seed=0):
    rng = np.random.default_rng(seed)
    obs = np.empty((n, OBS_DIM), np.float32)
    obs[:, : SCENARIO.control.bg_history_min] = rng.uniform(60, 250, (n, 1))
    obs[:, SCENARIO.control.bg_history_min :] = rng.uniform(0, 30, (n, SCENARIO.control.action_history))
    return obs


def assert_same_state(a: dict, b: dict):
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


def session(total_steps=123):
    return TrainingSession(
        scenario=SCENARIO,
        total_steps=total_steps,
        seed=0,
        make_env=lambda num_envs=1, action_mode="discrete": object(),
        record_episode=lambda *row: None,
        save_checkpoint=lambda state: None,
        checkpoint_every=None,
    )


@pytest.mark.parametrize("name", ["dqn", "rainbow"])
def test_an_acting_policy_holds_a_network_and_no_learner(name):
    policy = make_policy(name)
    assert isinstance(policy.network, QNetwork)
    learner_parts = (DQNAgent, ReplayBuffer, torch.optim.Optimizer)
    assert not any(isinstance(value, learner_parts) for value in vars(policy).values())
    # it is the network a learner with this seed starts from
    assert_same_state(policy.network.state_dict(), policy.learner(10).online.state_dict())


def test_learn_builds_the_learner_for_the_session_budget_and_keeps_its_network(monkeypatch):
    """Alone, a policy trains as a group of one; afterwards it holds the member's network."""
    import apsim.agents.group as group

    trained = []
    monkeypatch.setattr(group, "train_group", lambda learner, envs, steps, **kw: trained.append((learner, steps)))
    policy = make_policy("per")
    policy.learn(session(total_steps=123))
    (learner, steps), = trained
    assert steps == 123 and learner.total_steps == 123 and learner.members == 1  # β over the real budget
    assert_same_state(policy.network.state_dict(), learner.policy_state_dict(0))


def test_save_writes_the_learners_policy_state(tmp_path, monkeypatch):
    import apsim.agents.group as group

    learners = []
    monkeypatch.setattr(group, "train_group", lambda learner, *a, **kw: learners.append(learner))
    policy = make_policy("rainbow")
    policy.learn(session())
    policy.save(tmp_path / "model.pt")
    saved = torch.load(tmp_path / "model.pt", weights_only=True)
    assert_same_state(saved, learners[0].policy_state_dict(0))
    assert {"obs_shift", "obs_scale", "support"} <= set(saved)


@pytest.mark.parametrize("name", ["dqn", "noisy", "categorical"])
def test_load_reads_a_learners_policy_state_and_acts_greedily_on_it(name, tmp_path):
    learner = make_policy(name, seed=3).learner(1000)
    with torch.no_grad():
        for param in learner.online.parameters():
            param.add_(torch.randn(param.shape, generator=torch.Generator().manual_seed(1)) * 0.1)
    save_checkpoint(tmp_path / "model.pt", learner.policy_state_dict())  # what model.pt holds

    policy = make_policy(name, seed=0)
    policy.load(tmp_path / "model.pt")
    assert_same_state(policy.network.state_dict(), learner.policy_state_dict())

    b_star = optimal_basal(PatientParameters.from_weights(np.full(8, SCENARIO.patient.weight_kg)))
    params = PatientParameters.from_weights(np.full(8, SCENARIO.patient.weight_kg))
    policy.reset(Patients(b_star=b_star, params=params, scenario=SCENARIO))
    obs = observations()
    expected = np.asarray(SCENARIO.control.actions)[learner.act(obs, explore=False)] * b_star
    np.testing.assert_array_equal(policy.act(obs), expected)
    policy.network.reset_noise(torch.Generator().manual_seed(5))
    np.testing.assert_array_equal(policy.act(obs), expected)  # mean weights: noise does not matter


def test_a_corrupt_or_mismatched_model_is_a_one_line_input_error(tmp_path):
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint")
    other = tmp_path / "dueling.pt"
    save_checkpoint(other, make_policy("dueling").learner(10).policy_state_dict())
    for path in (corrupt, other):
        with pytest.raises(InputError) as err:
            make_policy("dqn").load(path)
        assert str(path) in str(err.value) and "\n" not in str(err.value)
