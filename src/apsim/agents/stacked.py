"""K independent Q-networks of the DQN family held as one set of stacked tensors.

Training several seeds of one preset in one process costs far less when their networks are
evaluated together: member k's weights are slice k of tensors with a leading member
dimension, weights ``(K, in, out)`` and biases ``(K, 1, out)``, and a layer is one
``torch.baddbmm`` over ``(K, B, in)`` inputs instead of K small matrix products, each paying
PyTorch's per-operation overhead.

The architecture is taken from :class:`~apsim.agents.networks.QNetwork` itself (its layers,
their order, which of them are noisy and which are followed by a ReLU), so it follows
:class:`~apsim.agents.config.DQNFamilyConfig` exactly as today's network does: MLP or
dueling (Wang et al. 2016, eq. 9, per atom for C51), factorised noisy layers (Fortunato et
al. 2018, eq. 9-11; mean weights in eval mode), categorical head (Bellemare et al. 2017).

Members never interact: every operation treats slice k alone, so member k's numbers are the
same whatever the other members are, bit for bit. Two layout rules make vectorised kernels
(MKL's GEMM, PyTorch's AVX-512 loops, fused Adam) treat every member alike:

- every feature size (observation, hidden width, output) is padded to a multiple of
  :data:`PAD` = 16 floats (64 bytes, one cache line and one AVX-512 register), so that each
  member's block of every tensor starts on the same alignment and holds whole vectors (no
  member falls into a kernel's scalar remainder loop because of its position);
- padded inputs are zero and padded weights, biases, σ and noise are zero, so padding never
  changes a result and receives zero gradient (Adam then leaves it at zero).

Member k converts to and from today's ``QNetwork`` state dict (:meth:`member_state_dict`,
:meth:`load_member_state_dict`), so ``model.pt`` keeps its format. Initialisation builds
today's ``QNetwork`` from member k's own generator and copies it in, so member k starts from
exactly the weights and noise a :class:`~apsim.agents.dqn.DQNAgent` with that generator
starts from.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from apsim.agents.config import DQNFamilyConfig
from apsim.agents.networks import QNetwork
from apsim.agents.noisy import NoisyLinear, scale_noise

PAD = 16
"""Every feature size is padded to a multiple of this many float32 values (64 bytes)."""

Weights = list[tuple[torch.Tensor, torch.Tensor]]
"""Effective (weight (K, in, out), bias (K, 1, out)) of every layer, in layer order."""


def padded(n: int) -> int:
    """``n`` rounded up to a multiple of :data:`PAD`."""
    return -(-n // PAD) * PAD


def _block(flat: torch.Tensor, offset: int, rows: int, cols: int) -> torch.Tensor:
    """The (K, rows, cols) view of columns [offset, offset + rows·cols) of a (K, T) tensor."""
    return flat[:, offset : offset + rows * cols].view(flat.shape[0], rows, cols)


@dataclass(frozen=True)
class StackedLayer:
    """One linear layer of the network, as ``QNetwork`` lays it out.

    Attributes:
        name: module path in ``QNetwork`` (``"body.0"``, ``"trunk.0"``, ``"value.4"``, ...).
        stream: ``"body"``, ``"trunk"``, ``"value"`` or ``"advantage"``.
        in_features, out_features: true sizes; ``in_pad``, ``out_pad`` the padded ones.
        noisy: a factorised NoisyLinear layer.
        relu: followed by a ReLU.
    """

    name: str
    stream: str
    in_features: int
    out_features: int
    noisy: bool
    relu: bool

    @property
    def in_pad(self) -> int:
        return padded(self.in_features)

    @property
    def out_pad(self) -> int:
        return padded(self.out_features)

    @property
    def fields(self) -> tuple[str, ...]:
        """Parameter names in ``QNetwork``'s registration order."""
        return ("weight_mu", "weight_sigma", "bias_mu", "bias_sigma") if self.noisy else ("weight", "bias")


def network_layers(net: QNetwork) -> list[StackedLayer]:
    """The linear layers of ``net`` in module (and parameter) order."""
    streams = ("trunk", "value", "advantage") if net.dueling else ("body",)
    layers = []
    for stream in streams:
        modules = list(getattr(net, stream))
        for i, module in enumerate(modules):
            if isinstance(module, (nn.Linear, NoisyLinear)):
                layers.append(
                    StackedLayer(
                        name=f"{stream}.{i}",
                        stream=stream,
                        in_features=module.in_features,
                        out_features=module.out_features,
                        noisy=isinstance(module, NoisyLinear),
                        relu=i + 1 < len(modules) and isinstance(modules[i + 1], nn.ReLU),
                    )
                )
    return layers


def _member_values(values: np.ndarray | float | None, default: float, members: int, obs_dim: int) -> torch.Tensor:
    array = np.asarray(default if values is None else values, np.float32)
    if array.ndim < 2:
        array = np.broadcast_to(array, (obs_dim,))
    return torch.tensor(np.broadcast_to(array, (members, obs_dim)).copy())


class StackedQNetwork(nn.Module):
    """K Q-networks of one architecture, evaluated together.

    ``forward`` takes padded observations ``(K, B, in_pad)`` (see :meth:`pad_obs`) and
    returns Q-values ``(K, B, n_actions)`` or C51 logits ``(K, B, n_actions, atoms)``, as
    ``QNetwork`` does for one member. Noisy layers use their noise in train mode and their
    mean weights in eval mode, unless effective weights are passed explicitly
    (:meth:`effective_weights`), which lets one update share them between calls.

    Args:
        obs_dim, n_actions, config: as ``QNetwork``.
        generators: one torch generator per member; member k is initialised (weights and
            first noise sample) exactly as ``QNetwork(..., generator=generators[k])``.
        obs_shift, obs_scale: input normalisation, (obs_dim,) shared by all members or
            (K, obs_dim) per member; defaults 0 and 1.
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        config: DQNFamilyConfig,
        generators: Sequence[torch.Generator],
        obs_shift: np.ndarray | float | None = None,
        obs_scale: np.ndarray | float | None = None,
    ) -> None:
        super().__init__()
        members = len(generators)
        if members < 1:
            raise ValueError("a stacked network needs at least one member")
        self.members = members
        self.obs_dim = obs_dim
        self.n_actions = n_actions
        self.config = config
        self.dueling = config.dueling
        self.distributional = config.distributional
        self.atoms = config.atoms if config.distributional else 1

        shift = _member_values(obs_shift, 0.0, members, obs_dim)
        scale = _member_values(obs_scale, 1.0, members, obs_dim)
        nets = [
            QNetwork(obs_dim, n_actions, config, generator=g, obs_shift=shift[k].numpy(), obs_scale=scale[k].numpy())
            for k, g in enumerate(generators)
        ]
        self.layers = network_layers(nets[0])
        self.in_pad = padded(obs_dim)
        self._state_keys = list(nets[0].state_dict().keys())

        # input normalisation (padding: shift 0, scale 1, so padded inputs stay 0)
        self.register_buffer("obs_shift", torch.zeros(members, 1, self.in_pad))
        self.register_buffer("obs_scale", torch.ones(members, 1, self.in_pad))
        if self.distributional:
            self.register_buffer("support", nets[0].support.clone())

        # Parameters live in one (K, T) tensor, row k = member k, so that a member's gradient
        # norm, Adam step and target copy are one operation over its row. Noisy layers of the
        # same shape form a group whose μ_w, μ_b, σ_w, σ_b are each one (K, G, rows, cols)
        # block, so that the noisy weights of the whole group are a few operations. Every
        # block is a whole number of PAD floats.
        self._param_blocks: dict[str, tuple[int, int, int]] = {}  # key -> (offset, rows, cols)
        self._leaf_blocks: list[tuple[int, int | None, int, int]] = []  # (offset, G or None, rows, cols)
        self._groups: list[list[int]] = []  # layer indices of each noisy group
        offset = 0
        for layer in self.layers:
            if not layer.noisy:
                for field, rows in (("weight", layer.in_pad), ("bias", 1)):
                    self._param_blocks[f"{layer.name}.{field}"] = (offset, rows, layer.out_pad)
                    self._leaf_blocks.append((offset, None, rows, layer.out_pad))
                    offset += rows * layer.out_pad
        shapes: dict[tuple[int, int], list[int]] = {}
        for i, layer in enumerate(self.layers):
            if layer.noisy:
                shapes.setdefault((layer.in_pad, layer.out_pad), []).append(i)
        for (in_pad, out_pad), members_of_group in shapes.items():
            self._groups.append(members_of_group)
            size = len(members_of_group)
            for field, rows in (("weight_mu", in_pad), ("bias_mu", 1), ("weight_sigma", in_pad), ("bias_sigma", 1)):
                self._leaf_blocks.append((offset, size, rows, out_pad))
                for g, i in enumerate(members_of_group):
                    self._param_blocks[f"{self.layers[i].name}.{field}"] = (offset + g * rows * out_pad, rows, out_pad)
                offset += size * rows * out_pad
        total = offset
        keys = [f"{layer.name}.{field}" for layer in self.layers for field in layer.fields]
        self._param_index = {key: n for n, key in enumerate(keys)}  # QNetwork's parameter order
        self.noisy = bool(self._groups)

        # Noise, row k = member k: per group, every layer's ε_in, then every layer's ε_out
        # (padded), so that the group's ε_in and ε_out are (K, G, in, 1) and (K, G, 1, out).
        self._noise_groups: list[tuple[int, int, int, int]] = []  # (ε_in offset, ε_out offset, in, out)
        self._noise_vector_slices: dict[int, tuple[slice, slice]] = {}
        offset = 0
        for (in_pad, out_pad), members_of_group in shapes.items():
            size = len(members_of_group)
            eps_out_at = offset + size * in_pad
            self._noise_groups.append((offset, eps_out_at, in_pad, out_pad))
            for g, i in enumerate(members_of_group):
                self._noise_vector_slices[i] = (
                    slice(offset + g * in_pad, offset + g * in_pad + self.layers[i].in_features),
                    slice(eps_out_at + g * out_pad, eps_out_at + g * out_pad + self.layers[i].out_features),
                )
            offset = eps_out_at + size * out_pad
        self.register_buffer("noise", torch.zeros(members, offset), persistent=False)
        # where the draws of one sample go, in the order of noisy.reset_noise (layer order)
        positions = [
            torch.arange(sl.start, sl.stop)
            for i in sorted(self._noise_vector_slices)
            for sl in self._noise_vector_slices[i]
        ]
        self._noise_index = torch.cat(positions) if positions else torch.zeros(0, dtype=torch.int64)
        self.noise_size = len(self._noise_index)

        self.params: list[torch.Tensor] = []
        self.leaves: list[nn.Parameter] = []
        self._bind(torch.zeros(members, total), requires_grad=True)

        self._streams = {stream: [i for i, layer in enumerate(self.layers) if layer.stream == stream]
                         for stream in ("body", "trunk", "value", "advantage")}
        for k, net in enumerate(nets):
            self.load_member_state_dict(k, net.state_dict())
            self.load_member_noise_state(k, [t for m in net._noisy_layers for t in (m.eps_in, m.eps_out)])

    def _bind(self, flat: torch.Tensor, *, requires_grad: bool) -> None:
        """Make ``flat`` (K, T) the storage of the parameters.

        :attr:`leaves` are what autograd differentiates (each plain layer's weight and
        bias, each noisy group's four blocks); :attr:`params` are plain views in QNetwork's
        parameter order, for conversion."""
        self.register_buffer("flat", flat, persistent=False)
        self.leaves = [nn.Parameter(view, requires_grad=requires_grad) for view in self.leaf_views(flat)]
        for i, leaf in enumerate(self.leaves):
            self.register_parameter(f"leaf{i}", leaf)
        self.params = self.param_views(flat)

    def param_views(self, flat: torch.Tensor) -> list[torch.Tensor]:
        """Views of a (K, T) tensor laid out like :attr:`flat` (parameters, gradients,
        optimiser moments) as per-parameter tensors (K, rows, out), in QNetwork's order."""
        return [_block(flat, *self._param_blocks[key]) for key in self._param_index]

    def leaf_views(self, flat: torch.Tensor) -> list[torch.Tensor]:
        """Views of a (K, T) tensor laid out like :attr:`flat` as the tensors of :attr:`leaves`,
        (K, rows, cols) or (K, G, rows, cols) for a noisy group (for example the gradient
        buffer to assign as their ``.grad``)."""
        K = flat.shape[0]
        return [
            _block(flat, o, r, c) if g is None else flat[:, o : o + g * r * c].view(K, g, r, c)
            for o, g, r, c in self._leaf_blocks
        ]

    # ------------------------------------------------------------------ forward
    def pad_obs(self, obs: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Observations (K, B, obs_dim) as the padded float32 tensor (K, B, in_pad); the
        input is only read (copied by numpy), so a read-only or broadcast array is fine."""
        values = np.asarray(obs.detach().numpy() if isinstance(obs, torch.Tensor) else obs, np.float32)
        out = torch.zeros(values.shape[0], values.shape[1], self.in_pad)
        out.numpy()[:, :, : self.obs_dim] = values
        return out

    def effective_weights(self, noise: bool | None = None) -> Weights:
        """(weight, bias) of every layer: μ + σ ⊙ (ε_in ⊗ ε_out) and μ_b + σ_b ⊙ ε_out for
        noisy layers with ``noise`` (Fortunato et al. 2018, eq. 9-11), μ without it; plain
        layers as they are. ``noise`` defaults to train mode."""
        noise = self.training if noise is None else noise
        K = self.members
        weights: list[tuple[torch.Tensor, torch.Tensor] | None] = [None] * len(self.layers)
        leaves = iter(self.leaves)
        for i, layer in enumerate(self.layers):
            if not layer.noisy:
                weights[i] = (next(leaves), next(leaves))
        for group, (in_at, out_at, rows, cols) in zip(self._groups, self._noise_groups, strict=True):
            w_mu, b_mu, w_sigma, b_sigma = next(leaves), next(leaves), next(leaves), next(leaves)
            if noise:  # the whole group at once
                size = len(group)
                eps_in = self.noise[:, in_at : in_at + size * rows].view(K, size, rows, 1)
                eps_out = self.noise[:, out_at : out_at + size * cols].view(K, size, 1, cols)
                w, b = w_mu + w_sigma * (eps_in * eps_out), b_mu + b_sigma * eps_out
            else:
                w, b = w_mu, b_mu
            for i, wi, bi in zip(group, w.unbind(1), b.unbind(1), strict=True):
                weights[i] = (wi, bi)
        return weights  # type: ignore[return-value]

    def _stream(self, stream: str, x: torch.Tensor, weights: Weights) -> torch.Tensor:
        for i in self._streams[stream]:
            weight, bias = weights[i]
            x = torch.baddbmm(bias, x, weight)
            if self.layers[i].relu:
                x = x.relu_()
        return x

    def normalise(self, obs: torch.Tensor) -> torch.Tensor:
        """x = (obs − shift)/scale for padded observations (K, B, in_pad)."""
        return (obs - self.obs_shift) / self.obs_scale

    def forward(
        self, obs: torch.Tensor, weights: Weights | None = None, *, normalised: bool = False
    ) -> torch.Tensor:
        """Q-values (K, B, n_actions), or C51 logits (K, B, n_actions, atoms), for padded
        observations (K, B, in_pad) (already normalised with ``normalised``)."""
        weights = self.effective_weights() if weights is None else weights
        x = obs if normalised else self.normalise(obs)
        actions, atoms = self.n_actions, self.atoms
        if self.dueling:
            h = self._stream("trunk", x, weights)
            value = self._stream("value", h, weights)[..., :atoms].unsqueeze(2)  # (K, B, 1, atoms)
            advantage = self._stream("advantage", h, weights)[..., : actions * atoms].unflatten(-1, (actions, atoms))
            out = value + advantage - advantage.mean(dim=2, keepdim=True)  # Wang et al. eq. 9
        else:
            out = self._stream("body", x, weights)[..., : actions * atoms].unflatten(-1, (actions, atoms))
        return out if self.distributional else out.squeeze(-1)

    def q_values(self, obs: torch.Tensor, weights: Weights | None = None, *, normalised: bool = False) -> torch.Tensor:
        """Q(s, ·), shape (K, B, n_actions); for C51 the mean Σ_i z_i p_i(s, ·)."""
        out = self(obs, weights, normalised=normalised)
        if not self.distributional:
            return out
        return (F.softmax(out, dim=-1) * self.support).sum(-1)

    def probs(self, obs: torch.Tensor, weights: Weights | None = None, *, normalised: bool = False) -> torch.Tensor:
        """C51 probabilities p_i(s, ·), shape (K, B, n_actions, atoms)."""
        return F.softmax(self(obs, weights, normalised=normalised), dim=-1)

    # ------------------------------------------------------------------ noise
    @torch.no_grad()
    def reset_noise(self, members: Sequence[int], generators: Sequence[torch.Generator]) -> None:
        """Fresh factorised noise for ``members``, member k drawing from its own generator
        exactly as :func:`apsim.agents.noisy.reset_noise` does for one network: one draw of
        Σ (p + q) standard normals, split in layer order (no-op without noisy layers)."""
        if not self.noisy or len(members) == 0:
            return
        draws = torch.stack([torch.randn(self.noise_size, generator=g) for g in generators])
        if len(members) == self.members:
            self.noise[:, self._noise_index] = scale_noise(draws)
        else:
            rows = torch.as_tensor(np.asarray(members, np.int64))
            self.noise[rows[:, None], self._noise_index[None, :]] = scale_noise(draws)

    def _noise_vectors(self, k: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Views of member k's (ε_in, ε_out) of every noisy layer, unpadded, in layer order."""
        return [(self.noise[k, a], self.noise[k, b]) for _, (a, b) in sorted(self._noise_vector_slices.items())]

    def member_noise_state(self, k: int) -> list[torch.Tensor]:
        """Member k's noise as :func:`apsim.agents.noisy.noise_state` gives it for a
        ``QNetwork`` (ε_in, ε_out per noisy layer), copies."""
        return [t.clone() for pair in self._noise_vectors(k) for t in pair]

    @torch.no_grad()
    def load_member_noise_state(self, k: int, state: Sequence[torch.Tensor]) -> None:
        """Restore member k's noise from :meth:`member_noise_state` (or ``noise_state``)."""
        vectors = self._noise_vectors(k)
        if len(state) != 2 * len(vectors):
            raise ValueError(f"noise state has {len(state)} tensors, the network needs {2 * len(vectors)}")
        for i, (eps_in, eps_out) in enumerate(vectors):
            eps_in.copy_(state[2 * i])
            eps_out.copy_(state[2 * i + 1])

    # ------------------------------------------------------------------ conversion
    def member_tensors(self, k: int, stacked: Sequence[torch.Tensor]) -> list[torch.Tensor]:
        """Member k's slices of tensors laid out like :attr:`params` (the parameters, or
        optimiser moments), as copies shaped like ``QNetwork``'s parameters: weights
        (out, in), biases (out,)."""
        out = []
        for key, tensor in zip(self._param_keys(), stacked, strict=True):
            index, field = self._layer_of(key)
            layer = self.layers[index]
            if field.startswith("weight"):
                out.append(tensor[k, : layer.in_features, : layer.out_features].t().contiguous())
            else:
                out.append(tensor[k, 0, : layer.out_features].clone())
        return out

    @torch.no_grad()
    def load_member_tensors(self, k: int, stacked: Sequence[torch.Tensor], values: Sequence[torch.Tensor]) -> None:
        """Inverse of :meth:`member_tensors`: write ``values`` (QNetwork shapes) into slice k."""
        for key, tensor, value in zip(self._param_keys(), stacked, values, strict=True):
            index, field = self._layer_of(key)
            layer = self.layers[index]
            expected = (layer.out_features, layer.in_features) if field.startswith("weight") else (layer.out_features,)
            if tuple(value.shape) != expected:
                raise ValueError(f"{key}: shape {tuple(value.shape)}, expected {expected}")
            tensor[k].zero_()
            if field.startswith("weight"):
                tensor[k, : layer.in_features, : layer.out_features] = value.t()
            else:
                tensor[k, 0, : layer.out_features] = value

    def member_state_dict(self, k: int) -> dict[str, torch.Tensor]:
        """Member k as a ``QNetwork`` state dict: the same keys, order and shapes (copies)."""
        values = dict(zip(self._param_keys(), self.member_tensors(k, self.params), strict=True))
        values["obs_shift"] = self.obs_shift[k, 0, : self.obs_dim].clone()
        values["obs_scale"] = self.obs_scale[k, 0, : self.obs_dim].clone()
        if self.distributional:
            values["support"] = self.support.clone()
        return {key: values[key] for key in self._state_keys}

    @torch.no_grad()
    def load_member_state_dict(self, k: int, state: dict[str, torch.Tensor]) -> None:
        """Load a ``QNetwork`` state dict (e.g. from ``model.pt``) into member k; strict."""
        if set(state) != set(self._state_keys):
            missing = sorted(set(self._state_keys) - set(state))
            unexpected = sorted(set(state) - set(self._state_keys))
            raise ValueError(f"state dict does not match the network (missing {missing}, unexpected {unexpected})")
        self.load_member_tensors(k, self.params, [state[key] for key in self._param_keys()])
        self.obs_shift[k, 0, : self.obs_dim] = state["obs_shift"]
        self.obs_scale[k, 0, : self.obs_dim] = state["obs_scale"]
        if self.distributional and not torch.equal(state["support"], self.support):
            raise ValueError("the state's C51 support differs from the configured one")

    @torch.no_grad()
    def copy_members_from(self, other: StackedQNetwork, members: Sequence[int]) -> None:
        """θ ← θ_other for ``members`` (parameters and normalisation; noise stays)."""
        everyone = len(members) == self.members
        for dst, src in ((self.flat, other.flat), (self.obs_shift, other.obs_shift), (self.obs_scale, other.obs_scale)):
            if everyone:
                dst.copy_(src)
            else:
                for k in members:
                    dst[k].copy_(src[k])

    def frozen_copy(self) -> StackedQNetwork:
        """A deep copy without gradients (a target network), with its own storage."""
        clone = copy.deepcopy(self)
        clone._bind(clone.flat, requires_grad=False)
        return clone

    def _layer_index(self, name: str) -> int:
        return next(i for i, layer in enumerate(self.layers) if layer.name == name)

    def _param_keys(self) -> list[str]:
        return list(self._param_index)

    def _layer_of(self, key: str) -> tuple[int, str]:
        name, field = key.rsplit(".", 1)
        return self._layer_index(name), field
