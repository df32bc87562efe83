"""The DQN-family agent: acting, the update step, and resumable state.

One learner with independent switches (see :class:`~apsim.agents.config.DQNFamilyConfig`):

- DQN (Mnih et al. 2015, Alg. 1): y = R + d·max_a Q̂(s', a), hard target copy.
- Double DQN (van Hasselt et al. 2016, eq. 4): y = R + d·Q̂(s', argmax_a Q(s', a)).
- Dueling (Wang et al. 2016): a network architecture only (:mod:`~apsim.agents.networks`).
- Prioritized replay (Schaul et al. 2016, Alg. 1): sample ∝ p^α, weight the loss by w_i,
  set p_i = |δ_i| + ε after the update. The uniform buffer returns weights of one and
  ignores the priorities, so the update step is the same for both.
- NoisyNet (Fortunato et al. 2018): no ε-greedy; noise resampled after every batch, with
  independent noise in the target network.
- C51 (Bellemare et al. 2017, Alg. 1): project R + d·z onto the support, cross-entropy loss;
  with PER the priority is that cross-entropy (Hessel et al. 2018, §3).
- n-step returns (Hessel et al. 2018, eq. 2): R and d = γ^n come from the buffer
  (:mod:`~apsim.agents.nstep`), so the update is the same for every n.

Randomness: the agent owns a numpy ``Generator`` (ε-greedy, replay sampling) and a
``torch.Generator`` (weight initialisation, noise), both derived from ``seed`` by
:func:`agent_generators`; nothing draws from a global RNG, so two agents with the same
seed and the same experience stay bit-identical.

Acting greedily needs the network only: :func:`q_values` and :func:`network_state` serve
both the learner and an acting policy that holds no buffer, target or optimiser.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from apsim.agents.config import DQNFamilyConfig
from apsim.agents.distributional import project_distribution
from apsim.agents.networks import QNetwork
from apsim.agents.noisy import load_noise_state, noise_state
from apsim.agents.prioritized import PrioritizedReplayBuffer
from apsim.agents.replay import ReplayBuffer, Transitions

AGENT_STREAM = 0x5EED_A6E7
"""Tag that separates the agent's random streams from the environment's seeds."""

STATE_FORMAT = 1


def epsilon_schedule(t: float, eps_start: float, eps_final: float, decay: float) -> float:
    """ε(t) = ε_F + (ε_0 − ε_F)·exp(−t/η) (SPEC §4), t in env steps."""
    return eps_final + (eps_start - eps_final) * math.exp(-t / decay)


def beta_schedule(t: float, total: float, beta_start: float, beta_end: float) -> float:
    """β annealed linearly from β_0 at t = 0 to β_1 at t = total (Schaul et al. 2016, §3.4)."""
    fraction = min(t / total, 1.0) if total > 0 else 1.0
    return beta_start + fraction * (beta_end - beta_start)


def agent_generators(seed: int) -> tuple[np.random.Generator, torch.Generator]:
    """The agent's numpy and torch random streams, spawned from
    ``numpy.random.SeedSequence([seed, AGENT_STREAM])``."""
    numpy_seq, torch_seq = np.random.SeedSequence([seed, AGENT_STREAM]).spawn(2)
    torch_generator = torch.Generator().manual_seed(int(torch_seq.generate_state(1, np.uint64)[0]))
    return np.random.default_rng(numpy_seq), torch_generator


def clone_tree(obj: Any) -> Any:
    """Deep copy of nested dicts/lists/tuples whose tensor leaves are cloned (detached)."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().clone()
    if isinstance(obj, dict):
        return {key: clone_tree(value) for key, value in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(clone_tree(value) for value in obj)
    return copy.deepcopy(obj)


def _adam(params: list[nn.Parameter], lr: float) -> torch.optim.Adam:
    """Adam (Kingma & Ba 2015), fused into one kernel for all parameters where torch
    supports it on CPU (the same update as the per-tensor loop, several times cheaper for
    the many small tensors of these networks)."""
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # torch without CPU-fused Adam
        return torch.optim.Adam(params, lr=lr)


@contextmanager
def _training_mode(net: nn.Module, training: bool) -> Iterator[None]:
    """Temporarily put ``net`` in train (noisy weights) or eval (mean weights) mode."""
    previous = net.training
    net.train(training)
    try:
        yield
    finally:
        net.train(previous)


def q_values(net: QNetwork, obs: np.ndarray, *, noise: bool = False) -> np.ndarray:
    """Q(s, ·) of ``net`` for a batch (B, obs_dim) → (B, n_actions), without gradient;
    noisy layers at their mean weights unless ``noise``."""
    obs_t = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32))
    with torch.no_grad(), _training_mode(net, noise):
        return net.q_values(obs_t).numpy()


def network_state(net: QNetwork) -> dict[str, torch.Tensor]:
    """Copies of the network's weights and buffers (input normalisation, C51 support):
    what ``model.pt`` holds."""
    return clone_tree(dict(net.state_dict()))


class DQNAgent:
    """A DQN-family learner.

    Args:
        obs_dim: observation size (34 for the T1D env).
        n_actions: number of discrete actions.
        config: hyperparameters and switches (a preset's config or the family's).
        seed: seed of the agent's own random streams.
        total_steps: training budget in env steps (β is annealed over it).
        obs_shift, obs_scale: input normalisation (obs − shift)/scale inside the network.
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        config: DQNFamilyConfig,
        seed: int,
        total_steps: int,
        obs_shift: np.ndarray | float | None = None,
        obs_scale: np.ndarray | float | None = None,
    ) -> None:
        self.obs_dim = obs_dim
        self.n_actions = n_actions
        self.config = config
        self.seed = seed
        self.total_steps = total_steps

        self.rng, self.torch_generator = agent_generators(seed)

        self.online = QNetwork(
            obs_dim, n_actions, config, generator=self.torch_generator, obs_shift=obs_shift, obs_scale=obs_scale
        )
        self.target = copy.deepcopy(self.online).requires_grad_(False)
        self.target.reset_noise(self.torch_generator)  # target noise independent of the online net's
        self._params = list(self.online.parameters())
        self.optimizer = _adam(self._params, config.lr)

        self.buffer: ReplayBuffer
        if config.prioritized:
            self.buffer = PrioritizedReplayBuffer(
                config.buffer_size, obs_dim, self.rng, alpha=config.per_alpha, eps=config.per_eps
            )
        else:
            self.buffer = ReplayBuffer(config.buffer_size, obs_dim, self.rng)

        self.env_steps = 0
        self.updates = 0
        self._next_target_sync = config.target_update_interval
        self._rows = torch.arange(config.batch_size)

    # ------------------------------------------------------------------ schedules
    @property
    def epsilon(self) -> float:
        """Current ε of ε-greedy (0 with noisy networks, which explore by their noise)."""
        if self.config.noisy:
            return 0.0
        c = self.config
        return epsilon_schedule(self.env_steps, c.eps_start, c.eps_final, c.eps_decay)

    @property
    def beta(self) -> float:
        """Current importance-sampling exponent β of prioritized replay."""
        c = self.config
        return beta_schedule(self.env_steps, self.total_steps, c.per_beta_start, c.per_beta_end)

    @property
    def ready(self) -> bool:
        """Whether the buffer holds enough transitions for learning to start."""
        return len(self.buffer) >= self.config.effective_learning_starts

    # ------------------------------------------------------------------ acting
    def greedy_q(self, obs: np.ndarray, *, noise: bool = False) -> np.ndarray:
        """Q(s, ·) for a batch (B, obs_dim) → (B, n_actions); mean weights unless ``noise``."""
        return q_values(self.online, obs, noise=noise)

    def act(self, obs: np.ndarray, explore: bool = True) -> np.ndarray:
        """Actions (B,) int64 for observations (B, obs_dim).

        ``explore=True``: ε-greedy at the current env step, or, with noisy networks, greedy
        under the current network noise. ``explore=False``: greedy with mean weights.
        """
        greedy = self.greedy_q(obs, noise=explore).argmax(axis=1).astype(np.int64)
        if not explore or self.config.noisy:
            return greedy
        batch = len(greedy)
        take_random = self.rng.random(batch) < self.epsilon
        random_actions = self.rng.integers(0, self.n_actions, batch)
        return np.where(take_random, random_actions, greedy)

    def observe(self, transitions: Transitions, env_steps: int | None = None) -> None:
        """Store ``transitions`` and advance the env-step clock by ``env_steps``.

        The clock drives ε, β and the target copies. It defaults to one step per
        transition; the training loop passes the vector width, since the n-step
        accumulator emits transitions late and in bursts.
        """
        self.buffer.add(transitions)
        self.env_steps += len(transitions) if env_steps is None else env_steps

    # ------------------------------------------------------------------ learning
    def td_target(self, reward: torch.Tensor, next_obs: torch.Tensor, discount: torch.Tensor) -> torch.Tensor:
        """TD target: (B,) values y, or (B, atoms) C51 target probabilities m.

        The next action a* is chosen by the online network with ``double`` (van Hasselt
        et al. 2016, eq. 4) and by the target network otherwise (Mnih et al. 2015); it is
        always evaluated by the target network. Call under ``torch.no_grad()``.
        """
        rows = torch.arange(len(reward))
        if self.config.distributional:
            support = self.target.support  # the atoms z_i
            next_probs = self.target.probs(next_obs)  # p_i(s', a) of the target net
            if self.config.double:
                selector = self.online.q_values(next_obs)
            else:
                selector = (next_probs * support).sum(-1)
            best = selector.argmax(dim=1)
            return project_distribution(next_probs[rows, best], reward, discount, support)
        next_q = self.target.q_values(next_obs)
        selector = self.online.q_values(next_obs) if self.config.double else next_q
        best = selector.argmax(dim=1)
        return reward + discount * next_q[rows, best]

    def update(self) -> dict[str, float]:
        """One gradient step on a sampled minibatch; returns ``{"loss": ...}``."""
        cfg = self.config

        # 1. Sample a minibatch with its importance weights: ∝ p^α with PER (Schaul 2016),
        #    uniformly with weights of one otherwise.
        indices, batch, is_weights = self.buffer.sample(cfg.batch_size, self.beta)
        weights = torch.from_numpy(is_weights)
        obs = torch.from_numpy(batch.obs)
        action = torch.from_numpy(batch.action)
        reward = torch.from_numpy(batch.reward)
        next_obs = torch.from_numpy(batch.next_obs)
        discount = torch.from_numpy(batch.discount)  # γ^n·(1 − terminal)
        rows = self._rows

        # 2. Target from the target network, without gradient.
        with torch.no_grad():
            target = self.td_target(reward, next_obs, discount)

        # 3. Per-sample loss.
        if cfg.distributional:
            log_p = F.log_softmax(self.online(obs)[rows, action], dim=-1)  # log p_i(s, a)
            per_sample = -(target * log_p).sum(-1)  # cross-entropy to the projected target
            new_priority = per_sample
        else:
            q = self.online(obs)[rows, action]
            if cfg.loss == "mse":
                per_sample = (target - q).pow(2)
            else:
                per_sample = F.huber_loss(q, target, reduction="none", delta=1.0)
            new_priority = target - q  # δ
        loss = (weights * per_sample).mean()

        # 4. Gradient step.
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.grad_clip_norm is not None:
            nn.utils.clip_grad_norm_(self._params, cfg.grad_clip_norm, foreach=True)
        self.optimizer.step()

        # 5. PER: p_i = |δ_i| + ε (or the C51 loss) for the sampled transitions (uniform: no-op).
        self.buffer.update_priorities(indices, new_priority.detach().numpy())

        # 6. NoisyNet: fresh noise after each training batch, online and target.
        if cfg.noisy:
            self.online.reset_noise(self.torch_generator)
            self.target.reset_noise(self.torch_generator)

        # 7. Hard target copy every target_update_interval env steps.
        self.updates += 1
        if self.env_steps >= self._next_target_sync:
            self.sync_target()
            interval = cfg.target_update_interval
            self._next_target_sync = (self.env_steps // interval + 1) * interval

        return {"loss": float(loss.detach())}

    def sync_target(self) -> None:
        """θ⁻ ← θ (weights and buffers; the target keeps its own noise)."""
        self.target.load_state_dict(self.online.state_dict())

    # ------------------------------------------------------------------ state
    def policy_state_dict(self) -> dict[str, torch.Tensor]:
        """The online network's weights and buffers (what ``model.pt`` holds)."""
        return network_state(self.online)

    def load_policy_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Load weights saved by :meth:`policy_state_dict` into the online and target nets."""
        self.online.load_state_dict(state)
        self.target.load_state_dict(state)

    def state_dict(self) -> dict[str, Any]:
        """The full resumable state, as tensors, numbers, strings, lists and dicts only.

        It holds copies (training can go on while the dict is kept) and is accepted by
        ``torch.load(path, weights_only=True)``.
        """
        return {
            "format": STATE_FORMAT,
            "spec": {"obs_dim": self.obs_dim, "n_actions": self.n_actions, "config": self.config.model_dump()},
            "online": clone_tree(dict(self.online.state_dict())),
            "target": clone_tree(dict(self.target.state_dict())),
            "noise": {"online": noise_state(self.online), "target": noise_state(self.target)},
            "optimizer": clone_tree(self.optimizer.state_dict()),
            "buffer": self.buffer.state_dict(),
            "counters": {
                "env_steps": self.env_steps,
                "updates": self.updates,
                "next_target_sync": self._next_target_sync,
            },
            "rng": {
                "numpy": copy.deepcopy(self.rng.bit_generator.state),
                "torch": self.torch_generator.get_state(),
            },
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a state saved by :meth:`state_dict` into an agent built alike."""
        if state.get("format") != STATE_FORMAT:
            raise ValueError(f"unsupported agent state format {state.get('format')!r}")
        mine = {"obs_dim": self.obs_dim, "n_actions": self.n_actions, "config": self.config.model_dump()}
        if state["spec"] != mine:
            raise ValueError("agent state was saved by an agent with a different shape or config")
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        load_noise_state(self.online, state["noise"]["online"])
        load_noise_state(self.target, state["noise"]["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.buffer.load_state_dict(state["buffer"])
        counters = state["counters"]
        self.env_steps = int(counters["env_steps"])
        self.updates = int(counters["updates"])
        self._next_target_sync = int(counters["next_target_sync"])
        self.rng.bit_generator.state = state["rng"]["numpy"]
        self.torch_generator.set_state(state["rng"]["torch"])
