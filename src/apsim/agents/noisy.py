"""Factorised Gaussian noisy linear layer (Fortunato et al. 2018, "Noisy Networks for
Exploration", §3 and §3.2).

    y = (μ_w + σ_w ⊙ ε_w) x + μ_b + σ_b ⊙ ε_b                    (eq. 9)
    ε_w = f(ε_out) ⊗ f(ε_in),  ε_b = f(ε_out),  f(x) = sign(x)·√|x|   (eq. 10–11)

Initialisation (§3.2, factorised case): μ ~ U(−1/√p, 1/√p) and σ = σ0/√p, p = fan-in.
In eval mode the layer is deterministic and uses the mean weights μ (SPEC §5).

All randomness comes from an explicit ``torch.Generator``; the global RNG is never used.
The noise vectors are non-persistent buffers: they are not part of ``state_dict()`` (so a
policy file holds weights only); :func:`noise_state` / :func:`load_noise_state` carry
them in a resumable checkpoint.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn
from torch.nn import functional as F


def scale_noise(x: torch.Tensor) -> torch.Tensor:
    """f(x) = sign(x)·√|x| (Fortunato et al. 2018, §3.2)."""
    return x.sign() * x.abs().sqrt()


class NoisyLinear(nn.Module):
    """Linear layer with factorised Gaussian parameter noise.

    Args:
        in_features, out_features: layer sizes (p and q in the paper).
        sigma0: σ0 of the initialisation σ = σ0/√p (0.5 in the paper).
        generator: torch generator used for the initial weights and first noise sample.

    Fresh noise is drawn with :func:`reset_noise`, for this layer or for all the layers of
    a network at once.
    """

    def __init__(
        self,
        in_features: int,
        out_features: int,
        sigma0: float = 0.5,
        *,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        self.in_features = in_features
        self.out_features = out_features
        self.sigma0 = sigma0
        self.weight_mu = nn.Parameter(torch.empty(out_features, in_features))
        self.weight_sigma = nn.Parameter(torch.empty(out_features, in_features))
        self.bias_mu = nn.Parameter(torch.empty(out_features))
        self.bias_sigma = nn.Parameter(torch.empty(out_features))
        self.register_buffer("eps_in", torch.zeros(in_features), persistent=False)
        self.register_buffer("eps_out", torch.zeros(out_features), persistent=False)
        self.reset_parameters(generator)
        reset_noise([self], generator)

    @torch.no_grad()
    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """μ ~ U(−1/√p, 1/√p), σ = σ0/√p."""
        bound = 1.0 / math.sqrt(self.in_features)
        nn.init.uniform_(self.weight_mu, -bound, bound, generator=generator)
        nn.init.uniform_(self.bias_mu, -bound, bound, generator=generator)
        self.weight_sigma.fill_(self.sigma0 * bound)
        self.bias_sigma.fill_(self.sigma0 * bound)

    @property
    def noise_size(self) -> int:
        """Number of standard normal draws one noise sample takes (p + q)."""
        return self.in_features + self.out_features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return F.linear(x, self.weight_mu, self.bias_mu)
        weight = self.weight_mu + self.weight_sigma * torch.outer(self.eps_out, self.eps_in)
        bias = self.bias_mu + self.bias_sigma * self.eps_out
        return F.linear(x, weight, bias)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, out_features={self.out_features}, sigma0={self.sigma0}"


def noisy_layers(module: nn.Module) -> list[NoisyLinear]:
    """The noisy layers of ``module``, in a fixed (registration) order."""
    return [m for m in module.modules() if isinstance(m, NoisyLinear)]


@torch.no_grad()
def reset_noise(layers: nn.Module | Sequence[NoisyLinear], generator: torch.Generator | None = None) -> None:
    """Draw fresh factorised noise for every noisy layer (of a module, or in a sequence).

    One draw of Σ (p + q) standard normals, split in layer order, p + q per layer instead
    of p·q (Fortunato et al. 2018, §3.2); for a single layer that is ``randn(p + q)``.
    """
    layers = noisy_layers(layers) if isinstance(layers, nn.Module) else layers
    if not layers:
        return
    sizes = [layer.noise_size for layer in layers]
    z = scale_noise(torch.randn(sum(sizes), generator=generator))
    for layer, chunk in zip(layers, z.split(sizes), strict=True):
        layer.eps_in.copy_(chunk[: layer.in_features])
        layer.eps_out.copy_(chunk[layer.in_features :])


def noise_state(module: nn.Module) -> list[torch.Tensor]:
    """Copies of the current noise vectors (ε_in, ε_out per layer) for a checkpoint."""
    return [t.clone() for layer in noisy_layers(module) for t in (layer.eps_in, layer.eps_out)]


@torch.no_grad()
def load_noise_state(module: nn.Module, state: list[torch.Tensor]) -> None:
    """Restore noise vectors saved by :func:`noise_state`."""
    buffers = [t for layer in noisy_layers(module) for t in (layer.eps_in, layer.eps_out)]
    if len(buffers) != len(state):
        raise ValueError(f"noise state has {len(state)} tensors, the network needs {len(buffers)}")
    for buf, saved in zip(buffers, state, strict=True):
        buf.copy_(saved)
