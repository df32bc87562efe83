"""apsim: an in-silico artificial-pancreas workbench.

A person with type 1 diabetes is simulated with the Hovorka (2004) model, and insulin-dosing
agents (deep Q-learning variants and baselines, all plugins) set the basal rate every 30 min.
Importing the package registers the gymnasium environment ``apsim/T1D-v0`` and imports
nothing else of apsim: the simulator (numba, scipy) loads when it is first used.
"""

from importlib.metadata import PackageNotFoundError, version

import pluggy

try:
    __version__ = version("apsim")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"

ENV_ID = "apsim/T1D-v0"
"""The gymnasium id of the environment (:mod:`apsim.envs`)."""


def register_env() -> None:
    """Register ``apsim/T1D-v0`` with gymnasium (idempotent), by entry-point strings, so
    that importing apsim does not import the simulator (numba, scipy) until an env is made."""
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="apsim.envs.t1d:T1DEnv",
            vector_entry_point="apsim.envs.vector:T1DVectorEnv",
        )


register_env()

hookimpl = pluggy.HookimplMarker("apsim")
"""The marker of plugin hook implementations (``@apsim.hookimpl``); :mod:`apsim.plugins.hookspecs`
holds the hooks. Defined here so that a plugin's ``import apsim`` stays cheap."""

__all__ = ["ENV_ID", "__version__", "hookimpl", "register_env"]
