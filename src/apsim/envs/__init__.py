"""The gymnasium environment ``apsim/T1D-v0`` and its batched vector environment.

Importing :mod:`apsim` registers the environment with gymnasium, with a
``vector_entry_point`` so that ``gymnasium.make_vec("apsim/T1D-v0", num_envs=N)`` simulates
N patients in one array computation.
"""

from apsim.envs.closed_loop import ClosedLoop
from apsim.envs.core import EnvCore, resolve_scenario
from apsim.envs.guards import Guard, GuardRegistry, builtin_guards, resolve_guard
from apsim.envs.rewards import RewardRegistry, builtin_rewards
from apsim.envs.t1d import T1DEnv
from apsim.envs.vector import T1DVectorEnv

ENV_ID = "apsim/T1D-v0"


def register() -> None:
    """Register ``apsim/T1D-v0`` with gymnasium (idempotent)."""
    import gymnasium as gym

    if ENV_ID not in gym.registry:
        gym.register(
            id=ENV_ID,
            entry_point="apsim.envs.t1d:T1DEnv",
            vector_entry_point="apsim.envs.vector:T1DVectorEnv",
        )


__all__ = [
    "ENV_ID",
    "ClosedLoop",
    "EnvCore",
    "Guard",
    "GuardRegistry",
    "RewardRegistry",
    "T1DEnv",
    "T1DVectorEnv",
    "builtin_guards",
    "builtin_rewards",
    "register",
    "resolve_guard",
    "resolve_scenario",
]
