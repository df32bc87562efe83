"""DQNAgent: ε schedule, double-Q targets, acting, target copies and resumable state."""

import copy
import io
import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from torch import nn
from torch.nn import functional as F

from apsim.agents.dqn import DQNAgent, beta_schedule, epsilon_schedule
from apsim.agents.noisy import load_noise_state, noise_state
from apsim.agents.presets import PRESETS
from apsim.agents.replay import Transitions

SMALL = {"batch_size": 16, "buffer_size": 256, "learning_starts": 16, "target_update_interval": 10,
         "v_min": -600.0, "v_max": 100.0}  # C51 support: explicit, as no scenario is at hand


def random_transitions(k, obs_dim, n_actions, seed=0):
    rng = np.random.default_rng(seed)
    return Transitions(
        obs=rng.normal(size=(k, obs_dim)).astype(np.float32),
        action=rng.integers(0, n_actions, k),
        reward=rng.normal(size=k).astype(np.float32),
        next_obs=rng.normal(size=(k, obs_dim)).astype(np.float32),
        discount=np.where(rng.random(k) < 0.2, 0.0, 0.99).astype(np.float32),
    )


def make_agent(name, seed=0, obs_dim=5, n_actions=3, total_steps=1000, **overrides):
    cfg = PRESETS[name].make_config(**{**SMALL, **overrides})
    return DQNAgent(obs_dim, n_actions, cfg, seed=seed, total_steps=total_steps)


def save_load(obj):
    f = io.BytesIO()
    torch.save(obj, f)
    f.seek(0)
    return torch.load(f, weights_only=True)


def assert_same_tensors(a: dict, b: dict):
    assert a.keys() == b.keys()
    for key in a:
        assert torch.equal(a[key], b[key]), key


# ---------------------------------------------------------------- schedules
def test_epsilon_schedule_values():
    assert epsilon_schedule(0, 1.0, 0.01, 30_000) == 1.0
    assert epsilon_schedule(30_000, 1.0, 0.01, 30_000) == pytest.approx(0.01 + 0.99 / math.e)
    assert epsilon_schedule(1e7, 1.0, 0.01, 30_000) == pytest.approx(0.01)


def test_agent_epsilon_follows_its_env_step_clock_and_is_zero_when_noisy():
    agent = make_agent("dqn", eps_decay=100)
    assert agent.epsilon == 1.0
    agent.observe(random_transitions(3, 5, 3), env_steps=100)
    assert agent.env_steps == 100
    assert agent.epsilon == pytest.approx(0.01 + 0.99 / math.e)
    agent.observe(random_transitions(2, 5, 3))  # defaults to one step per transition
    assert agent.env_steps == 102
    assert make_agent("noisy").epsilon == 0.0


def test_beta_is_annealed_linearly_over_the_budget():
    assert beta_schedule(0, 100, 0.4, 1.0) == 0.4
    assert beta_schedule(50, 100, 0.4, 1.0) == pytest.approx(0.7)
    assert beta_schedule(500, 100, 0.4, 1.0) == 1.0
    agent = make_agent("per", total_steps=200)
    agent.observe(random_transitions(4, 5, 3), env_steps=100)
    assert agent.beta == pytest.approx(0.7)


# ---------------------------------------------------------------- double-Q targets
class TableQ(nn.Module):
    """A stub network whose outputs are looked up by the index in obs[:, 0]."""

    def __init__(self, q=None, probs=None, support=None):
        super().__init__()
        self.q, self.p, self.support = q, probs, support

    def q_values(self, obs):
        if self.q is not None:
            return self.q[obs[:, 0].long()]
        return (self.probs(obs) * self.support).sum(-1)

    def probs(self, obs):
        return self.p[obs[:, 0].long()]


def test_double_q_target_uses_online_selection_and_target_evaluation():
    online = torch.tensor([[1.0, 5.0, 2.0], [0.0, 0.0, 9.0]])  # argmax 1, 2
    target = torch.tensor([[10.0, 3.0, 4.0], [7.0, 1.0, -2.0]])  # argmax 0, 0
    reward, discount = torch.tensor([1.0, 0.0]), torch.tensor([0.5, 1.0])
    next_obs = torch.tensor([[0.0], [1.0]])
    expected = {"ddqn": [1 + 0.5 * 3.0, -2.0], "dqn": [1 + 0.5 * 10.0, 7.0]}
    for name, values in expected.items():
        agent = make_agent(name, obs_dim=1)
        agent.online, agent.target = TableQ(online), TableQ(target)
        with torch.no_grad():
            y = agent.td_target(reward, next_obs, discount)
        torch.testing.assert_close(y, torch.tensor(values))


def test_double_q_selection_in_the_categorical_target():
    support = torch.tensor([-1.0, 0.0, 1.0])
    target_probs = torch.tensor([[[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]])  # target argmax: 0
    online_q = torch.tensor([[0.0, 5.0, 0.0]])  # online argmax: 1
    for double, expected in [(True, [1.0, 0.0, 0.0]), (False, [0.0, 0.0, 1.0])]:
        agent = make_agent("categorical", obs_dim=1, atoms=3, v_min=-1.0, v_max=1.0, double=double)
        agent.online = TableQ(q=online_q)
        agent.target = TableQ(probs=target_probs, support=support)
        with torch.no_grad():
            m = agent.td_target(torch.tensor([0.0]), torch.tensor([[0.0]]), torch.tensor([1.0]))
        torch.testing.assert_close(m, torch.tensor([expected]))


# ---------------------------------------------------------------- acting
@pytest.mark.parametrize("name", ["dqn", "noisy", "rainbow"])
def test_greedy_actions_use_mean_weights(name):
    agent = make_agent(name)
    obs = np.random.default_rng(0).normal(size=(32, 5))
    greedy = agent.act(obs, explore=False)
    assert greedy.dtype == np.int64 and greedy.shape == (32,)
    np.testing.assert_array_equal(greedy, agent.greedy_q(obs).argmax(1))
    agent.online.reset_noise(torch.Generator().manual_seed(9))
    np.testing.assert_array_equal(agent.act(obs, explore=False), greedy)
    assert agent.online.training  # the mode is restored


def test_noisy_exploration_follows_the_network_noise():
    agent = make_agent("noisy")
    obs = np.random.default_rng(0).normal(size=(256, 5))
    noisy_q = agent.greedy_q(obs, noise=True)
    assert not np.allclose(noisy_q, agent.greedy_q(obs))
    np.testing.assert_array_equal(agent.act(obs, explore=True), noisy_q.argmax(1))


def test_epsilon_greedy_exploration():
    obs = np.zeros((3000, 5))
    uniform = make_agent("dqn", eps_start=1.0, eps_final=1.0).act(obs, explore=True)
    np.testing.assert_allclose(np.bincount(uniform, minlength=3) / 3000, 1 / 3, atol=0.04)
    agent = make_agent("dqn", eps_start=0.0, eps_final=0.0)
    np.testing.assert_array_equal(agent.act(obs, explore=True), agent.act(obs, explore=False))


# ---------------------------------------------------------------- learning step
def repeated_transition(k, obs_dim=5, action=1, reward=3.0, discount=0.9, seed=0):
    """k copies of one transition, so that every minibatch is the same whatever is sampled."""
    rng = np.random.default_rng(seed)
    obs, next_obs = rng.normal(size=(2, 1, obs_dim)).astype(np.float32)
    return Transitions(
        obs=np.repeat(obs, k, axis=0),
        action=np.full(k, action, np.int64),
        reward=np.full(k, reward, np.float32),
        next_obs=np.repeat(next_obs, k, axis=0),
        discount=np.full(k, discount, np.float32),
    )


@pytest.mark.parametrize("name", list(PRESETS))
def test_one_update_moves_q_toward_the_td_target(name):
    agent = make_agent(name)
    batch = repeated_transition(64)
    agent.observe(batch)
    obs, action = torch.from_numpy(batch.obs[:1]), int(batch.action[0])
    with torch.no_grad():
        target = agent.td_target(*(torch.from_numpy(x[:1]) for x in (batch.reward, batch.next_obs, batch.discount)))
    noise = noise_state(agent.online)

    def distance():
        """|y − Q(s, a)|, or for C51 the cross-entropy to the projected target m."""
        with torch.no_grad():
            out = agent.online(obs)[0, action]
            if agent.config.distributional:
                return float(-(target[0] * F.log_softmax(out, dim=-1)).sum())
            return float((target[0] - out).abs())

    before = distance()
    info = agent.update()
    load_noise_state(agent.online, noise)  # judge the network the loss saw, not its fresh noise
    assert distance() < before
    assert agent.updates == 1
    expected_loss = before if agent.config.distributional else before**2  # all weights are 1 here
    assert info["loss"] == pytest.approx(expected_loss, rel=1e-5)
    if agent.config.prioritized:  # the sampled slots now hold p = |δ| + ε (or the C51 loss), ^α
        cfg = agent.config
        leaves = agent.buffer.tree[np.arange(64)]
        updated = (before + cfg.per_eps) ** cfg.per_alpha
        assert np.all(np.isclose(leaves, updated, rtol=1e-5) | (leaves == 1.0))
        assert np.any(np.isclose(leaves, updated, rtol=1e-5))


def test_prioritized_loss_is_weighted_by_the_importance_weights():
    agent = make_agent("per")
    batch = repeated_transition(64)  # equal losses, unequal priorities
    agent.observe(batch)
    agent.buffer.update_priorities(np.arange(64), np.linspace(0.1, 5.0, 64))
    obs, action = torch.from_numpy(batch.obs[:1]), int(batch.action[0])
    with torch.no_grad():
        target = agent.td_target(*(torch.from_numpy(x[:1]) for x in (batch.reward, batch.next_obs, batch.discount)))
        error = float(target[0] - agent.online(obs)[0, action])
    rng_state = copy.deepcopy(agent.rng.bit_generator.state)
    _, _, weights = agent.buffer.sample(agent.config.batch_size, agent.beta)
    agent.rng.bit_generator.state = rng_state  # the update draws this same minibatch
    assert weights.min() < 0.9 and weights.max() == 1.0  # unequal, normalised by the batch maximum
    assert agent.update()["loss"] == pytest.approx(weights.mean() * error**2, rel=1e-5)


@pytest.mark.parametrize("loss, error", [("mse", 3.0), ("huber", 3.0), ("huber", -2.0), ("huber", 0.5)])
def test_loss_option_sets_the_gradient_of_the_td_error(loss, error):
    """∂L/∂Q(s, a) = 2(Q − y) for MSE; for Huber (δ = 1) clip(Q − y, −1, 1), so the
    gradient of a TD error beyond δ is the MSE one scaled down by 2|y − Q|."""
    agent = make_agent("dqn", loss=loss, grad_clip_norm=None)
    batch = repeated_transition(64, discount=0.0)  # terminal: y = r
    obs, action = torch.from_numpy(batch.obs[:1]), int(batch.action[0])
    net = copy.deepcopy(agent.online)
    q = net(obs)[0, action]
    q.backward()
    grad_q = [p.grad.clone() for p in net.parameters()]  # ∇_θ Q(s, a)
    agent.observe(replace(batch, reward=np.full(64, float(q.detach()) + error, np.float32)))  # y − Q = error

    info = agent.update()
    slope = 2 * -error if loss == "mse" else float(np.clip(-error, -1.0, 1.0))
    for param, grad in zip(agent.online.parameters(), grad_q, strict=True):
        torch.testing.assert_close(param.grad, slope * grad)
    if loss == "mse":
        expected = error**2
    else:
        expected = 0.5 * error**2 if abs(error) <= 1 else abs(error) - 0.5
    assert info["loss"] == pytest.approx(expected, rel=1e-5)


def test_learning_starts_after_one_batch_by_default():
    agent = make_agent("dqn", learning_starts=None, batch_size=32)
    agent.observe(random_transitions(31, 5, 3))
    assert not agent.ready
    agent.observe(random_transitions(1, 5, 3))
    assert agent.ready


def test_target_is_hard_copied_every_interval_of_env_steps():
    agent = make_agent("dqn", target_update_interval=10)
    agent.observe(random_transitions(64, 5, 3), env_steps=4)

    def same():
        return all(torch.equal(a, b) for a, b in zip(agent.online.parameters(), agent.target.parameters(), strict=True))

    assert same()
    for _ in range(5):
        agent.update()  # env step 4: no copy yet
    assert not same()
    agent.observe(random_transitions(1, 5, 3), env_steps=6)  # env step 10
    agent.update()
    assert same()
    agent.observe(random_transitions(1, 5, 3), env_steps=5)  # env step 15
    agent.update()
    assert not same()


# ---------------------------------------------------------------- state
@pytest.mark.parametrize("name", list(PRESETS))
def test_full_state_survives_a_weights_only_round_trip(name):
    a = make_agent(name, seed=1)
    a.observe(random_transitions(100, 5, 3, seed=1))
    for _ in range(3):
        a.update()
    a.act(np.zeros((4, 5)))
    state = save_load(a.state_dict())
    b = make_agent(name, seed=2)  # a different seed: everything must come from the state
    b.load_state_dict(state)
    obs = np.random.default_rng(3).normal(size=(8, 5))
    for agent in (a, b):
        agent.observe(random_transitions(20, 5, 3, seed=4))
        agent.losses = [agent.update()["loss"] for _ in range(4)]
        agent.actions = agent.act(obs, explore=True)
    assert a.losses == b.losses
    np.testing.assert_array_equal(a.actions, b.actions)
    assert_same_tensors(a.policy_state_dict(), b.policy_state_dict())
    assert_same_tensors(dict(a.target.state_dict()), dict(b.target.state_dict()))
    assert (a.env_steps, a.updates) == (b.env_steps, b.updates)


def test_state_dict_is_a_snapshot_not_a_view():
    agent = make_agent("per")
    agent.observe(random_transitions(64, 5, 3))
    state = agent.state_dict()
    saved = {k: v.clone() for k, v in state["online"].items()}
    saved_tree = state["buffer"]["tree"]["sums"].clone()
    agent.update()
    assert_same_tensors(state["online"], saved)
    assert torch.equal(state["buffer"]["tree"]["sums"], saved_tree)


def test_state_of_a_different_config_is_refused():
    state = make_agent("dqn").state_dict()
    with pytest.raises(ValueError):
        make_agent("ddqn").load_state_dict(state)


def test_policy_state_dict_holds_only_the_online_network():
    a = make_agent("rainbow", obs_dim=5)
    a.observe(random_transitions(64, 5, 3))
    a.update()
    policy = save_load(a.policy_state_dict())
    assert all(isinstance(v, torch.Tensor) for v in policy.values())
    assert {"obs_shift", "obs_scale", "support"} <= set(policy)
    b = make_agent("rainbow", seed=5)
    b.load_policy_state_dict(policy)
    obs = np.random.default_rng(0).normal(size=(6, 5))
    np.testing.assert_array_equal(a.greedy_q(obs), b.greedy_q(obs))


def test_agent_never_touches_the_global_rngs():
    torch_state, numpy_state = torch.random.get_rng_state(), np.random.get_state()
    for name in ("dqn", "rainbow"):
        agent = make_agent(name)
        agent.observe(random_transitions(64, 5, 3))
        agent.act(np.zeros((2, 5)))
        agent.update()
    assert torch.equal(torch.random.get_rng_state(), torch_state)
    assert np.array_equal(np.random.get_state()[1], numpy_state[1])


def test_same_seed_same_agent():
    a, b = make_agent("rainbow", seed=3), make_agent("rainbow", seed=3)
    assert_same_tensors(a.policy_state_dict(), b.policy_state_dict())
    c = make_agent("rainbow", seed=4)
    assert not torch.equal(a.policy_state_dict()["trunk.0.weight"], c.policy_state_dict()["trunk.0.weight"])
