"""Per-env n-step return accumulator (Sutton 1988; Hessel et al. 2018, eq. 2).

The n-step transition started at time t is

    (s_t, a_t, R_t^(k), s_{t+k}, γ^k·(1 − terminated)),  R_t^(k) = Σ_{j<k} γ^j r_{t+j},

with k = n in the middle of an episode. When an episode ends, every pending transition is
emitted at once with the steps it has (k < n for the last n − 1): after a termination with
no bootstrap (discount 0), after a time-limit truncation with a bootstrap γ^k from the
final observation (Pardo et al. 2018, "Time Limits in Reinforcement Learning"). With
n = 1 this is the ordinary one-step transition.
"""

from __future__ import annotations

import numpy as np
import torch

from apsim.agents.replay import Transitions


class NStepAccumulator:
    """Accumulates one vector step at a time and emits completed n-step transitions.

    Args:
        n_envs: number of sub-environments in the vector env.
        n: number of steps per return (n ≥ 1).
        gamma: discount factor γ.
        obs_dim: observation size.
    """

    def __init__(self, n_envs: int, n: int, gamma: float, obs_dim: int) -> None:
        if n < 1:
            raise ValueError("n must be >= 1")
        self.n_envs, self.n, self.gamma, self.obs_dim = n_envs, n, gamma, obs_dim
        self.obs = np.zeros((n_envs, n, obs_dim), np.float32)
        self.action = np.zeros((n_envs, n), np.int64)
        self.reward = np.zeros((n_envs, n), np.float64)
        self.count = np.zeros(n_envs, np.int64)
        self._powers = gamma ** np.arange(n + 1, dtype=np.float64)
        lag = np.arange(n)[None, :] - np.arange(n)[:, None]
        # _returns[j, m] = γ^(m−j) for m ≥ j: row j sums the rewards from step j onwards
        self._returns = np.where(lag >= 0, gamma ** np.maximum(lag, 0), 0.0)

    def push(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
    ) -> Transitions:
        """Add one step of every env; return the transitions completed by it.

        ``next_obs`` must be the true next observation of each env: for an env whose
        episode ended, the final observation (not the first one of the next episode).
        """
        if self.n == 1:
            return self._push_one_step(obs, action, reward, next_obs, terminated, truncated)
        return self._push_n_step(obs, action, reward, next_obs, terminated, truncated)

    def _push_n_step(self, obs, action, reward, next_obs, terminated, truncated) -> Transitions:
        """``push`` for any n (the shortcut of :meth:`_push_one_step` aside)."""
        envs = np.arange(self.n_envs)
        slot = self.count
        self.obs[envs, slot] = obs
        self.action[envs, slot] = action
        self.reward[envs, slot] = reward
        self.count += 1
        terminated = np.asarray(terminated, bool)
        done = terminated | np.asarray(truncated, bool)
        next_obs = np.asarray(next_obs, np.float32)
        parts: list[Transitions] = []

        full = np.flatnonzero((self.count == self.n) & ~done)
        if full.size:  # mid-episode: the oldest pending step has its n rewards
            parts.append(
                Transitions(
                    obs=self.obs[full, 0].copy(),
                    action=self.action[full, 0].copy(),
                    reward=(self.reward[full] @ self._powers[: self.n]).astype(np.float32),
                    next_obs=next_obs[full],
                    discount=np.full(full.size, self._powers[self.n], np.float32),
                )
            )
            self.obs[full, :-1] = self.obs[full, 1:]
            self.action[full, :-1] = self.action[full, 1:]
            self.reward[full, :-1] = self.reward[full, 1:]
            self.count[full] -= 1

        for i in np.flatnonzero(done):  # episode end: flush every pending step
            k = int(self.count[i])
            steps_left = k - np.arange(k)
            bootstrap = 0.0 if terminated[i] else 1.0
            parts.append(
                Transitions(
                    obs=self.obs[i, :k].copy(),
                    action=self.action[i, :k].copy(),
                    reward=(self._returns[:k, :k] @ self.reward[i, :k]).astype(np.float32),
                    next_obs=np.repeat(next_obs[i][None], k, axis=0),
                    discount=(bootstrap * self._powers[steps_left]).astype(np.float32),
                )
            )
            self.count[i] = 0

        if not parts:
            return Transitions.empty(self.obs_dim)
        if len(parts) == 1:
            return parts[0]
        fields = ("obs", "action", "reward", "next_obs", "discount")
        return Transitions(*(np.concatenate([getattr(p, f) for p in parts]) for f in fields))

    def _push_one_step(self, obs, action, reward, next_obs, terminated, truncated) -> Transitions:
        """``push`` for n = 1 without the bookkeeping of longer returns: every env emits its
        step, with discount γ, or 0 after a termination (γ^1·(1 − terminated)), in the order
        of the general path (envs still running, then envs whose episode ended) and with its
        values and dtypes (a test compares the two)."""
        obs = np.asarray(obs, np.float32).reshape(self.n_envs, self.obs_dim)
        action = np.asarray(action, np.int64).reshape(self.n_envs)
        reward = np.asarray(reward, np.float64).reshape(self.n_envs)
        terminated = np.asarray(terminated, bool).reshape(self.n_envs)
        self.obs[:, 0] = obs  # the one slot, as the general path leaves it (checkpoints)
        self.action[:, 0] = action
        self.reward[:, 0] = reward
        discount = np.where(terminated, 0.0, self._powers[1]).astype(np.float32)
        next_obs = np.asarray(next_obs, np.float32).reshape(self.n_envs, self.obs_dim)
        if self.n_envs > 1:
            done = terminated | np.asarray(truncated, bool).reshape(self.n_envs)
            order = np.concatenate([np.flatnonzero(~done), np.flatnonzero(done)])
            obs, action, reward, next_obs, discount = obs[order], action[order], reward[order], next_obs[order], discount[order]
        return Transitions(obs=obs.copy(), action=action.copy(), reward=reward.astype(np.float32),
                           next_obs=next_obs.copy(), discount=discount)

    @property
    def pending(self) -> int:
        """Number of steps waiting for their return to complete, over all envs."""
        return int(self.count.sum())

    def state_dict(self) -> dict:
        return {
            "n_envs": self.n_envs,
            "n": self.n,
            "obs": torch.from_numpy(self.obs.copy()),
            "action": torch.from_numpy(self.action.copy()),
            "reward": torch.from_numpy(self.reward.copy()),
            "count": torch.from_numpy(self.count.copy()),
        }

    def load_state_dict(self, state: dict) -> None:
        if (state["n_envs"], state["n"]) != (self.n_envs, self.n):
            raise ValueError(
                f"n-step state is for {state['n_envs']} envs and n={state['n']}, "
                f"not {self.n_envs} envs and n={self.n}"
            )
        for name in ("obs", "action", "reward", "count"):
            getattr(self, name)[:] = state[name].numpy()
