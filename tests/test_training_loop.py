"""The training loop: truncation bootstrapping, loop counters and callbacks, seeded
determinism, and exact resumption from a weights-only checkpoint.

Learning itself is tested on a chain with known values in ``test_learning_chain.py``."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode

from apsim.agents.dqn import DQNAgent
from apsim.agents.loop import CURVE_COLUMNS, configure_torch, final_observations, train
from apsim.agents.presets import PRESETS


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    configure_torch(1)


# ---------------------------------------------------------------- test environments
class EndlessReward(gym.Env):
    """A single state and a single action with reward 1, forever (cut by a TimeLimit)."""

    observation_space = gym.spaces.Box(0.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Discrete(1)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.ones(1, np.float32), {}

    def step(self, action):
        return np.ones(1, np.float32), 1.0, False, False, {}


def sync_vector_env(make, n_envs):
    return gym.vector.SyncVectorEnv([make] * n_envs, autoreset_mode=AutoresetMode.SAME_STEP)


class ContextChainVectorEnv(gym.vector.VectorEnv):
    """A batched env with get_state/set_state: a new random context every step (reward 1
    for the matching action), random terminations and a time limit, so that episodes of
    several envs end at different times in both ways. Final observations come as a 2-D
    array."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs=3, n_contexts=3, horizon=6, p_terminate=0.15):
        self.num_envs, self.n, self.horizon, self.p = num_envs, n_contexts, horizon, p_terminate
        self.single_observation_space = gym.spaces.Box(0.0, 1.0, (n_contexts + 1,), np.float32)
        self.single_action_space = gym.spaces.Discrete(n_contexts)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self.rng = np.random.default_rng()
        self.t = np.zeros(num_envs, np.int64)
        self.ctx = np.zeros(num_envs, np.int64)

    def _obs(self):
        obs = np.zeros((self.num_envs, self.n + 1), np.float32)
        obs[np.arange(self.num_envs), self.ctx] = 1.0
        obs[:, -1] = self.t / self.horizon
        return obs

    def reset(self, *, seed=None, options=None):
        self.rng = np.random.default_rng(seed)
        self.t[:] = 0
        self.ctx = self.rng.integers(0, self.n, self.num_envs)
        return self._obs(), {}

    def step(self, actions):
        reward = (np.asarray(actions) == self.ctx).astype(np.float64)
        self.t += 1
        terminated = self.rng.random(self.num_envs) < self.p
        truncated = (self.t >= self.horizon) & ~terminated
        self.ctx = self.rng.integers(0, self.n, self.num_envs)
        obs = self._obs()
        done = terminated | truncated
        infos = {}
        if done.any():
            infos = {"final_obs": obs.copy(), "_final_obs": done.copy()}
            self.t[done] = 0
            self.ctx[done] = self.rng.integers(0, self.n, int(done.sum()))
            obs = self._obs()
        return obs, reward, terminated, truncated, infos

    def get_state(self):
        return {
            "rng": self.rng.bit_generator.state,
            "t": torch.from_numpy(self.t.copy()),
            "ctx": torch.from_numpy(self.ctx.copy()),
        }

    def set_state(self, state):
        self.rng = np.random.default_rng()
        self.rng.bit_generator.state = state["rng"]
        self.t = state["t"].numpy().copy()
        self.ctx = state["ctx"].numpy().copy()


# ---------------------------------------------------------------- bootstrapping
@pytest.mark.parametrize("n_step", [1, 3])
def test_time_limit_truncation_bootstraps_from_the_final_observation(n_step):
    # reward 1 forever, γ = 0.5: Q = 1/(1 − γ) = 2. Treating the time limit as a terminal
    # would give 1 + γ·(2/3)·Q, i.e. Q = 1.5, for episodes of 3 steps.
    cfg = PRESETS["dqn"].make_config(
        batch_size=32, buffer_size=2000, learning_starts=64, target_update_interval=20, lr=3e-3, gamma=0.5, n_step=n_step
    )
    agent = DQNAgent(obs_dim=1, n_actions=1, config=cfg, seed=0, total_steps=1200)
    env = sync_vector_env(lambda: gym.wrappers.TimeLimit(EndlessReward(), max_episode_steps=3), 2)
    result = train(agent, env, 1200, seed=0)
    assert {row["length"] for row in result.curve} == {3}
    assert agent.greedy_q(np.ones((1, 1), np.float32))[0, 0] == pytest.approx(2.0, abs=0.1)


# ---------------------------------------------------------------- loop mechanics
TINY = {"batch_size": 16, "buffer_size": 300, "learning_starts": 32, "target_update_interval": 20, "eps_decay": 100,
        "v_min": -600.0, "v_max": 100.0}  # C51 support: explicit, no scenario here


def make_run(name, seed=0, n_envs=3, total_steps=240, **overrides):
    cfg = PRESETS[name].make_config(**{**TINY, **overrides})
    return DQNAgent(4, 3, cfg, seed=seed, total_steps=total_steps), ContextChainVectorEnv(n_envs)


def weights(agent):
    return {f"{name}.{k}": v for name in ("online", "target") for k, v in getattr(agent, name).state_dict().items()}


def assert_same_weights(a, b):
    wa, wb = weights(a), weights(b)
    assert wa.keys() == wb.keys()
    for key in wa:
        assert torch.equal(wa[key], wb[key]), key


def test_curve_rows_counters_and_callbacks():
    agent, env = make_run("dqn", updates_per_step=2)
    rows, progress = [], []
    result = train(
        agent, env, 100, seed=1, on_episode=rows.append, progress=lambda *a: progress.append(a), progress_every=30
    )
    assert result.env_steps == 102  # whole vector steps of 3 envs
    assert rows == result.curve and len(rows) == result.episodes > 0
    assert all(tuple(row) == CURVE_COLUMNS for row in rows)
    assert [row["episode"] for row in rows] == list(range(len(rows)))
    assert all(row["step"] % 3 == 0 and 1 <= row["length"] <= 6 for row in rows)
    steps = [row["step"] for row in rows]
    assert steps == sorted(steps)
    assert sum(row["length"] for row in rows) <= result.env_steps
    # 3 envs × 2 updates per env step, from the first vector step with 32 transitions stored
    assert result.updates == agent.updates and result.updates % 6 == 0 and result.updates > 0
    assert [p[0] for p in progress] == [30, 60, 90, 102]
    assert progress[-1][1] == result.episodes
    assert progress[-1][2] == pytest.approx(np.mean([row["return"] for row in rows[-10:]]))


def test_final_observations_from_object_or_2d_arrays():
    next_obs = np.zeros((3, 2))
    mask = np.array([False, True, False])
    as_2d = {"final_obs": np.ones((3, 2)), "_final_obs": mask}
    as_objects = {"final_obs": np.array([None, np.ones(2), None], dtype=object), "_final_obs": mask}
    for infos in (as_2d, as_objects):
        np.testing.assert_array_equal(final_observations(next_obs, infos), [[0, 0], [1, 1], [0, 0]])
    assert final_observations(next_obs, {}) is next_obs


def test_checkpointing_needs_an_env_with_state():
    cfg = PRESETS["dqn"].make_config(**TINY)
    agent = DQNAgent(1, 1, cfg, seed=0, total_steps=10)
    env = sync_vector_env(EndlessReward, 2)  # gymnasium's SyncVectorEnv has no get_state()
    with pytest.raises(TypeError, match="get_state"):
        train(agent, env, 10, checkpoint_every=5, on_checkpoint=lambda s: None)
    with pytest.raises(TypeError, match="set_state"):
        train(agent, env, 10, resume_state={})
    with pytest.raises(ValueError, match="on_checkpoint"):
        train(agent, ContextChainVectorEnv(2), 10, checkpoint_every=5)


@pytest.mark.parametrize("name", ["dqn", "rainbow"])
def test_same_seed_gives_identical_curves_and_weights(name):
    (a, env_a), (b, env_b) = make_run(name), make_run(name)
    result_a = train(a, env_a, 240, seed=7)
    result_b = train(b, env_b, 240, seed=7)
    assert result_a.curve == result_b.curve
    assert_same_weights(a, b)
    c, env_c = make_run(name, seed=1)
    assert train(c, env_c, 240, seed=8).curve != result_a.curve


@pytest.mark.parametrize("name", list(PRESETS))
def test_resumed_run_reproduces_the_uninterrupted_run(name, tmp_path):
    total, half = 240, 120
    agent, env = make_run(name, total_steps=total)
    saved = []

    def save(state):
        path = tmp_path / f"checkpoint-{len(saved)}.pt"
        torch.save(state, path)
        saved.append(path)

    full = train(agent, env, total, seed=3, checkpoint_every=half, on_checkpoint=save)
    assert len(saved) == 2  # at 120 and at 240 env steps

    state = torch.load(saved[0], weights_only=True)
    assert state["loop"]["steps"] == half
    fresh_agent, fresh_env = make_run(name, total_steps=total)
    resumed = train(fresh_agent, fresh_env, total, resume_state=state)
    before = state["loop"]["episodes"]  # the checkpoint counts episodes; the run keeps their rows
    assert before == sum(row["step"] <= half for row in full.curve) and "curve" not in state
    assert resumed.curve == full.curve[before:]
    assert resumed.episodes == full.episodes
    assert resumed.env_steps == full.env_steps and resumed.updates == full.updates
    assert_same_weights(fresh_agent, agent)
    assert fresh_agent.updates == agent.updates
    np.testing.assert_array_equal(fresh_agent.buffer.obs, agent.buffer.obs)
    if agent.config.prioritized:
        np.testing.assert_array_equal(fresh_agent.buffer.tree.sums, agent.buffer.tree.sums)


def test_resuming_mid_n_step_window_keeps_pending_transitions():
    agent, env = make_run("rainbow")
    states = []
    train(agent, env, 30, seed=0, checkpoint_every=30, on_checkpoint=states.append)
    assert states[0]["nstep"]["count"].sum() > 0  # rainbow's 3-step windows were open
    assert math.isfinite(states[0]["loop"]["ep_return"].sum().item())
