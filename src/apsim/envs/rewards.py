"""Rewards by name (SPEC §3), and the registry type that the plugin hook fills.

A reward function maps the CGM readings of one control step, shape (n, step_min) in mg/dL,
and the scenario's reward settings to one reward per patient, shape (n,). The out-of-range
penalty and termination are applied by the environment on top of any reward.

A reward declares the bounds [r_min, r_max] of its per-step value when it is registered
(``bounds=``; ``None`` when it has none, such as ``risk``). C51's support is derived from
them (:func:`apsim.agents.distributional.support_bounds`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from apsim.errors import InputError
from apsim.scenario.models import Reward

RewardFn = Callable[[np.ndarray, Reward], np.ndarray]


@dataclass(frozen=True)
class RewardSpec:
    """A registered reward: its name, function, one-line summary, providing package, and the
    bounds (r_min, r_max) of one step's reward (None: unbounded or unknown)."""

    name: str
    fn: RewardFn
    summary: str
    package: str
    bounds: tuple[float, float] | None = None


class RewardRegistry:
    """Reward functions by name. Registering a name twice is an error."""

    def __init__(self) -> None:
        self._specs: dict[str, RewardSpec] = {}

    def register(self, name: str, fn: RewardFn, summary: str = "", package: str = "apsim",
                 bounds: tuple[float, float] | None = None) -> None:
        if name in self._specs:
            raise ValueError(f"reward {name!r} is already registered by {self._specs[name].package}")
        if not callable(fn):
            raise TypeError(f"reward {name!r} must be callable")
        if bounds is not None:
            low, high = (float(b) for b in bounds)
            if not (np.isfinite(low) and np.isfinite(high) and low <= high):
                raise ValueError(f"reward {name!r}: bounds must be finite (r_min, r_max) with r_min <= r_max")
            bounds = (low, high)
        self._specs[name] = RewardSpec(name, fn, summary, package, bounds)

    def spec(self, name: str) -> RewardSpec:
        try:
            return self._specs[name]
        except KeyError:
            raise InputError(f"unknown reward {name!r}; known rewards: {', '.join(self.names())}") from None

    def get(self, name: str) -> RewardFn:
        return self.spec(name).fn

    def bounds(self, name: str) -> tuple[float, float] | None:
        """(r_min, r_max) of one step's reward of ``name``, or None if it declared none."""
        return self.spec(name).bounds

    def names(self) -> list[str]:
        return sorted(self._specs)

    def specs(self) -> list[RewardSpec]:
        return [self._specs[n] for n in self.names()]

    def __contains__(self, name: object) -> bool:
        return name in self._specs


def gaussian_reward(cgm_mgdl: np.ndarray, settings: Reward) -> np.ndarray:
    """Mean over the step of exp(−½·(g − target)²/σ²) on the CGM readings (SPEC §3), in [0, 1]."""
    z = (cgm_mgdl - settings.target_mgdl) / settings.sigma_mgdl
    return np.add.reduce(np.exp(-0.5 * z * z), axis=1) / cgm_mgdl.shape[1]


#: Glucose thresholds [mg/dL] and per-minute penalties of ``gaussian-safe`` (SPEC §3): below
#: range (level 1) and clinically significant hypoglycaemia (level 2; Battelino et al. 2019).
SAFE_LEVEL1_MGDL, SAFE_LEVEL1_PENALTY = 70.0, 1.0
SAFE_LEVEL2_MGDL, SAFE_LEVEL2_PENALTY = 54.0, 5.0


def gaussian_safe_reward(cgm_mgdl: np.ndarray, settings: Reward) -> np.ndarray:
    """Per minute exp(−½·((g − target)/σ)²) − 1·[g < 70] − 5·[g < 54], averaged over the step.

    Bounded: every step's reward lies in [−6, 1], so no penalty swamps the Gaussian part, and
    a low costs more the deeper it goes (SPEC §3).
    """
    z = (cgm_mgdl - settings.target_mgdl) / settings.sigma_mgdl
    per_minute = (np.exp(-0.5 * z * z) - SAFE_LEVEL1_PENALTY * (cgm_mgdl < SAFE_LEVEL1_MGDL)
                  - SAFE_LEVEL2_PENALTY * (cgm_mgdl < SAFE_LEVEL2_MGDL))
    return np.add.reduce(per_minute, axis=1) / cgm_mgdl.shape[1]


def magni_risk(g_mgdl: np.ndarray) -> np.ndarray:
    """Magni et al. (2007) risk 10·(3.5506·(ln(g)^0.8353 − 3.7932))² of readings in mg/dL."""
    g = np.maximum(g_mgdl, 1.0)
    return 10.0 * (3.5506 * (np.log(g) ** 0.8353 - 3.7932)) ** 2


def risk_reward(cgm_mgdl: np.ndarray, settings: Reward) -> np.ndarray:
    """The negative Magni risk, averaged over the step's readings (≤ 0, 0 near 112.5 mg/dL)."""
    return -magni_risk(cgm_mgdl).mean(axis=1)


BUILTIN_REWARDS = (
    ("gaussian", gaussian_reward, "Gaussian of the CGM around the target (SPEC §3)", (0.0, 1.0)),
    ("gaussian-safe", gaussian_safe_reward,
     "Gaussian minus 1 per minute below 70 and 5 more below 54 mg/dL, in [-6, 1] (SPEC §3)",
     (-SAFE_LEVEL1_PENALTY - SAFE_LEVEL2_PENALTY, 1.0)),
    ("risk", risk_reward, "negative Magni risk of the CGM, averaged over the step (unbounded)", None),
)
"""(name, function, summary, bounds) of each built-in reward; apsim's built-in plugin registers them."""


def builtin_rewards() -> RewardRegistry:
    """A new registry holding only the built-in rewards (what an env uses when given none)."""
    registry = RewardRegistry()
    for name, fn, summary, bounds in BUILTIN_REWARDS:
        registry.register(name, fn, summary, bounds=bounds)
    return registry
