"""apsim's plugin system (pluggy): hooks, the manager factory, and the registries of algorithms, rewards and guards."""

from apsim.plugins.hookspecs import PROJECT_NAME, hookimpl, hookspec
from apsim.plugins.manager import (
    AUTOLOAD_ENV,
    PluginManager,
    collect_algorithms,
    collect_guards,
    collect_rewards,
    make_plugin_manager,
    plugin_versions,
)
from apsim.policy.registry import AlgorithmRegistry, AlgorithmSpec

__all__ = [
    "AUTOLOAD_ENV",
    "PROJECT_NAME",
    "AlgorithmRegistry",
    "AlgorithmSpec",
    "PluginManager",
    "collect_algorithms",
    "collect_guards",
    "collect_rewards",
    "hookimpl",
    "hookspec",
    "make_plugin_manager",
    "plugin_versions",
]
