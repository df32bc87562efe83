"""The batched vector environment of ``apsim/T1D-v0``: N patients in one array computation.

Sub-environment i behaves exactly like a :class:`~apsim.envs.t1d.T1DEnv` reset with the i-th
seed: it owns a generator seeded the same way gymnasium seeds ``Env.np_random``. Finished
episodes are reset in the same step (``AutoresetMode.SAME_STEP``); their last observation is
in ``infos["final_obs"]`` (masked by ``infos["_final_obs"]``).

It is the ``vector_entry_point`` of ``apsim/T1D-v0``: ``gymnasium.make_vec("apsim/T1D-v0",
num_envs=N, scenario=..., mode=..., action_mode=...)`` builds it (after ``import apsim``, or
with the id ``"apsim:apsim/T1D-v0"``); keyword arguments are this class's.

``info`` of :meth:`reset`:

- ``b_star``: each patient's optimal basal rate b* [mU/min], float64, shape (N,).

``infos`` of :meth:`step`, every step, about the step just taken (for a sub-env whose
episode ended, about that episode's last step, before it was reset):

- ``bg_mgdl``: plasma glucose at the end of the step [mg/dL], float64, (N,);
- ``basal_mU_min``: the basal rate delivered, after the pump's clipping and the guard,
  averaged over the step [mU/min], float64, (N,);
- ``guarded_minutes``: minutes of the step in which the scenario's guard overrode the
  requested rate (0 without a guard), int64, (N,);

and only on a step where at least one episode ended (terminated or truncated):

- ``final_obs``: object array (N,); entry i is the last observation of sub-env i's
  finished episode (float32, (obs_dim,)) where ``_final_obs[i]``, None elsewhere;
- ``_final_obs``: bool (N,), which sub-envs finished (the returned observation of those
  is already the first of their next episode).

b* is not repeated in the step's ``infos``: with a cohort scenario an autoreset can start
another patient in a sub-env, whose b* is then in ``self.core.b_star`` [mU/min], (N,).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from apsim.envs.core import ActionMode, EnvCore, Mode
from apsim.envs.guards import GuardRegistry
from apsim.envs.rewards import RewardRegistry
from apsim.scenario import Scenario


class T1DVectorEnv(VectorEnv):
    """``num_envs`` patients of one scenario, stepped together. Arguments as :class:`T1DEnv`."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        scenario: Scenario | str | Path | None = None,
        mode: Mode = "train",
        action_mode: ActionMode = "discrete",
        rewards: RewardRegistry | None = None,
        record: bool = False,
        guards: GuardRegistry | None = None,
    ):
        if num_envs < 1:
            raise ValueError("num_envs must be at least 1")
        self.num_envs = num_envs
        self.core = EnvCore(scenario, num_envs, mode=mode, action_mode=action_mode, rewards=rewards, record=record,
                            guards=guards)
        self.scenario = self.core.scenario
        self.single_observation_space = self.core.single_observation_space
        self.single_action_space = self.core.single_action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._rngs: list[np.random.Generator] = [seeding.np_random()[0] for _ in range(num_envs)]
        self._all = np.arange(num_envs)

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        """Reset every patient. ``seed`` is an int (sub-env i gets seed + i) or a list."""
        if seed is not None:
            seeds = [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"expected {self.num_envs} seeds, got {len(seeds)}")
            self._rngs = [seeding.np_random(s)[0] for s in seeds]
        if options and "rngs" in options:
            self._rngs = list(options["rngs"])
        self.core.reset(self._all, self._rngs)
        return self.core.loop.observation(), {"b_star": self.core.b_star.copy()}

    def step(self, actions):
        reward, terminated, truncated, readings = self.core.step(actions)
        infos: dict[str, Any] = {
            "bg_mgdl": readings.bg_mgdl[:, -1].copy(),
            "basal_mU_min": readings.basal_mU_min.copy(),
            "guarded_minutes": readings.guarded.sum(axis=1),
        }
        obs = self.core.loop.observation()
        done = terminated | truncated
        if done.any():
            index = np.flatnonzero(done)
            final_obs = np.empty(self.num_envs, dtype=object)
            for i in index:
                final_obs[i] = obs[i].copy()
            infos["final_obs"] = final_obs
            infos["_final_obs"] = done.copy()
            self.core.reset(index, [self._rngs[i] for i in index])
            obs = self.core.loop.observation()
        return obs, reward, terminated, truncated, infos

    def get_state(self) -> dict:
        """The complete state (episodes and generators), to checkpoint and resume exactly."""
        return {
            "loop": self.core.loop.get_state(),
            "steps": self.core.steps.copy(),
            "rngs": [rng.bit_generator.state for rng in self._rngs],
        }

    def set_state(self, state: dict) -> None:
        self.core.loop.set_state(state["loop"])
        self.core.steps[:] = np.asarray(state["steps"])
        for rng, rng_state in zip(self._rngs, state["rngs"], strict=True):
            rng.bit_generator.state = rng_state
