"""Uniform ring buffer and proportional prioritized replay (Schaul et al. 2016)."""

import io

import numpy as np
import pytest
import torch

from apsim.agents.prioritized import PrioritizedReplayBuffer
from apsim.agents.replay import ReplayBuffer, Transitions


def make_batch(k: int, obs_dim: int = 2, start: int = 0) -> Transitions:
    ids = np.arange(start, start + k)
    return Transitions(
        obs=np.repeat(ids[:, None], obs_dim, 1).astype(np.float32),
        action=ids % 3,
        reward=ids.astype(np.float32),
        next_obs=np.repeat(ids[:, None] + 0.5, obs_dim, 1).astype(np.float32),
        discount=np.full(k, 0.99, np.float32),
    )


def test_ring_buffer_overwrites_oldest_first():
    buf = ReplayBuffer(5, 2, np.random.default_rng(0))
    buf.add(make_batch(3))
    assert len(buf) == 3
    buf.add(make_batch(4, start=3))  # ids 0..6; capacity 5 keeps 2..6
    assert len(buf) == 5 and buf.pos == 2
    assert sorted(buf.reward.tolist()) == [2, 3, 4, 5, 6]
    buf.add(make_batch(12, start=7))  # more than capacity: the newest 5 survive
    assert sorted(buf.reward.tolist()) == [14, 15, 16, 17, 18]


def test_uniform_sample_is_consistent_and_in_range():
    buf = ReplayBuffer(100, 2, np.random.default_rng(0))
    buf.add(make_batch(10))
    idx, batch, _ = buf.sample(64)
    assert idx.min() >= 0 and idx.max() < 10
    np.testing.assert_array_equal(batch.reward, idx.astype(np.float32))
    np.testing.assert_array_equal(batch.obs[:, 0], batch.reward)
    np.testing.assert_array_equal(batch.next_obs[:, 0], batch.reward + 0.5)
    assert batch.action.dtype == np.int64 and batch.obs.dtype == np.float32


def test_uniform_batch_has_the_prioritized_shape_with_weights_of_one():
    buf = ReplayBuffer(100, 2, np.random.default_rng(0))
    buf.add(make_batch(10))
    for beta in (0.4, 1.0):
        _, _, weights = buf.sample(16, beta)
        assert weights.dtype == np.float32 and weights.shape == (16,)
        np.testing.assert_array_equal(weights, np.ones(16, np.float32))
    # the same draws as a buffer that is never told about priorities
    twin = ReplayBuffer(100, 2, np.random.default_rng(7))
    twin.add(make_batch(10))
    buf.rng = np.random.default_rng(7)
    buf.update_priorities(np.arange(10), np.arange(10.0))
    np.testing.assert_array_equal(buf.sample(32)[0], twin.sample(32)[0])


def test_empty_buffer_cannot_be_sampled():
    with pytest.raises(ValueError):
        ReplayBuffer(4, 2, np.random.default_rng(0)).sample(1)


def test_state_dict_round_trip_through_weights_only_load():
    buf = PrioritizedReplayBuffer(8, 2, np.random.default_rng(0), alpha=0.6, eps=1e-6)
    buf.add(make_batch(11))
    buf.update_priorities(np.array([1, 2]), np.array([3.0, -5.0]))
    f = io.BytesIO()
    torch.save(buf.state_dict(), f)
    f.seek(0)
    other = PrioritizedReplayBuffer(8, 2, np.random.default_rng(0), alpha=0.6, eps=1e-6)
    other.load_state_dict(torch.load(f, weights_only=True))
    assert (other.pos, other.size, other.max_priority) == (buf.pos, buf.size, buf.max_priority)
    for name in ("obs", "action", "reward", "next_obs", "discount"):
        np.testing.assert_array_equal(getattr(other, name), getattr(buf, name))
    np.testing.assert_array_equal(other.tree.sums, buf.tree.sums)


def test_new_transitions_get_the_max_priority_seen_so_far():
    buf = PrioritizedReplayBuffer(16, 2, np.random.default_rng(0), alpha=0.5, eps=0.0)
    buf.add(make_batch(4))
    np.testing.assert_allclose(buf.tree[np.arange(4)], 1.0)  # initial max priority 1
    buf.update_priorities(np.array([0, 1]), np.array([4.0, -9.0]))
    np.testing.assert_allclose(buf.tree[np.array([0, 1])], [2.0, 3.0])  # |δ|^α
    buf.add(make_batch(2, start=4))
    np.testing.assert_allclose(buf.tree[np.array([4, 5])], 3.0)  # max p = 9, 9^0.5
    buf.update_priorities(np.array([1]), np.array([0.25]))
    buf.add(make_batch(1, start=6))
    np.testing.assert_allclose(buf.tree[np.array([6])], 3.0)  # the max is a running max


def test_importance_weights_equal_hand_computed_values():
    # alpha = 1: P(i) = p_i / 10 for p = (1, 2, 3, 4); N = 4, beta = 0.5
    # w_i = (N P(i))^-β / max_{j in batch} (N P(j))^-β = (p_min,batch / p_i)^β (SPEC §4:
    # normalised by the batch maximum), so with p = (1, 2, 3, 4): w_i = √(p_min,batch / p_i)
    buf = PrioritizedReplayBuffer(4, 2, np.random.default_rng(3), alpha=1.0, eps=0.0)
    buf.add(make_batch(4))
    p = np.array([1.0, 2.0, 3.0, 4.0])
    buf.update_priorities(np.arange(4), p)
    seen_min = set()
    for _ in range(5):
        idx, batch, weights = buf.sample(8, beta=0.5)
        expected = np.sqrt(p[idx].min() / p[idx])
        np.testing.assert_allclose(weights, expected, rtol=1e-6)
        assert weights.max() == 1.0
        np.testing.assert_array_equal(batch.reward, idx.astype(np.float32))
        seen_min.add(p[idx].min())
    assert seen_min != {1.0}  # some batch lacked the rarest transition: its weights are not the global ones
    _, _, weights = buf.sample(8, beta=0.0)
    np.testing.assert_allclose(weights, 1.0)


def test_sampling_is_stratified_and_proportional():
    buf = PrioritizedReplayBuffer(4, 2, np.random.default_rng(4), alpha=1.0, eps=0.0)
    buf.add(make_batch(4))
    buf.update_priorities(np.arange(4), np.array([1.0, 1.0, 1.0, 5.0]))
    # 8 strata of width 1 over [0, 8): strata 0, 1, 2 hit items 0, 1, 2; strata 3..7 item 3
    for _ in range(5):
        idx, _, _ = buf.sample(8, beta=1.0)
        np.testing.assert_array_equal(idx, [0, 1, 2, 3, 3, 3, 3, 3])
    counts = np.zeros(4)
    for _ in range(2000):
        counts += np.bincount(buf.sample(3, beta=1.0)[0], minlength=4)
    np.testing.assert_allclose(counts / counts.sum(), [0.125, 0.125, 0.125, 0.625], atol=0.01)


def test_only_filled_slots_are_sampled():
    buf = PrioritizedReplayBuffer(1000, 2, np.random.default_rng(5), alpha=0.6, eps=1e-6)
    buf.add(make_batch(3))
    idx, _, weights = buf.sample(256, beta=0.4)
    assert idx.max() < 3 and np.all(weights <= 1.0 + 1e-6)
