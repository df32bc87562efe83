"""Rewards by name (SPEC §3), and the registry type that the plugin hook fills.

A reward function maps the CGM readings of one control step, shape (n, step_min) in mg/dL,
and the scenario's reward settings to one reward per patient, shape (n,). The out-of-range
penalty and termination are applied by the environment on top of any reward.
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
    """A registered reward: its name, function, one-line summary and providing package."""

    name: str
    fn: RewardFn
    summary: str
    package: str


class RewardRegistry:
    """Reward functions by name. Registering a name twice is an error."""

    def __init__(self) -> None:
        self._specs: dict[str, RewardSpec] = {}

    def register(self, name: str, fn: RewardFn, summary: str = "", package: str = "apsim") -> None:
        if name in self._specs:
            raise ValueError(f"reward {name!r} is already registered by {self._specs[name].package}")
        if not callable(fn):
            raise TypeError(f"reward {name!r} must be callable")
        self._specs[name] = RewardSpec(name, fn, summary, package)

    def get(self, name: str) -> RewardFn:
        try:
            return self._specs[name].fn
        except KeyError:
            raise InputError(f"unknown reward {name!r}; known rewards: {', '.join(self.names())}") from None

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


def magni_risk(g_mgdl: np.ndarray) -> np.ndarray:
    """Magni et al. (2007) risk 10·(3.5506·(ln(g)^0.8353 − 3.7932))² of readings in mg/dL."""
    g = np.maximum(g_mgdl, 1.0)
    return 10.0 * (3.5506 * (np.log(g) ** 0.8353 - 3.7932)) ** 2


def risk_reward(cgm_mgdl: np.ndarray, settings: Reward) -> np.ndarray:
    """The negative Magni risk, averaged over the step's readings (≤ 0, 0 near 112.5 mg/dL)."""
    return -magni_risk(cgm_mgdl).mean(axis=1)


BUILTIN_REWARDS = (
    ("gaussian", gaussian_reward, "Gaussian of the CGM around the target (SPEC §3)"),
    ("risk", risk_reward, "negative Magni risk of the CGM, averaged over the step"),
)
"""(name, function, summary) of each built-in reward; apsim's built-in plugin registers them."""


def builtin_rewards() -> RewardRegistry:
    """A new registry holding only the built-in rewards (what an env uses when given none)."""
    registry = RewardRegistry()
    for name, fn, summary in BUILTIN_REWARDS:
        registry.register(name, fn, summary)
    return registry
