"""n-step returns next to terminals and time-limit truncations, several envs."""

import numpy as np
import pytest

from apsim.agents.nstep import NStepAccumulator


def rows(tr):
    """Emitted transitions as sorted (obs, action, reward, next_obs, discount) tuples
    (float32 values rounded to 5 decimals)."""
    out = [
        (round(float(o[0]), 5), int(a), round(float(r), 5), round(float(no[0]), 5), round(float(d), 5))
        for o, a, r, no, d in zip(tr.obs, tr.action, tr.reward, tr.next_obs, tr.discount, strict=True)
    ]
    return sorted(out)


def run_schedule(n, gamma, terminated, truncated):
    """Feed 3 envs for T steps: obs 100e + t, action t, reward 10e + t + 1, next obs + 0.5."""
    steps, n_envs = terminated.shape
    acc = NStepAccumulator(n_envs, n, gamma, obs_dim=1)
    emitted = []
    for t in range(steps):
        e = np.arange(n_envs)
        obs = (100.0 * e + t)[:, None]
        emitted.append(
            rows(
                acc.push(
                    obs=obs,
                    action=np.full(n_envs, t),
                    reward=10.0 * e + t + 1,
                    next_obs=obs + 0.5,
                    terminated=terminated[t],
                    truncated=truncated[t],
                )
            )
        )
    return acc, emitted


def test_three_step_returns_with_a_terminal_and_a_truncation():
    term = np.zeros((5, 3), bool)
    trunc = np.zeros((5, 3), bool)
    term[1, 0] = True  # env 0 terminates after 2 steps
    trunc[3, 1] = True  # env 1 hits its time limit after 4 steps
    acc, out = run_schedule(3, 0.5, term, trunc)
    assert out[0] == []
    # terminal: every pending step flushed, partial returns, no bootstrap
    assert out[1] == [(0.0, 0, 1 + 0.5 * 2, 1.5, 0.0), (1.0, 1, 2.0, 1.5, 0.0)]
    # full windows: 3-step return, bootstrap γ^3 from s_{t+3}
    assert out[2] == [
        (100.0, 0, 11 + 0.5 * 12 + 0.25 * 13, 102.5, 0.125),
        (200.0, 0, 21 + 0.5 * 22 + 0.25 * 23, 202.5, 0.125),
    ]
    # truncation: flush with bootstrap γ^k from the final observation
    assert out[3] == [
        (101.0, 1, 12 + 0.5 * 13 + 0.25 * 14, 103.5, 0.125),
        (102.0, 2, 13 + 0.5 * 14, 103.5, 0.25),
        (103.0, 3, 14.0, 103.5, 0.5),
        (201.0, 1, 22 + 0.5 * 23 + 0.25 * 24, 203.5, 0.125),
    ]
    # env 0's new episode (steps 2, 3, 4) completes its first window
    assert out[4] == [
        (2.0, 2, 3 + 0.5 * 4 + 0.25 * 5, 4.5, 0.125),
        (202.0, 2, 23 + 0.5 * 24 + 0.25 * 25, 204.5, 0.125),
    ]
    assert list(acc.count) == [2, 1, 2] and acc.pending == 5


def test_terminal_and_truncation_on_the_same_step_in_different_envs():
    term = np.zeros((2, 3), bool)
    trunc = np.zeros((2, 3), bool)
    term[1, 0] = True
    trunc[1, 2] = True
    _, out = run_schedule(4, 0.9, term, trunc)
    assert out[1] == [
        (0.0, 0, round(1 + 0.9 * 2, 5), 1.5, 0.0),
        (1.0, 1, 2.0, 1.5, 0.0),
        (200.0, 0, round(21 + 0.9 * 22, 5), 201.5, 0.81),
        (201.0, 1, 22.0, 201.5, 0.9),
    ]


def test_one_step_reduces_to_ordinary_transitions():
    term = np.zeros((3, 3), bool)
    trunc = np.zeros((3, 3), bool)
    term[1, 0] = True
    trunc[2, 1] = True
    acc, out = run_schedule(1, 0.99, term, trunc)
    for t in range(3):
        assert [(o, a, r, no) for o, a, r, no, _ in out[t]] == [
            (100.0 * e + t, t, 10.0 * e + t + 1, 100.0 * e + t + 0.5) for e in range(3)
        ]
    discounts = [[d for *_, d in step] for step in out]
    assert discounts == [[0.99] * 3, [0.0] + [0.99] * 2, [0.99] * 3]
    assert acc.pending == 0


def test_pending_state_round_trip():
    acc = NStepAccumulator(2, 3, 0.5, 1)
    no = np.zeros(2, bool)
    acc.push(np.zeros((2, 1)), np.array([1, 2]), np.array([1.0, 2.0]), np.ones((2, 1)), no, no)
    other = NStepAccumulator(2, 3, 0.5, 1)
    other.load_state_dict(acc.state_dict())
    args = (np.ones((2, 1)), np.array([0, 0]), np.array([3.0, 4.0]), np.full((2, 1), 2.0), np.array([True, False]), no)
    assert rows(acc.push(*args)) == rows(other.push(*args))
    with pytest.raises(ValueError):
        NStepAccumulator(3, 3, 0.5, 1).load_state_dict(acc.state_dict())


@pytest.mark.parametrize("n_envs", [1, 4])
def test_the_one_step_fast_path_equals_the_general_accumulator(n_envs):
    """n = 1 takes a shortcut; its transitions (values, dtypes, order) and its state are
    those of the general n-step code run with n = 1."""
    rng = np.random.default_rng(7)
    fast = NStepAccumulator(n_envs, 1, 0.99, 3)
    general = NStepAccumulator(n_envs, 1, 0.99, 3)
    for _ in range(200):
        step = (rng.normal(size=(n_envs, 3)).astype(np.float32), rng.integers(0, 3, n_envs),
                rng.normal(size=n_envs), rng.normal(size=(n_envs, 3)).astype(np.float32),
                rng.random(n_envs) < 0.1, rng.random(n_envs) < 0.1)
        a, b = fast.push(*step), general._push_n_step(*step)
        for name in ("obs", "action", "reward", "next_obs", "discount"):
            x, y = getattr(a, name), getattr(b, name)
            assert x.dtype == y.dtype and np.array_equal(x, y), name
        for name, value in fast.state_dict().items():
            assert np.array_equal(np.asarray(value), np.asarray(general.state_dict()[name])), name
