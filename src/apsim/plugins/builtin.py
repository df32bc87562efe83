"""apsim's built-in plugin: it registers the built-in algorithms, rewards and guards through the same
hooks that third-party packages implement."""

from __future__ import annotations

from apsim.agents.presets import register_presets
from apsim.agents.baselines import BasalConfig, BasalPolicy
from apsim.agents.oracle import OracleConfig, OraclePolicy
from apsim.envs.rewards import BUILTIN_REWARDS
from apsim.plugins.hookspecs import hookimpl


@hookimpl
def register_algorithms(register) -> None:
    register("basal", BasalPolicy, BasalConfig, "constant optimal basal rate b* of each patient", kind="baseline")
    register("oracle", OraclePolicy, OracleConfig, "clairvoyant MPC ceiling: knows future meals, boluses and "
             "the true patient state (not a realisable controller)", kind="baseline")
    register_presets(register)


@hookimpl
def register_rewards(register) -> None:
    for name, fn, summary, bounds in BUILTIN_REWARDS:
        register(name, fn, summary, bounds=bounds)


@hookimpl
def register_guards(register) -> None:
    from apsim.envs.lgs import BUILTIN_GUARDS

    for name, factory, config, summary in BUILTIN_GUARDS:
        register(name, factory, config, summary)
