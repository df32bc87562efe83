"""Training speed of every DQN preset on the real environment (a script, not a test).

For each preset: environment steps per second of the full training loop (one gradient update
per env step at SPEC's batch size 128, after the buffer holds one batch), gradient updates
per second, and the projected time of the default 1e5-step budget. Two references are
measured in the same run: the environment alone (random actions, no learning) and the
``dqn`` preset; every preset is also given as a ratio to ``dqn``.

    python benchmarks/bench_train.py            # 3,000 steps per preset
    python benchmarks/bench_train.py --steps 1000 --presets dqn rainbow
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from apsim.agents.algorithm import DQNPolicy
from apsim.agents.presets import PRESETS
from apsim.envs import T1DVectorEnv
from apsim.scenario import default_scenario
from apsim.agents.loop import configure_torch, train

BUDGET = 100_000


def env_only(steps: int) -> float:
    """Env steps/s of the training env with random actions (no agent)."""
    env = T1DVectorEnv(1, default_scenario())
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 3, size=(steps, 1))
    started = time.perf_counter()
    for a in actions:
        env.step(a)
    return steps / (time.perf_counter() - started)


def preset(name: str, steps: int) -> tuple[float, float]:
    """(env steps/s, updates/s) of the training loop for ``steps`` steps."""
    agent = DQNPolicy(PRESETS[name].config_cls(), default_scenario(), seed=0).learner(steps)
    env = T1DVectorEnv(1, default_scenario())
    result = train(agent, env, steps, seed=0)
    return result.env_steps / result.seconds, result.updates / result.seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--presets", nargs="*", default=list(PRESETS))
    args = parser.parse_args()
    configure_torch(1)
    preset("dqn", 300)  # warm up the simulator kernel and torch
    reference_env = env_only(5000)
    print(f"environment alone: {reference_env:,.0f} env steps/s (random actions, 1 env)")
    print(f"training loop, {args.steps} steps per preset, batch 128, 1 update per env step, 1 torch thread\n")
    print(f"{'preset':<13} {'env steps/s':>12} {'updates/s':>10} {'1e5 steps':>10} {'vs dqn':>7} {'vs env':>7}")
    rows = {name: preset(name, args.steps) for name in args.presets}
    dqn_rate = rows["dqn"][0] if "dqn" in rows else None
    for name, (steps_s, updates_s) in rows.items():
        minutes = BUDGET / steps_s / 60
        ratio = f"{steps_s / dqn_rate:7.2f}" if dqn_rate else "      –"
        print(f"{name:<13} {steps_s:12,.0f} {updates_s:10,.0f} {minutes:8.1f} m {ratio} {steps_s / reference_env:7.3f}")


if __name__ == "__main__":
    main()
