"""apsim's built-in plugin: it registers the built-in algorithms and rewards through the same
hooks that third-party packages implement."""

from __future__ import annotations

from apsim.agents.presets import register_presets
from apsim.agents.baselines import BasalConfig, BasalPolicy
from apsim.envs.rewards import BUILTIN_REWARDS
from apsim.plugins.hookspecs import hookimpl


@hookimpl
def register_algorithms(register) -> None:
    register("basal", BasalPolicy, BasalConfig, "constant optimal basal rate b* of each patient", kind="baseline")
    register_presets(register)


@hookimpl
def register_rewards(register) -> None:
    for name, fn, summary, bounds in BUILTIN_REWARDS:
        register(name, fn, summary, bounds=bounds)
