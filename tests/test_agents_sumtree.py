"""Sum-tree / min-tree invariants and proportional sampling."""

import numpy as np
import pytest

from apsim.agents.sumtree import SumTree


def leaves(tree: SumTree) -> np.ndarray:
    return tree.sums[tree.tree_capacity : tree.tree_capacity + tree.capacity]


def assert_invariants(tree: SumTree) -> None:
    c = tree.tree_capacity
    internal = np.arange(1, c)
    np.testing.assert_allclose(tree.sums[internal], tree.sums[2 * internal] + tree.sums[2 * internal + 1])
    np.testing.assert_array_equal(tree.mins[internal], np.minimum(tree.mins[2 * internal], tree.mins[2 * internal + 1]))
    assert tree.total == pytest.approx(leaves(tree).sum(), rel=1e-12)


@pytest.mark.parametrize("capacity", [1, 5, 8, 1000])
def test_root_is_sum_and_min_of_leaves_after_random_batch_updates(capacity):
    rng = np.random.default_rng(0)
    tree = SumTree(capacity)
    assert tree.tree_capacity >= capacity and tree.tree_capacity & (tree.tree_capacity - 1) == 0
    reference = np.zeros(capacity)
    filled = np.zeros(capacity, bool)
    for _ in range(50):
        idx = rng.integers(0, capacity, rng.integers(1, 64))  # duplicates included
        pri = rng.random(len(idx)) * 10
        tree.update(idx, pri)
        # last occurrence of a repeated index wins
        for i, p in zip(idx, pri, strict=True):
            reference[i] = p
        filled[idx] = True
        assert_invariants(tree)
        np.testing.assert_array_equal(leaves(tree), reference)
        assert tree.min == reference[filled].min()


def test_empty_leaves_are_zero_in_sum_and_infinite_in_min():
    tree = SumTree(6)
    assert tree.total == 0 and tree.min == np.inf
    tree.update(np.array([2]), np.array([3.0]))
    assert tree.total == 3.0 and tree.min == 3.0


def test_find_prefix_sum_matches_cumulative_search():
    rng = np.random.default_rng(1)
    tree = SumTree(37)
    pri = rng.random(37)
    pri[[3, 4, 20]] = 0.0
    tree.update(np.arange(37), pri)
    values = rng.random(500) * tree.total
    expected = np.searchsorted(np.cumsum(pri), values, side="right")
    np.testing.assert_array_equal(tree.find_prefix_sum(values), expected)


def test_find_prefix_sum_never_returns_an_empty_leaf():
    tree = SumTree(5)  # 8 leaves, 3 always empty
    tree.update(np.arange(4), np.array([1.0, 0.0, 2.0, 1.0]))
    values = np.array([0.0, 1.0, 3.0, 3.999999, 4.0, 4.5])  # includes the total and beyond
    found = tree.find_prefix_sum(values)
    assert np.all(np.isin(found, [0, 2, 3]))
    np.testing.assert_array_equal(found[:3], [0, 2, 3])


def test_sampling_frequencies_are_proportional_to_priority():
    rng = np.random.default_rng(2)
    pri = np.array([1.0, 2.0, 3.0, 4.0, 0.5, 0.0, 9.5])
    tree = SumTree(len(pri))
    tree.update(np.arange(len(pri)), pri)
    n = 40_000
    counts = np.bincount(tree.find_prefix_sum(rng.random(n) * tree.total), minlength=len(pri))
    expected = n * pri / pri.sum()
    assert counts[5] == 0
    nonzero = expected > 0
    chi2 = ((counts[nonzero] - expected[nonzero]) ** 2 / expected[nonzero]).sum()
    assert chi2 < 22.5  # 99.9 % quantile of chi-square with 5 degrees of freedom is 20.5


def test_invalid_updates_raise():
    tree = SumTree(4)
    with pytest.raises(IndexError):
        tree.update(np.array([4]), np.array([1.0]))
    with pytest.raises(ValueError):
        tree.update(np.array([0]), np.array([-1.0]))
    with pytest.raises(ValueError):
        tree.update(np.array([0]), np.array([np.nan]))


def test_state_dict_round_trip():
    tree = SumTree(10)
    tree.update(np.arange(10), np.arange(10) + 1.0)
    other = SumTree(10)
    other.load_state_dict(tree.state_dict())
    np.testing.assert_array_equal(other.sums, tree.sums)
    np.testing.assert_array_equal(other.mins, tree.mins)


def _levelwise_reference(capacity: int, batches) -> tuple[np.ndarray, list[np.ndarray]]:
    """The sum-tree as numpy builds it level by level (the implementation before the compiled
    loops): each batch's leaves set (last duplicate wins), then each level of parents
    recomputed from its children; plus the prefix-sum leaves of each batch's query values."""
    size = 1 << (capacity - 1).bit_length()
    depth = size.bit_length() - 1
    sums, found = np.zeros(2 * size), []
    for idx, pri, values in batches:
        idx, last = np.unique(idx[::-1], return_index=True)
        nodes = idx + size
        sums[nodes] = pri[::-1][last]
        for _ in range(depth):
            nodes = np.unique(nodes >> 1)
            sums[nodes] = sums[2 * nodes] + sums[2 * nodes + 1]
        v, node = values * sums[1], np.ones(len(values), np.int64)
        for _ in range(depth):
            left_sum = sums[2 * node]
            right = (v >= left_sum) & (sums[2 * node + 1] > 0)
            v = v - left_sum * right
            node = 2 * node + right
        found.append(node - size)
    return sums, found


@pytest.mark.parametrize("capacity", [1, 2, 37, 100_000])
def test_compiled_updates_and_searches_are_bit_identical_to_the_levelwise_numpy_tree(capacity):
    """The same float64 operation builds each node either way, so PER's sampling (and every
    training that uses it) does not change with the implementation."""
    rng = np.random.default_rng(3)
    batches = [(rng.integers(0, capacity, 128), rng.random(128) ** 4 * 50, rng.random(128)) for _ in range(40)]
    expected_sums, expected_found = _levelwise_reference(capacity, batches)
    tree = SumTree(capacity)
    for (idx, pri, values), expected in zip(batches, expected_found, strict=True):
        tree.update(idx, pri)
        np.testing.assert_array_equal(tree.find_prefix_sum(values * tree.total), expected)
    np.testing.assert_array_equal(tree.sums, expected_sums)
