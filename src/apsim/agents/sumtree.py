"""Sum-tree and min-tree over a power-of-two number of leaves (Schaul et al. 2016, App. B.2.1).

Both trees are arrays of length 2·C, C a power of two: node 1 is the root, node i has
children 2i and 2i+1, and leaf j lives at C + j. Every internal node holds the sum
(resp. the minimum) of its children, so the root is the total priority Σ_j p_j (resp.
p_min) and a prefix-sum search descends log2(C) levels. Updates and searches of a batch
are compiled loops (numba, cached on disk): a batch of 128 on a tree of 2^17 leaves takes a
few microseconds instead of the ~0.25 ms of numpy calls level by level, about a sixth of a
PER update. Each node is computed with the same float64 operation either way (a parent is
the sum of its two children, recomputed; the descent subtracts the left sum), so the
results are bit-identical. Unused leaves hold 0 in the sum-tree and +∞ in the min-tree.
"""

from __future__ import annotations

import numba
import numpy as np
import torch


@numba.njit(cache=True)
def _update(sums: np.ndarray, mins: np.ndarray, nodes: np.ndarray, priorities: np.ndarray) -> None:
    """Set leaf ``nodes[i]`` (a tree position) to ``priorities[i]`` in order, refreshing its
    ancestors after each; a later entry for the same leaf wins. A parent is recomputed from
    its children, so its final value is the sum (minimum) of its children's final values."""
    for i in range(nodes.shape[0]):
        node = nodes[i]
        sums[node] = priorities[i]
        mins[node] = priorities[i]
        node >>= 1
        while node >= 1:
            left = 2 * node
            sums[node] = sums[left] + sums[left + 1]
            mins[node] = min(mins[left], mins[left + 1])
            node >>= 1


@numba.njit(cache=True)
def _find_prefix_sum(sums: np.ndarray, values: np.ndarray, depth: int, leaves: int) -> np.ndarray:
    """The leaf of each value's prefix sum (see :meth:`SumTree.find_prefix_sum`)."""
    out = np.empty(values.shape[0], np.int64)
    for i in range(values.shape[0]):
        value = values[i]
        node = 1
        for _ in range(depth):
            left = 2 * node
            left_sum = sums[left]
            if value >= left_sum and sums[left + 1] > 0:
                value -= left_sum
                node = left + 1
            else:
                node = left
        out[i] = node - leaves
    return out


class SumTree:
    """Sum-tree and min-tree of non-negative leaf priorities.

    Args:
        capacity: number of leaves needed; rounded up to a power of two internally.
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.capacity = capacity
        self.tree_capacity = 1 << (capacity - 1).bit_length()
        self.depth = self.tree_capacity.bit_length() - 1
        self.sums = np.zeros(2 * self.tree_capacity, np.float64)
        self.mins = np.full(2 * self.tree_capacity, np.inf, np.float64)

    @property
    def total(self) -> float:
        """Σ of all leaves (the root of the sum-tree)."""
        return float(self.sums[1])

    @property
    def min(self) -> float:
        """Minimum leaf (the root of the min-tree); +∞ when no leaf was set."""
        return float(self.mins[1])

    def __getitem__(self, indices: np.ndarray) -> np.ndarray:
        """Leaf priorities at data ``indices``."""
        return self.sums[np.asarray(indices) + self.tree_capacity]

    def update(self, indices: np.ndarray, priorities: np.ndarray) -> None:
        """Set leaves ``indices`` to ``priorities`` and refresh their ancestors.

        Parents are recomputed from their children (not incremented), so repeated indices
        in one batch are safe: the last priority given for a leaf wins.
        """
        indices = np.ascontiguousarray(indices, np.int64).reshape(-1)
        priorities = np.ascontiguousarray(priorities, np.float64).reshape(-1)
        if indices.size == 0:
            return
        if np.any(priorities < 0) or not np.all(np.isfinite(priorities)):
            raise ValueError("priorities must be finite and non-negative")
        if np.any((indices < 0) | (indices >= self.capacity)):
            raise IndexError("leaf index out of range")
        _update(self.sums, self.mins, indices + self.tree_capacity, priorities)

    def find_prefix_sum(self, values: np.ndarray) -> np.ndarray:
        """For each value v in [0, total), the leaf j with Σ_{i<j} p_i ≤ v < Σ_{i≤j} p_i.

        The descent goes right when v ≥ (left child's sum) and the right subtree has
        mass, so a rounding error can never land on an empty leaf.
        """
        values = np.asarray(values, np.float64)
        leaves = _find_prefix_sum(self.sums, np.ascontiguousarray(values).reshape(-1), self.depth, self.tree_capacity)
        return leaves.reshape(values.shape)

    def state_dict(self) -> dict:
        return {
            "capacity": self.capacity,
            "sums": torch.from_numpy(self.sums.copy()),
            "mins": torch.from_numpy(self.mins.copy()),
        }

    def load_state_dict(self, state: dict) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(f"sum-tree capacity {state['capacity']} != {self.capacity}")
        self.sums[:] = state["sums"].numpy()
        self.mins[:] = state["mins"].numpy()
