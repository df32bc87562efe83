"""C51 categorical return distributions (Bellemare, Dabney & Munos 2017, "A Distributional
Perspective on Reinforcement Learning").

The return distribution is a categorical over the fixed support
z_i = v_min + i·Δz, Δz = (v_max − v_min)/(K − 1), i = 0..K−1 (§4). A target is the
distribution of r + γ^n·Z(s', a*) projected back onto the support (Alg. 1); the loss is the
cross-entropy −Σ_i m_i log p_i(s, a).
"""

from __future__ import annotations

from typing import Any

import torch


def make_support(v_min: float, v_max: float, atoms: int) -> torch.Tensor:
    """The atoms z_0 < ... < z_{K−1}, evenly spaced on [v_min, v_max] (float32)."""
    return torch.linspace(v_min, v_max, atoms, dtype=torch.float32)


def project_distribution(
    next_probs: torch.Tensor,
    rewards: torch.Tensor,
    discounts: torch.Tensor,
    support: torch.Tensor,
) -> torch.Tensor:
    """Project r + γ^n·z onto the support (Bellemare et al. 2017, Alg. 1), without loops.

    Each atom z_j carrying probability p_j is moved to T̂z_j = clamp(r + γ^n z_j, v_min,
    v_max) and its mass is split between the neighbouring atoms l = ⌊b_j⌋ and u = ⌈b_j⌉,
    b_j = (T̂z_j − v_min)/Δz, in proportion to the distance: m_l += p_j (u − b_j),
    m_u += p_j (b_j − l). When T̂z_j falls exactly on an atom (l = u), both weights of
    Alg. 1 vanish; here the whole mass goes to that atom instead, so no mass is lost.

    Args:
        next_probs: (B, K) probabilities p_j(s', a*), rows summing to 1.
        rewards: (B,) n-step returns.
        discounts: (B,) γ^n, 0 at a terminal.
        support: (K,) the atoms.

    Returns:
        (B, K) target probabilities m, each row summing to 1.
    """
    batch, atoms = next_probs.shape
    v_min, v_max = support[0], support[-1]
    delta_z = (v_max - v_min) / (atoms - 1)
    tz = (rewards[:, None] + discounts[:, None] * support[None, :]).clamp(v_min, v_max)
    b = ((tz - v_min) / delta_z).clamp(0, atoms - 1)
    lower = b.floor()
    upper = b.ceil()
    on_atom = (upper == lower).to(next_probs.dtype)
    mass_lower = next_probs * (upper - b + on_atom)
    mass_upper = next_probs * (b - lower)
    offset = (torch.arange(batch) * atoms)[:, None]
    target = torch.zeros(batch * atoms, dtype=next_probs.dtype)
    target.index_add_(0, (lower.long() + offset).reshape(-1), mass_lower.reshape(-1))
    target.index_add_(0, (upper.long() + offset).reshape(-1), mass_upper.reshape(-1))
    return target.view(batch, atoms)


def support_bounds(reward: Any, bounds: tuple[float, float] | None, gamma: float) -> tuple[float, float]:
    """[V_min, V_max] of C51's support for a scenario's reward settings (SPEC §4).

    ``bounds`` is (r_min, r_max) of one step's reward, as the reward declared it; ``reward``
    the scenario's ``reward`` settings (penalty, termination). A time-limit truncation
    bootstraps, so targets approach the discounted sum of an endless episode:

    - V_max = max(r_max, 0)/(1 − γ), and V_min = min(r_min, 0)/(1 − γ);
    - with a penalty p that terminates the episode (``terminate: out_of_range``, where every
      penalised step ends it), the return's worst case adds p once: V_min += min(p, 0) and
      V_max += max(p, 0);
    - with a penalty that does not end the episode, it can recur at every step, so it
      widens one step's range instead: r_min ← min(r_min, p), r_max ← max(r_max, p).

    Gaussian (bounds [0, 1]), −1000, ``out_of_range``, γ = 0.99: [−1000, 100].
    ``gaussian-safe`` ([−6, 1]), no penalty: [−600, 100].

    Raises:
        InputError: the reward declares no bounds, or γ = 1 (no finite support).
    """
    from apsim.errors import InputError

    if bounds is None:
        raise InputError(
            f"reward {reward.kind!r} declares no bounds, so C51's support cannot be derived from it; "
            "set v_min and v_max (e.g. --set v_min=-100 --set v_max=100)"
        )
    if gamma >= 1:
        raise InputError("gamma = 1 gives returns without a bound; set v_min and v_max for C51")
    r_min, r_max = bounds
    penalty = reward.penalty
    extra_low = extra_high = 0.0
    if penalty is not None:
        if reward.terminate == "out_of_range":
            extra_low, extra_high = min(penalty, 0.0), max(penalty, 0.0)
        else:
            r_min, r_max = min(r_min, penalty), max(r_max, penalty)
    scale = 1.0 / (1.0 - gamma)
    return min(r_min, 0.0) * scale + extra_low, max(r_max, 0.0) * scale + extra_high


def resolve_support(config: Any, reward: Any, bounds: tuple[float, float] | None) -> Any:
    """``config`` with ``v_min``/``v_max`` filled from the reward where they are None.

    Only the distributional learner has a support; other configs come back unchanged.
    """
    if not config.distributional or (config.v_min is not None and config.v_max is not None):
        return config
    v_min, v_max = support_bounds(reward, bounds, config.gamma)
    update = {"v_min": v_min if config.v_min is None else config.v_min,
              "v_max": v_max if config.v_max is None else config.v_max}
    if not update["v_min"] < update["v_max"]:
        from apsim.errors import InputError

        raise InputError(f"C51 support: v_min {update['v_min']:g} must be below v_max {update['v_max']:g}")
    return config.model_copy(update=update)
