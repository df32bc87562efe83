"""The apsim plugin: registers ``sb3-dqn`` and ``sb3-ppo`` through ``register_algorithms``.

apsim loads this module from the ``apsim`` entry-point group (see this package's
``pyproject.toml``); tests can inject it with
``apsim.plugins.make_plugin_manager(plugins=[apsim_sb3.plugin], autoload=False)``.

It imports neither Stable-Baselines3 nor torch: the factories import
:mod:`apsim_sb3.policies` on first use, so ``apsim algos`` and evaluating a baseline never
pay for them. ``requires=("stable-baselines3",)`` puts SB3's version into every run's
``config.json``.
"""

from __future__ import annotations

from typing import Any

import apsim

from apsim_sb3.config import SB3DQNConfig, SB3PPOConfig

REQUIRES = ("stable-baselines3",)


def make_sb3_dqn(config: SB3DQNConfig, scenario: Any, seed: int = 0) -> Any:
    """The factory of ``sb3-dqn``: an :class:`apsim_sb3.policies.SB3DQNPolicy`."""
    from apsim_sb3.policies import SB3DQNPolicy

    return SB3DQNPolicy(config, scenario, seed)


def make_sb3_ppo(config: SB3PPOConfig, scenario: Any, seed: int = 0) -> Any:
    """The factory of ``sb3-ppo``: an :class:`apsim_sb3.policies.SB3PPOPolicy`."""
    from apsim_sb3.policies import SB3PPOPolicy

    return SB3PPOPolicy(config, scenario, seed)


@apsim.hookimpl
def register_algorithms(register) -> None:
    register("sb3-dqn", make_sb3_dqn, SB3DQNConfig,
             "Stable-Baselines3's DQN with apsim dqn's settings (4x64 ReLU) but SB3's Huber loss",
             kind="learning", requires=REQUIRES)
    register("sb3-ppo", make_sb3_ppo, SB3PPOConfig,
             "Stable-Baselines3's PPO, rollouts of ten 72-step episodes",
             kind="learning", requires=REQUIRES)
