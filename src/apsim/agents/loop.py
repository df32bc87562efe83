"""The training loop of the DQN family over a gymnasium 1.x vector env.

Per vector step (Mnih et al. 2015, Alg. 1, batched over N sub-envs):

1. act on the current observations (ε-greedy or noisy-greedy);
2. step the vector env (``autoreset_mode`` SAME_STEP: the observation returned for an env
   whose episode ended is already the first one of its next episode, and its final
   observation is in ``infos["final_obs"]``, masked by ``infos["_final_obs"]``);
3. feed the n-step accumulator with the true next observations, store what it emits;
4. record the episodes that ended;
5. once the buffer holds ``learning_starts`` transitions, make N × ``updates_per_step``
   gradient updates (one env step = one sub-env transition).

Checkpoints hold everything the run depends on (agent, loop counters, episodes so far,
pending n-step transitions, current observations and the env's own ``get_state()``), as
tensors and plain Python values, so ``torch.load(path, weights_only=True)`` reads them and
a resumed run reproduces the uninterrupted one exactly.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import torch

from apsim.agents.nstep import NStepAccumulator
from apsim.errors import InputError
from apsim.policy.contract import CURVE_COLUMNS

__all__ = ["CURVE_COLUMNS", "TrainResult", "configure_torch", "final_observations", "train"]

LOOP_STATE_FORMAT = 2

EpisodeRow = dict[str, float | int]
ProgressFn = Callable[[int, int, float], None]


class Agent(Protocol):
    """What the loop needs from an agent (:class:`~apsim.agents.dqn.DQNAgent` provides it)."""

    obs_dim: int
    config: Any
    ready: bool

    def act(self, obs: np.ndarray, explore: bool = True) -> np.ndarray: ...
    def observe(self, transitions: Any, env_steps: int | None = None) -> None: ...
    def update(self) -> dict[str, float]: ...
    def state_dict(self) -> dict[str, Any]: ...
    def load_state_dict(self, state: dict[str, Any]) -> None: ...


@dataclass
class TrainResult:
    """Outcome of :func:`train`.

    Attributes:
        curve: one row per finished episode, keys :data:`CURVE_COLUMNS`
            (``step`` = total env steps when the episode ended).
        env_steps: env steps taken in total (a multiple of the vector width, so it may
            exceed the requested budget by less than one vector step).
        episodes: episodes finished in the whole run (a resumed run counts those before).
        updates: gradient updates made.
        seconds: wall-clock time of this call.
    """

    curve: list[EpisodeRow] = field(default_factory=list)
    env_steps: int = 0
    episodes: int = 0
    updates: int = 0
    seconds: float = 0.0


def configure_torch(threads: int = 1) -> None:
    """Run torch with ``threads`` intra-op threads (1 by default: results and speed do not
    depend on how many runs share the machine, SPEC §5)."""
    torch.set_num_threads(threads)


def final_observations(next_obs: np.ndarray, infos: dict[str, Any]) -> np.ndarray:
    """The true next observation of each env: ``final_obs`` where an episode just ended.

    Accepts ``infos["final_obs"]`` as an object array of per-env observations (gymnasium's
    SyncVectorEnv) or as a 2-D array.
    """
    mask = infos.get("_final_obs")
    if mask is None or not np.any(mask):
        return next_obs
    final = infos["final_obs"]
    real = np.array(next_obs, copy=True)
    for i in np.flatnonzero(mask):
        real[i] = final[i]
    return real


def _require_env_state(vec_env: Any, method: str, why: str) -> None:
    if not callable(getattr(vec_env, method, None)):
        raise TypeError(
            f"{type(vec_env).__name__} has no {method}(); {why} needs a vector env that "
            "implements get_state() and set_state()"
        )


def train(
    agent: Agent,
    vec_env: Any,
    total_steps: int,
    *,
    seed: int | None = None,
    on_episode: Callable[[EpisodeRow], None] | None = None,
    checkpoint_every: int | None = None,
    on_checkpoint: Callable[[dict[str, Any]], None] | None = None,
    resume_state: dict[str, Any] | None = None,
    progress: ProgressFn | None = None,
    progress_every: int | None = None,
) -> TrainResult:
    """Train ``agent`` on ``vec_env`` for ``total_steps`` env steps.

    Args:
        agent: a DQN-family agent.
        vec_env: a gymnasium 1.x ``VectorEnv`` with ``autoreset_mode`` SAME_STEP.
        total_steps: budget in env steps (sub-env transitions), counted from the start of
            the run (a resumed run continues up to the same budget).
        seed: passed to the first ``vec_env.reset(seed=...)`` (not used when resuming).
        on_episode: called with each finished episode's row.
        checkpoint_every: build a full resumable state every this many env steps and pass
            it to ``on_checkpoint``. Needs ``vec_env.get_state()``.
        on_checkpoint: receives the state dict (e.g. to ``torch.save`` it).
        resume_state: a state from ``on_checkpoint``: restores agent, env (via
            ``vec_env.set_state``), counters, pending n-step transitions. The learning curve
            is not part of it (the run keeps it); ``TrainResult.curve`` then holds the
            episodes of this call, numbered on from the checkpoint's.
        progress: called as ``progress(steps_done, episodes_done, recent_return)`` every
            ``progress_every`` env steps (default: 1 % of the budget) and at the end;
            ``recent_return`` is the mean of the last 10 returns (NaN before any).
    """
    if checkpoint_every is not None:
        if checkpoint_every < 1:
            raise ValueError("checkpoint_every must be >= 1")
        if on_checkpoint is None:
            raise ValueError("checkpoint_every needs an on_checkpoint callback")
        _require_env_state(vec_env, "get_state", "checkpointing")
    if resume_state is not None:
        _require_env_state(vec_env, "set_state", "resuming")

    started = time.perf_counter()
    n_envs = int(vec_env.num_envs)
    cfg = agent.config
    nstep = NStepAccumulator(n_envs, cfg.n_step, cfg.gamma, agent.obs_dim)
    curve: list[EpisodeRow] = []

    if resume_state is None:
        obs, _ = vec_env.reset(seed=seed)
        steps = 0
        ep_return = np.zeros(n_envs, np.float64)
        ep_length = np.zeros(n_envs, np.int64)
        updates = 0
    else:
        try:
            loop = resume_state["loop"]
            if loop["format"] != LOOP_STATE_FORMAT or loop["n_envs"] != n_envs:
                raise ValueError("format or number of envs differs")
            agent.load_state_dict(resume_state["agent"])
            vec_env.set_state(resume_state["env"])
            nstep.load_state_dict(resume_state["nstep"])
            obs = loop["obs"].numpy().copy()
            steps = int(loop["steps"])
            ep_return = loop["ep_return"].numpy().copy()
            ep_length = loop["ep_length"].numpy().copy()
            updates = int(loop["updates"])
            episodes = int(loop["episodes"])
            recent_returns = [float(r) for r in loop["recent"]]
        except (KeyError, TypeError, ValueError, IndexError, AttributeError, RuntimeError) as err:
            detail = " ".join(str(err).split())[:120]
            raise InputError(f"checkpoint: not a state this agent saved ({type(err).__name__}: {detail})") from None

    first_episode = 0 if resume_state is None else episodes
    recent = deque([] if resume_state is None else recent_returns, maxlen=10)
    every = progress_every or max(total_steps // 100, 1)
    next_progress = (steps // every + 1) * every
    next_checkpoint = None if checkpoint_every is None else (steps // checkpoint_every + 1) * checkpoint_every
    updates_per_vector_step = n_envs * cfg.updates_per_step

    while steps < total_steps:
        actions = agent.act(obs, explore=True)
        next_obs, reward, terminated, truncated, infos = vec_env.step(actions)
        real_next = final_observations(next_obs, infos)
        agent.observe(nstep.push(obs, actions, reward, real_next, terminated, truncated), env_steps=n_envs)
        steps += n_envs
        ep_return += reward
        ep_length += 1

        for i in np.flatnonzero(np.logical_or(terminated, truncated)):
            row: EpisodeRow = {
                "episode": first_episode + len(curve),
                "step": steps,
                "return": float(ep_return[i]),
                "length": int(ep_length[i]),
            }
            curve.append(row)
            recent.append(row["return"])
            ep_return[i] = 0.0
            ep_length[i] = 0
            if on_episode is not None:
                on_episode(row)

        if agent.ready:
            for _ in range(updates_per_vector_step):
                agent.update()
            updates += updates_per_vector_step
        obs = next_obs

        if next_checkpoint is not None and steps >= next_checkpoint:
            on_checkpoint(  # type: ignore[misc]
                {
                    "agent": agent.state_dict(),
                    "env": vec_env.get_state(),
                    "nstep": nstep.state_dict(),
                    "loop": {
                        "format": LOOP_STATE_FORMAT,
                        "n_envs": n_envs,
                        "steps": steps,
                        "updates": updates,
                        "obs": torch.from_numpy(np.array(obs, copy=True)),
                        "ep_return": torch.from_numpy(ep_return.copy()),
                        "ep_length": torch.from_numpy(ep_length.copy()),
                        "episodes": first_episode + len(curve),
                        "recent": list(recent),
                    },
                }
            )
            next_checkpoint = (steps // checkpoint_every + 1) * checkpoint_every  # type: ignore[operator]

        if progress is not None and (steps >= next_progress or steps >= total_steps):
            progress(steps, first_episode + len(curve), _mean(recent))
            next_progress = (steps // every + 1) * every

    return TrainResult(
        curve=curve,
        env_steps=steps,
        episodes=first_episode + len(curve),
        updates=updates,
        seconds=time.perf_counter() - started,
    )


def _mean(values: deque) -> float:
    return float(np.mean(values)) if values else float("nan")
