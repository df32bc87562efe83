"""The gymnasium environment ``apsim/T1D-v0`` and its batched vector environment.

Importing :mod:`apsim` registers the environment with gymnasium, with a
``vector_entry_point`` so that ``gymnasium.make_vec("apsim/T1D-v0", num_envs=N)`` simulates
N patients in one array computation.
"""

from apsim import ENV_ID, register_env
from apsim.envs.closed_loop import ClosedLoop
from apsim.envs.core import EnvCore, resolve_scenario
from apsim.envs.guards import Guard, GuardRegistry, builtin_guards, resolve_guard
from apsim.envs.rewards import RewardRegistry, builtin_rewards
from apsim.envs.t1d import T1DEnv
from apsim.envs.vector import T1DVectorEnv

register = register_env
"""Register ``apsim/T1D-v0`` with gymnasium (idempotent; :func:`apsim.register_env`)."""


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
