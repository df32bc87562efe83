"""``apsim/T1D-v0``: one simulated patient as a gymnasium environment (SPEC §3)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from apsim.envs.core import ActionMode, EnvCore, Mode
from apsim.envs.guards import GuardRegistry
from apsim.envs.rewards import RewardRegistry
from apsim.scenario import Scenario

_ALL = np.array([0])


class T1DEnv(gym.Env):
    """A type 1 diabetes patient (Hovorka model) whose basal rate is set every 30 minutes.

    Arguments: ``scenario`` (a :class:`Scenario`, file path, built-in name, or None for the
    default), ``mode`` (``"train"`` terminates on an out-of-range step when the scenario's
    reward says so; ``"eval"`` always runs the full episode), ``action_mode``
    (``"discrete"`` multiples of b*, or ``"rate"``, a basal rate in mU/min) and ``rewards``
    (a reward registry, e.g. the plugin manager's; the built-in rewards when None) and
    ``guards`` (likewise, for the scenario's guard).

    ``info`` carries the optimal basal rate ``b_star`` [mU/min], the episode ``minute``, and
    after a step the plasma glucose ``bg_mgdl`` at its end, the delivered ``basal_mU_min``
    (the step's mean) and ``guarded_minutes``, the minutes in which the guard overrode it.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        scenario: Scenario | str | Path | None = None,
        mode: Mode = "train",
        action_mode: ActionMode = "discrete",
        rewards: RewardRegistry | None = None,
        guards: GuardRegistry | None = None,
    ):
        self.core = EnvCore(scenario, 1, mode=mode, action_mode=action_mode, rewards=rewards, guards=guards)
        self.scenario = self.core.scenario
        self.observation_space = self.core.single_observation_space
        self.action_space = self.core.single_action_space

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.core.reset(_ALL, [self.np_random])
        return self.core.loop.observation()[0], {"b_star": float(self.core.b_star[0]), "minute": 0}

    def step(self, action):
        reward, terminated, truncated, readings = self.core.step(np.asarray(action))
        info = {
            "b_star": float(self.core.b_star[0]),
            "minute": int(self.core.loop.minute[0]),
            "bg_mgdl": float(readings.bg_mgdl[0, -1]),
            "basal_mU_min": float(readings.basal_mU_min[0]),
            "guarded_minutes": int(readings.guarded[0].sum()),
        }
        return self.core.loop.observation()[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), info
