"""Proportional prioritized experience replay (Schaul, Quan, Antonoglou & Silver 2016).

    P(i) = p_i^α / Σ_k p_k^α,  p_i = |δ_i| + ε                      (eq. 1, proportional)
    w_i = (N·P(i))^−β / max_{j in batch} w_j                        (§3.4)

Sampling is stratified (App. B.2.1): the range [0, Σ p^α) is split into B equal segments
and one value is drawn uniformly in each. New transitions get the largest priority seen so
far (Alg. 1, line 6), so every transition is replayed at least once with high probability.
The tree stores p^α. The weights are normalised by the batch's largest weight, as Dopamine
and CleanRL do, not by the global minimum priority of Schaul et al.: with a small ε the
rarest transition's weight is huge, and dividing by it collapsed the weights to 1e-3-1e-5, so
PER's gradients were a thousandth of the other presets'. The batch maximum is always 1.
"""

from __future__ import annotations

import numpy as np

from apsim.agents.replay import ReplayBuffer, Transitions
from apsim.agents.sumtree import SumTree


class PrioritizedReplayBuffer(ReplayBuffer):
    """Ring buffer whose sampling probability is proportional to priority^α.

    Args:
        capacity, obs_dim, rng: as :class:`ReplayBuffer`.
        alpha: prioritisation exponent α (0 = uniform).
        eps: ε added to |δ| so that no transition has zero priority.
    """

    def __init__(
        self,
        capacity: int,
        obs_dim: int,
        rng: np.random.Generator,
        *,
        alpha: float,
        eps: float,
    ) -> None:
        super().__init__(capacity, obs_dim, rng)
        self.alpha = alpha
        self.eps = eps
        self.tree = SumTree(capacity)
        self.max_priority = 1.0  # max p_i seen so far (before the exponent α)

    def add(self, batch: Transitions) -> np.ndarray:
        slots = super().add(batch)
        self.tree.update(slots, np.full(len(slots), self.max_priority**self.alpha))
        return slots

    def sample(self, batch_size: int, beta: float = 1.0) -> tuple[np.ndarray, Transitions, np.ndarray]:
        """Stratified proportional sample: (indices, batch, importance weights w_i ≤ 1)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        total = self.tree.total
        segment = total / batch_size
        values = (np.arange(batch_size) + self.rng.random(batch_size)) * segment
        indices = self.tree.find_prefix_sum(np.minimum(values, np.nextafter(total, 0.0)))
        probs = self.tree[indices] / total
        n = self.size
        weights = (n * probs) ** -beta
        return indices, self.get(indices), (weights / weights.max()).astype(np.float32)

    def update_priorities(self, indices: np.ndarray, errors: np.ndarray) -> None:
        """Set p_i = |error_i| + ε for the sampled ``indices`` (|δ| or the C51 loss)."""
        priorities = np.abs(np.asarray(errors, np.float64)) + self.eps
        self.max_priority = max(self.max_priority, float(priorities.max()))
        self.tree.update(indices, priorities**self.alpha)

    def state_dict(self) -> dict:
        state = super().state_dict()
        state["tree"] = self.tree.state_dict()
        state["max_priority"] = self.max_priority
        return state

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.tree.load_state_dict(state["tree"])
        self.max_priority = float(state["max_priority"])

