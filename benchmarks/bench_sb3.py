"""apsim's ``dqn`` against Stable-Baselines3's DQN (``sb3-dqn``), same env and settings, same run.

Run ``python benchmarks/bench_sb3.py`` (needs ``pip install -e plugins/apsim-sb3``;
``--steps`` per seed, default 10,000; ``--seeds`` of the group, default 3). It trains, in
this process and one torch thread, on the default scenario with checkpoints and evaluation
curves off:

- ``sb3-dqn`` for one seed (the reference: SB3's DQN on apsim's env through
  ``apsim.integrations.sb3``, with apsim ``dqn``'s network, batch, buffer, learning rate,
  target interval and ε schedule);
- apsim's ``dqn`` for one seed, and for ``--seeds`` seeds trained together (``--seeds 0,1,2``).

It prints the wall time of each and the speed-up per seed over SB3 (issue 10's row
"apsim dqn vs SB3 DQN": goal 3× at K = 3). Both learners make one gradient update per env
step of batch 128 once the buffer holds a batch, so the comparison is per update as much as
per step. A first short run of each warms caches (numba's kernels) before timing.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import apsim_sb3.plugin

from apsim.agents.loop import configure_torch
from apsim.plugins import collect_algorithms, make_plugin_manager
from apsim.runs.train import train_group
from apsim.scenario import default_scenario


def timed(spec, steps: int, seeds: list[int], folder: Path) -> float:
    outs = [folder / f"{spec.name}-{len(seeds)}-{seed}" for seed in seeds]
    started = time.perf_counter()
    train_group(spec, spec.make_config(), default_scenario(), steps=steps, seeds=seeds, outs=outs,
                checkpoint_every=None, eval_every=None)
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10_000, help="env steps per seed")
    parser.add_argument("--seeds", type=int, default=3, help="seeds trained together by apsim (K)")
    args = parser.parse_args()
    configure_torch(1)
    registry = collect_algorithms(make_plugin_manager(plugins=[apsim_sb3.plugin], autoload=False))
    sb3, dqn = registry.get("sb3-dqn"), registry.get("dqn")
    group = list(range(args.seeds))
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        for spec in (sb3, dqn):
            timed(spec, 300, [0], folder / "warm")
        reference = timed(sb3, args.steps, [0], folder)
        single = timed(dqn, args.steps, [0], folder)
        together = timed(dqn, args.steps, group, folder)
    K = args.seeds
    print(f"{args.steps} env steps per seed, default scenario, 1 torch thread\n")
    print(f"{'learner':<36} {'wall [s]':>9} {'per seed [s]':>13} {'speed-up':>9}")
    print(f"{'sb3-dqn, 1 seed (reference)':<36} {reference:>9.1f} {reference:>13.1f} {1.0:>9.2f}")
    print(f"{'apsim dqn, 1 seed':<36} {single:>9.1f} {single:>13.1f} {reference / single:>9.2f}")
    print(f"{f'apsim dqn, {K} seeds together':<36} {together:>9.1f} {together / K:>13.1f} "
          f"{reference / (together / K):>9.2f}")


if __name__ == "__main__":
    main()
