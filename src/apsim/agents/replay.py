"""Transitions and the uniform experience-replay ring buffer (Mnih et al. 2015, Alg. 1).

A stored transition is (s, a, R, s', d) where R is the (n-step) return and
d = γ^k·(1 − terminated) the discount of the bootstrap, which already accounts for the
number of steps k and for terminals (a time-limit truncation keeps d = γ^k). The TD
target is then always R + d·Q(s', ·), whatever n and however the episode ended.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class Transitions:
    """A batch of k transitions as numpy arrays.

    Attributes:
        obs: (k, obs_dim) float32 observations s.
        action: (k,) int64 actions a.
        reward: (k,) float32 (n-step) returns R.
        next_obs: (k, obs_dim) float32 bootstrap observations s'.
        discount: (k,) float32 bootstrap discounts γ^k·(1 − terminated).
    """

    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    discount: np.ndarray

    def __len__(self) -> int:
        return len(self.action)

    @classmethod
    def empty(cls, obs_dim: int) -> Transitions:
        """A batch of zero transitions."""
        return cls(
            obs=np.empty((0, obs_dim), np.float32),
            action=np.empty(0, np.int64),
            reward=np.empty(0, np.float32),
            next_obs=np.empty((0, obs_dim), np.float32),
            discount=np.empty(0, np.float32),
        )


class ReplayBuffer:
    """Fixed-capacity ring buffer on preallocated numpy arrays, sampled uniformly.

    Args:
        capacity: maximum number of transitions; the oldest are overwritten first.
        obs_dim: observation size.
        rng: numpy generator used for sampling.
    """

    def __init__(self, capacity: int, obs_dim: int, rng: np.random.Generator) -> None:
        self.capacity = capacity
        self.obs_dim = obs_dim
        self.rng = rng
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.action = np.zeros(capacity, np.int64)
        self.reward = np.zeros(capacity, np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), np.float32)
        self.discount = np.zeros(capacity, np.float32)
        self.pos = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, batch: Transitions) -> np.ndarray:
        """Write ``batch`` at the head of the ring; returns the slots written."""
        k = len(batch)
        if k == 0:
            return np.empty(0, np.int64)
        keep = slice(max(k - self.capacity, 0), k)  # more than capacity: keep the newest
        slots = (self.pos + np.arange(keep.stop - keep.start)) % self.capacity
        self.obs[slots] = batch.obs[keep]
        self.action[slots] = batch.action[keep]
        self.reward[slots] = batch.reward[keep]
        self.next_obs[slots] = batch.next_obs[keep]
        self.discount[slots] = batch.discount[keep]
        self.pos = int((self.pos + len(slots)) % self.capacity)
        self.size = min(self.size + len(slots), self.capacity)
        return slots

    def get(self, indices: np.ndarray) -> Transitions:
        """The stored transitions at ``indices`` (copies)."""
        return Transitions(
            obs=self.obs[indices],
            action=self.action[indices],
            reward=self.reward[indices],
            next_obs=self.next_obs[indices],
            discount=self.discount[indices],
        )

    def sample(self, batch_size: int, beta: float = 1.0) -> tuple[np.ndarray, Transitions, np.ndarray]:
        """``batch_size`` transitions drawn uniformly with replacement: (indices, batch,
        importance weights). Uniform sampling needs no correction, so the weights are all
        one (and ``beta`` is unused); the batch has the shape of a prioritized one."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        indices = self.rng.integers(0, self.size, batch_size)
        return indices, self.get(indices), np.ones(batch_size, np.float32)

    def update_priorities(self, indices: np.ndarray, errors: np.ndarray) -> None:
        """Nothing to do: uniform sampling has no priorities."""

    _FIELDS = ("obs", "action", "reward", "next_obs", "discount")

    def state_dict(self) -> dict:
        """Contents (filled part only, as tensors) and ring position."""
        state: dict = {"pos": self.pos, "size": self.size, "capacity": self.capacity}
        for name in self._FIELDS:
            state[name] = torch.from_numpy(getattr(self, name)[: self.size].copy())
        return state

    def load_state_dict(self, state: dict) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(f"buffer capacity {state['capacity']} != {self.capacity}")
        self.size = int(state["size"])
        self.pos = int(state["pos"])
        for name in self._FIELDS:
            getattr(self, name)[: self.size] = state[name].numpy()
