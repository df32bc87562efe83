"""Learning with bootstrapping: every TD-target variant on a cyclic chain whose values are
known in closed form.

Each combination of ``double`` × ``n_step`` ∈ {1, 3} × ``distributional`` × ``prioritized``
is trained through :func:`apsim.agents.loop.train` on a chain that never terminates, so every
target bootstraps (through the target network, the n-step discount γⁿ and, for C51, the
projection of the shifted support). The learned Q-values (for C51 the mean Σ_i z_i p_i) must
match the fixed point of the targets within 0.25 (the largest deviation measured with seeds
0 to 3 was 0.11). Seeds are fixed, so the outcome is deterministic.

Two variants leave that fixed point unchanged and so cannot show here: which estimator
double Q-learning evaluates the next action with, and the importance weighting of the PER
loss. ``test_agents_dqn.py`` checks both exactly.
"""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from apsim.agents.config import DQNFamilyConfig
from apsim.agents.dqn import DQNAgent
from apsim.agents.loop import configure_torch, train

#: Rewards R(s, a) of the chain 0 → 1 → 2 → 3 → 0 → … (rows: states, columns: actions).
#: The action sets only the current reward; the better action is worth 0.5 more in each
#: state. State 0 pays most, so that bootstrapping from the wrong state shows (by 0.49 or
#: more), and a 3-step target never bootstraps from the state it starts in.
REWARDS = np.array([[2.0, 1.5], [0.0, 0.5], [0.5, 0.0], [0.0, 0.5]])
N_STATES, N_ACTIONS = REWARDS.shape
GAMMA = 0.8
EPSILON = 0.5  # constant: ε_0 = ε_F, so every action keeps being tried
STEPS = 1300
TOLERANCE = 0.25  # on values of 3.4 to 5.1

CONFIG = {
    "gamma": GAMMA,
    "eps_start": EPSILON,
    "eps_final": EPSILON,
    "hidden_size": 32,
    "hidden_layers": 1,
    "batch_size": 64,
    "buffer_size": 1100,  # forgets the first steps, taken before the greedy policy was optimal
    "learning_starts": 64,
    "target_update_interval": 50,
    "lr": 3e-3,
    "grad_clip_norm": None,  # TD errors here stay small; clipping would only cost time
    "v_min": 0.0,  # rewards lie in [0, 2], so every discounted return in [0, 2/(1 − γ)] = [0, 10]
    "v_max": 10.0,
}


class ChainVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` copies of the chain s → s + 1 (mod 4), observed as one-hot vectors.

    Episodes never end (no terminal, no time limit), so nothing but the bootstrap carries
    value beyond the current reward. Each copy starts in a state drawn from ``seed``.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 4):
        self.num_envs = num_envs
        self.single_observation_space = gym.spaces.Box(0.0, 1.0, (N_STATES,), np.float32)
        self.single_action_space = gym.spaces.Discrete(N_ACTIONS)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self.state = np.zeros(num_envs, np.int64)

    def _obs(self) -> np.ndarray:
        return np.eye(N_STATES, dtype=np.float32)[self.state]

    def reset(self, *, seed=None, options=None):
        self.state = np.random.default_rng(seed).integers(0, N_STATES, self.num_envs)
        return self._obs(), {}

    def step(self, actions):
        reward = REWARDS[self.state, np.asarray(actions)]
        self.state = (self.state + 1) % N_STATES
        never = np.zeros(self.num_envs, bool)
        return self._obs(), reward, never, never.copy(), {}


def behaviour_reward() -> np.ndarray:
    """R̄(s) = (1 − ε)·R*(s) + ε·mean_a R(s, a): the mean reward of the ε-greedy policy
    whose greedy action is the optimal one, R*(s) = max_a R(s, a)."""
    return (1 - EPSILON) * REWARDS.max(axis=1) + EPSILON * REWARDS.mean(axis=1)


def expected_q(n_step: int) -> np.ndarray:
    """The fixed point Q_n(s, a) of the n-step targets, n ∈ {1, 3}.

    The action changes only the current reward, so the optimal action is
    a*(s) = argmax_a R(s, a). Without off-policy correction the n-step target
    R(s, a) + Σ_{j=1}^{n−1} γ^j r_{t+j} + γⁿ max_a' Q(s + n, a') holds the rewards that the
    ε-greedy behaviour collected, of mean R̄ (:func:`behaviour_reward`). Hence

        Q_n(s, a) = R(s, a) + Σ_{j=1}^{n−1} γ^j R̄(s + j) + γⁿ V_n(s + n),
        V_n(s) = Q_n(s, a*(s)) = c_n(s) + γⁿ V_n(s + n),  c_n(s) = R*(s) + Σ_{j=1}^{n−1} γ^j R̄(s + j),

    and, for odd n, s + n visits all four states before it returns to s:

        V_n(s) = Σ_{m=0}^{3} γ^{nm} c_n(s + mn) / (1 − γ^{4n}).

    For n = 1 this is Q* (Bellman optimality); for n = 3 it is lower, since the behaviour
    takes the worse action in a quarter of the steps inside the window.
    """
    best = REWARDS.max(axis=1)
    mean = behaviour_reward()
    states = np.arange(N_STATES)
    c = best + sum(GAMMA**j * mean[(states + j) % N_STATES] for j in range(1, n_step))
    value = sum(GAMMA ** (n_step * m) * c[(states + m * n_step) % N_STATES] for m in range(N_STATES))
    value = value / (1 - GAMMA ** (N_STATES * n_step))
    return value[:, None] - best[:, None] + REWARDS


def test_closed_form_satisfies_the_fixed_point_equations():
    mean = behaviour_reward()
    for n_step in (1, 3):
        q = expected_q(n_step)
        for s in range(N_STATES):
            later = sum(GAMMA**j * mean[(s + j) % N_STATES] for j in range(1, n_step))
            bootstrap = GAMMA**n_step * q[(s + n_step) % N_STATES].max()
            np.testing.assert_allclose(q[s], REWARDS[s] + later + bootstrap)
        np.testing.assert_array_equal(q.argmax(axis=1), REWARDS.argmax(axis=1))
    assert np.abs(expected_q(1) - expected_q(3)).min() > TOLERANCE  # the test tells them apart


COMBINATIONS = list(itertools.product([False, True], [1, 3], [False, True], [False, True]))


def in_default_suite(combo) -> bool:
    """The half of the 2^4 grid with an even number of switches on (double, n = 3, C51,
    PER): every pair of switches still meets in all four settings, in half the time; the
    other half runs with ``-m slow``."""
    double, n_step, distributional, prioritized = combo
    return (double + (n_step == 3) + distributional + prioritized) % 2 == 0


def combination_id(combo) -> str:
    double, n_step, distributional, prioritized = combo
    return "-".join(
        [("double" if double else "max"), f"n{n_step}", ("c51" if distributional else "scalar"),
         ("per" if prioritized else "uniform")]
    )


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    configure_torch(1)


@pytest.mark.parametrize("combo", [pytest.param(c, id=combination_id(c), marks=() if in_default_suite(c) else pytest.mark.slow)
                                   for c in COMBINATIONS])
def test_learned_values_match_the_closed_form(combo):
    double, n_step, distributional, prioritized = combo
    config = DQNFamilyConfig(
        double=double, n_step=n_step, distributional=distributional, prioritized=prioritized, **CONFIG
    )
    agent = DQNAgent(N_STATES, N_ACTIONS, config, seed=0, total_steps=STEPS)
    result = train(agent, ChainVectorEnv(), STEPS, seed=0)
    assert result.episodes == 0

    states = np.eye(N_STATES, dtype=np.float32)
    q = agent.greedy_q(states)
    expected = expected_q(n_step)
    np.testing.assert_allclose(q, expected, atol=TOLERANCE, rtol=0)
    np.testing.assert_array_equal(agent.act(states, explore=False), REWARDS.argmax(axis=1))


@pytest.mark.parametrize("combo", [(False, 1, False, False), (True, 3, True, True)],
                         ids=["max-n1-scalar-uniform", "double-n3-c51-per"])
def test_seeds_trained_together_learn_the_closed_form(combo):
    """What ``apsim train --seeds`` runs: the stacked GroupLearner, two members of different
    seeds in lockstep, each on its own one-env chain, reaches the same fixed point (no
    switch, and every switch at once)."""
    from apsim.agents.group import GroupLearner, train_group

    double, n_step, distributional, prioritized = combo
    config = DQNFamilyConfig(
        double=double, n_step=n_step, distributional=distributional, prioritized=prioritized, **CONFIG
    )
    group = GroupLearner(N_STATES, N_ACTIONS, config, [0, 1], total_steps=STEPS)
    results = train_group(group, [ChainVectorEnv(num_envs=1), ChainVectorEnv(num_envs=1)], STEPS, seeds=[0, 1])
    assert [r.episodes for r in results] == [0, 0] and all(r.updates > 1000 for r in results)

    states = np.broadcast_to(np.eye(N_STATES, dtype=np.float32), (2, N_STATES, N_STATES))
    q = group.greedy_q(states)
    for k in range(2):
        np.testing.assert_allclose(q[k], expected_q(n_step), atol=TOLERANCE, rtol=0, err_msg=f"member {k}")
        np.testing.assert_array_equal(group.member_greedy_actions(k, states[k]), REWARDS.argmax(axis=1))
