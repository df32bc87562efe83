"""Q-networks of the DQN family: MLP or dueling, scalar or categorical (C51) head.

- MLP (Mnih et al. 2015, with fully connected layers as in the source study):
  obs → [Linear(64), ReLU] × L → Linear(n_actions·K).
- Dueling (Wang et al. 2016, eq. 9): an optional shared trunk, then a value stream and an
  advantage stream, each of fully connected layers plus its output layer, combined as
  Q = V + A − mean_a(A). With a categorical head the combination is made per atom on the
  logits, then a softmax over atoms gives the probabilities (Hessel et al. 2018, §3).
- Categorical head (Bellemare et al. 2017): n_actions × K logits, softmax over the K
  atoms; Q(s, a) = Σ_i z_i p_i(s, a).
- Noisy layers (Fortunato et al. 2018) replace the linear layers from depth
  ``plain_layers`` on (see :class:`~apsim.agents.config.DQNFamilyConfig`).

The input is normalised inside the model, x = (obs − obs_shift)/obs_scale, with both kept as
buffers so that a saved policy carries its own normalisation. Parameters are initialised
from an explicit ``torch.Generator`` (plain layers as PyTorch's default nn.Linear does,
U(−1/√fan_in, 1/√fan_in) for weight and bias); the global RNG is never used.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from apsim.agents.config import DQNFamilyConfig
from apsim.agents.distributional import make_support
from apsim.agents.noisy import NoisyLinear, noisy_layers
from apsim.agents.noisy import reset_noise as _reset_noise


def make_linear(
    in_features: int,
    out_features: int,
    *,
    noisy: bool,
    sigma0: float,
    generator: torch.Generator,
) -> nn.Module:
    """A plain ``nn.Linear`` or a :class:`NoisyLinear`, initialised from ``generator``."""
    if noisy:
        return NoisyLinear(in_features, out_features, sigma0, generator=generator)
    layer = nn.utils.skip_init(nn.Linear, in_features, out_features)
    bound = 1.0 / math.sqrt(in_features)
    with torch.no_grad():
        nn.init.uniform_(layer.weight, -bound, bound, generator=generator)
        nn.init.uniform_(layer.bias, -bound, bound, generator=generator)
    return layer


def make_stack(
    sizes: Sequence[int],
    noisy_flags: Sequence[bool],
    *,
    sigma0: float,
    generator: torch.Generator,
    final_activation: bool,
) -> nn.Sequential:
    """Linear layers ``sizes[i] → sizes[i+1]`` with ReLU between them (and after the last
    one when ``final_activation``); layer i is noisy when ``noisy_flags[i]``."""
    layers: list[nn.Module] = []
    n_layers = len(sizes) - 1
    for i in range(n_layers):
        layers.append(
            make_linear(sizes[i], sizes[i + 1], noisy=noisy_flags[i], sigma0=sigma0, generator=generator)
        )
        if i < n_layers - 1 or final_activation:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class QNetwork(nn.Module):
    """Action-value network for the DQN family.

    ``forward`` returns Q-values (B, n_actions) for a scalar head and logits
    (B, n_actions, atoms) for a categorical head; use :meth:`q_values` or :meth:`probs`
    rather than interpreting the output yourself. A categorical network holds the C51
    atoms as its ``support`` buffer (saved with the weights).

    Args:
        obs_dim, n_actions: input and output sizes.
        config: architecture fields and switches (``dueling``, ``noisy``,
            ``distributional``, ``hidden_size``, ``hidden_layers``, ``shared_layers``,
            ``plain_layers``, ``atoms``, ``v_min``, ``v_max``, ``noisy_sigma0``).
        generator: torch generator for the initial weights and noise.
        obs_shift, obs_scale: input normalisation (scalars or arrays of ``obs_dim``);
            defaults 0 and 1.
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        config: DQNFamilyConfig,
        *,
        generator: torch.Generator,
        obs_shift: np.ndarray | float | None = None,
        obs_scale: np.ndarray | float | None = None,
    ) -> None:
        super().__init__()
        self.obs_dim = obs_dim
        self.n_actions = n_actions
        self.dueling = config.dueling
        self.distributional = config.distributional
        self.atoms = config.atoms if config.distributional else 1

        shift = np.broadcast_to(np.asarray(0.0 if obs_shift is None else obs_shift, np.float32), (obs_dim,))
        scale = np.broadcast_to(np.asarray(1.0 if obs_scale is None else obs_scale, np.float32), (obs_dim,))
        if np.any(scale == 0):
            raise ValueError("obs_scale must be non-zero")
        self.register_buffer("obs_shift", torch.tensor(shift))
        self.register_buffer("obs_scale", torch.tensor(scale))
        if self.distributional:
            if config.v_min is None or config.v_max is None:
                raise ValueError("C51 support v_min/v_max unresolved; derive it with "
                                 "apsim.agents.distributional.resolve_support(config, scenario.reward, bounds)")
            self.register_buffer("support", make_support(config.v_min, config.v_max, config.atoms))

        width, depth = config.hidden_size, config.hidden_layers

        def is_noisy(layer_depth: int) -> bool:
            return config.noisy and layer_depth >= config.plain_layers

        kw = dict(sigma0=config.noisy_sigma0, generator=generator)
        out = n_actions * self.atoms
        if self.dueling:
            shared = config.shared_layers
            self.trunk = make_stack(
                [obs_dim] + [width] * shared,
                [is_noisy(d) for d in range(shared)],
                final_activation=True,
                **kw,
            )
            stream_in = width if shared else obs_dim
            stream_flags = [is_noisy(d) for d in range(shared, depth + 1)]
            stream_sizes = [stream_in] + [width] * (depth - shared)
            self.value = make_stack(stream_sizes + [self.atoms], stream_flags, final_activation=False, **kw)
            self.advantage = make_stack(stream_sizes + [out], stream_flags, final_activation=False, **kw)
        else:
            self.body = make_stack(
                [obs_dim] + [width] * depth + [out],
                [is_noisy(d) for d in range(depth + 1)],
                final_activation=False,
                **kw,
            )
        self._noisy_layers = tuple(noisy_layers(self))  # cached: noise is reset every update

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = (obs - self.obs_shift) / self.obs_scale
        batch = x.shape[0]
        if self.dueling:
            h = self.trunk(x)
            value = self.value(h).view(batch, 1, self.atoms)
            advantage = self.advantage(h).view(batch, self.n_actions, self.atoms)
            out = value + advantage - advantage.mean(dim=1, keepdim=True)  # Wang et al. eq. 9
        else:
            out = self.body(x).view(batch, self.n_actions, self.atoms)
        return out if self.distributional else out.squeeze(-1)

    def q_values(self, obs: torch.Tensor) -> torch.Tensor:
        """Q(s, ·), shape (B, n_actions); for C51 the mean Σ_i z_i p_i(s, ·)."""
        out = self(obs)
        if not self.distributional:
            return out
        return (F.softmax(out, dim=-1) * self.support).sum(-1)

    def probs(self, obs: torch.Tensor) -> torch.Tensor:
        """C51 probabilities p_i(s, ·), shape (B, n_actions, atoms)."""
        return F.softmax(self(obs), dim=-1)

    def reset_noise(self, generator: torch.Generator | None = None) -> None:
        """Resample the noise of every noisy layer (no-op without noisy layers)."""
        _reset_noise(self._noisy_layers, generator)
