"""apsim's batched environment as a Stable-Baselines3 ``VecEnv`` (needs the ``sb3`` extra).

:class:`ApsimVecEnv` wraps a :class:`apsim.envs.vector.T1DVectorEnv` (N patients simulated
in one array computation, gymnasium 1.x's ``VectorEnv`` with same-step autoreset) so that
any SB3 algorithm can train on it directly, without ``DummyVecEnv`` and one Python env per
patient. It follows SB3's ``VecEnv`` conventions, as ``DummyVecEnv`` implements them:

- ``reset()`` returns the observations only, shape ``(num_envs, obs_dim)`` float32; the
  reset infos (each patient's optimal basal rate ``b_star`` [mU/min]) are in
  ``reset_infos``. The seeds set by :meth:`ApsimVecEnv.seed` (sub-env i gets seed + i, as
  gymnasium seeds a vector env) and the options of ``set_options`` are used by the next
  ``reset()`` only.
- ``step_wait()`` returns ``(obs, rewards, dones, infos)``: rewards float32, dones bool
  (terminated or truncated), infos a list of one dict per sub-env. A finished episode is
  reset in the same step, so ``obs[i]`` is already the first observation of its next
  episode and the last one of the finished episode is ``infos[i]["terminal_observation"]``.
  ``infos[i]["TimeLimit.truncated"]`` is ``truncated and not terminated`` on every step, so
  that SB3 bootstraps from the terminal observation after a time limit (DQN's replay
  buffer's ``handle_timeout_termination``, PPO's value bootstrap) and not after an
  out-of-range termination.
- every info also carries the plasma glucose ``bg_mgdl`` at the end of the step [mg/dL],
  the delivered basal rate ``basal_mU_min`` (the step's mean) [mU/min] and
  ``guarded_minutes``, the minutes in which the scenario's guard overrode the policy.

Units as everywhere in apsim: the observation holds CGM readings [mg/dL] and delivered
basal rates [mU/min] (then the scenario's extras), a discrete action indexes
``scenario.control.actions`` (multiples of each patient's b*), a ``rate`` action is the
basal rate [mU/min]. The sub-environments are rows of one batched env, not separate
objects: ``get_attr``, ``set_attr`` and ``env_method`` act on the batched env once.

This is the only module of apsim that imports ``stable_baselines3``; nothing in apsim
imports it, so a core install never needs SB3.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn

from apsim.artifacts.checkpoint import to_safe_tree
from apsim.envs.core import OBS_MAX_MGDL, ActionMode, Mode
from apsim.envs.guards import GuardRegistry
from apsim.envs.observation import observation_bounds
from apsim.envs.rewards import RewardRegistry
from apsim.envs.vector import T1DVectorEnv
from apsim.episode.seeding import training_env_seed
from apsim.scenario import Scenario

__all__ = ["ApsimVecEnv", "make_vec_env", "scenario_spaces"]


def scenario_spaces(scenario: Scenario, action_mode: ActionMode = "discrete") -> tuple[spaces.Box, spaces.Space]:
    """The single observation and action spaces of ``scenario``'s environment, without building one.

    An SB3 policy can be rebuilt from them (to load weights for evaluation) without an env,
    whose reward might come from a plugin the caller has no registry for. The observation
    space is a float32 ``Box`` (CGM in mg/dL, rates in mU/min, then the extras); the action
    space ``Discrete(len(control.actions))``, or a ``Box`` of rates in
    [0, ``pump.max_basal_mU_min``] mU/min for ``action_mode="rate"``. They equal the spaces
    of :class:`~apsim.envs.vector.T1DVectorEnv` (a test checks it).
    """
    low, high = observation_bounds(scenario, OBS_MAX_MGDL)
    observation = spaces.Box(low=low, high=high, dtype=np.float32)
    if action_mode == "discrete":
        return observation, spaces.Discrete(len(scenario.control.actions))
    return observation, spaces.Box(low=0.0, high=scenario.pump.max_basal_mU_min, shape=(1,), dtype=np.float32)


class ApsimVecEnv(VecEnv):
    """A :class:`~apsim.envs.vector.T1DVectorEnv` behind SB3's ``VecEnv`` interface (see the module).

    ``venv`` is the wrapped batched env; ``num_envs`` and the spaces are its own (SB3's
    ``observation_space`` and ``action_space`` are gymnasium's ``single_*`` spaces).
    """

    def __init__(self, venv: T1DVectorEnv):
        self.venv = venv  # before VecEnv.__init__, which reads render_mode through get_attr
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)
        self._actions: np.ndarray | None = None

    @classmethod
    def from_session(cls, session: Any, num_envs: int = 1, action_mode: ActionMode = "discrete") -> ApsimVecEnv:
        """The training env of an :class:`apsim.policy.TrainingSession` (``session.make_env``:
        training mode, the run's rewards and guards), seeded for its first reset with
        ``training_env_seed(session.seed)`` so that training streams stay apart from
        evaluation streams (docs/plugins.md)."""
        env = cls(session.make_env(num_envs=num_envs, action_mode=action_mode))
        env.seed(training_env_seed(session.seed))
        return env

    # ------------------------------------------------------------------ the VecEnv protocol
    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed the next ``reset()``: sub-env i gets ``seed + i`` (as ``T1DVectorEnv.reset(seed=seed)``
        seeds it, and as gymnasium seeds a vector env); None draws a seed from numpy's global
        generator, as every SB3 ``VecEnv`` does. Returns the seeds."""
        return super().seed(seed)

    def reset(self) -> VecEnvObs:
        """Reset every patient; the observations, shape ``(num_envs, obs_dim)`` float32."""
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        options = self._options[0] if self._options[0] else None
        if any(o != self._options[0] for o in self._options):
            raise ValueError("the sub-environments of an ApsimVecEnv share one batched env: give them the same options")
        obs, info = self.venv.reset(seed=seeds, options=options)
        self.reset_infos = [{"b_star": float(b)} for b in info["b_star"]]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        """Step every patient one control step (``control.step_min`` minutes); see the module."""
        if self._actions is None:
            raise RuntimeError("step_wait() without step_async()")
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        self._actions = None
        infos: list[dict[str, Any]] = [
            {
                "bg_mgdl": float(info["bg_mgdl"][i]),
                "basal_mU_min": float(info["basal_mU_min"][i]),
                "guarded_minutes": int(info["guarded_minutes"][i]),
                "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
            }
            for i in range(self.num_envs)
        ]
        if "_final_obs" in info:
            b_star = self.venv.core.b_star
            for i in np.flatnonzero(info["_final_obs"]):
                infos[i]["terminal_observation"] = info["final_obs"][i]
                self.reset_infos[i] = {"b_star": float(b_star[i])}
        dones = np.logical_or(terminated, truncated)
        return obs, np.asarray(reward, dtype=np.float32), dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The batched env's attribute, once per requested sub-env (they share it)."""
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute of the batched env; it is shared, so only for every sub-env at once."""
        if sorted(self._get_indices(indices)) != list(range(self.num_envs)):
            raise ValueError(f"{attr_name!r} is an attribute of the one batched env: set it for every sub-env")
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        """Call the batched env's method once; its result is returned for each requested sub-env."""
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        """False for each sub-env: they are rows of the batched env, never inside a gymnasium wrapper."""
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """apsim's env does not render (its ``render_mode`` is None): one None per sub-env, as
        ``DummyVecEnv`` returns without an ``rgb_array`` render mode."""
        warnings.warn("apsim's environment does not render; use the run's bg.csv and figures instead",
                      stacklevel=2)
        return [None for _ in range(self.num_envs)]

    def render(self, mode: str | None = None) -> np.ndarray | None:
        """Nothing to render (SB3's base class warns and returns None without a render mode)."""
        return super().render(mode=mode)

    # ------------------------------------------------------------------ checkpointing
    def get_state(self) -> dict:
        """The batched env's complete state (:meth:`T1DVectorEnv.get_state`: episodes and
        generators) with its numpy arrays as tensors, so that ``torch.save`` writes it and
        ``torch.load(weights_only=True)`` reads it back (the generators' states are dicts of
        Python ints). Imports torch."""
        return to_safe_tree(self.venv.get_state())

    def set_state(self, state: dict) -> None:
        """Continue exactly from a state of :meth:`get_state` (tensors or numpy arrays)."""
        self.venv.set_state(state)


def make_vec_env(
    scenario: Scenario | str | Path | None = None,
    num_envs: int = 1,
    action_mode: ActionMode = "discrete",
    rewards: RewardRegistry | None = None,
    guards: GuardRegistry | None = None,
    seed: int | None = None,
    mode: Mode = "train",
) -> ApsimVecEnv:
    """An :class:`ApsimVecEnv` of ``num_envs`` patients of ``scenario`` (a Scenario, a file,
    a built-in name, or None for the default scenario).

    ``mode="train"`` ends episodes early when the scenario's ``reward.terminate`` says so;
    ``"eval"`` always runs the full ``duration_min``. ``action_mode`` is ``"discrete"``
    (indices into ``control.actions``, multiples of b*) or ``"rate"`` (basal rates in
    mU/min). ``rewards`` and ``guards`` are the registries of a plugin manager (the built-ins
    when None). ``seed`` seeds the first ``reset()`` (sub-env i gets seed + i); None leaves
    the generators unseeded.
    """
    env = ApsimVecEnv(T1DVectorEnv(num_envs=num_envs, scenario=scenario, mode=mode, action_mode=action_mode,
                                   rewards=rewards, guards=guards))
    if seed is not None:
        env.seed(seed)
    return env
