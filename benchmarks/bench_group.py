"""Cost of one gradient update when training seeds together (a script, not a test).

For each preset: milliseconds per update of today's ``DQNAgent`` (the reference) and of the
stacked ``GroupLearner`` with K = 1 and K = K_max members (default 3), with SPEC's batch of
128; for the group also the cost per member, each as a ratio to the reference (the last
column is the cost of K seeds trained together relative to K separate runs).

Then the floor of the K-member update: the matrix products alone (every ``bmm``/``baddbmm``
one update of the group makes, captured with their shapes and strides and replayed on their
own, each still paying PyTorch's per-call cost), in ms and as a share of the whole update;
the number of its other operator calls (elementwise work, reductions, the C51 projection,
noise, Adam; views not counted); and the eager-mode floor, the products plus that many calls
at the cost of one almost empty PyTorch call measured in the same run. A last row sums the
presets: one lockstep step of all their groups.

All learners sample from buffers filled with the same transitions of the real environment
(random actions). Each configuration is timed ``--repeats`` times, interleaved with the
others, and the fastest repeat is reported, so that other jobs on the machine disturb the
comparison as little as possible. One torch thread.

    python benchmarks/bench_group.py
    python benchmarks/bench_group.py --presets dqn rainbow --members 5 --updates 100
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
import time

import numpy as np
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from apsim.agents.algorithm import observation_normalisation
from apsim.agents.distributional import resolve_support
from apsim.agents.dqn import DQNAgent
from apsim.agents.group import GroupLearner
from apsim.agents.loop import configure_torch
from apsim.agents.presets import PRESETS
from apsim.agents.replay import Transitions
from apsim.envs.rewards import builtin_rewards
from apsim.envs.vector import T1DVectorEnv
from apsim.scenario import default_scenario


def collect(steps: int, gamma: float = 0.99, seed: int = 0) -> Transitions:
    """One-step transitions of the default training env under random actions."""
    env = T1DVectorEnv(num_envs=1, scenario=None, mode="train")
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    rows: dict[str, list] = {"obs": [], "action": [], "reward": [], "next_obs": [], "discount": []}
    for _ in range(steps):
        action = rng.integers(0, env.single_action_space.n, 1)
        next_obs, reward, terminated, truncated, infos = env.step(action)
        real_next = infos["final_obs"][0] if infos.get("_final_obs", [False])[0] else next_obs[0]
        rows["obs"].append(obs[0])
        rows["action"].append(int(action[0]))
        rows["reward"].append(float(reward[0]))
        rows["next_obs"].append(real_next)
        rows["discount"].append(0.0 if terminated[0] else gamma)
        obs = next_obs
    return Transitions(
        obs=np.asarray(rows["obs"], np.float32),
        action=np.asarray(rows["action"], np.int64),
        reward=np.asarray(rows["reward"], np.float32),
        next_obs=np.asarray(rows["next_obs"], np.float32),
        discount=np.asarray(rows["discount"], np.float32),
    )


def timer(update, updates: int):
    """A function that makes ``updates`` updates and returns ms per update."""

    def run() -> float:
        started = time.perf_counter()
        for _ in range(updates):
            update()
        return (time.perf_counter() - started) / updates * 1e3

    return run


_PRODUCTS = (torch.ops.aten.bmm.default, torch.ops.aten.baddbmm.default,
             torch.ops.aten.mm.default, torch.ops.aten.addmm.default)


class _CaptureProducts(TorchDispatchMode):
    """Records (op, [(shape, stride) or value per argument]) of every matrix product."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func in _PRODUCTS:
            self.calls.append((func, [(a.shape, a.stride()) if isinstance(a, torch.Tensor) else a for a in args]))
        return func(*args, **(kwargs or {}))


def products_of(update: Callable[[], None]) -> Callable[[], None]:
    """A function that runs the matrix products of one ``update()`` on fresh tensors of the
    same shapes and strides (transposed views stay transposed)."""
    capture = _CaptureProducts()
    with capture:
        update()
    replay = []
    for func, specs in capture.calls:
        args = []
        for spec in specs:
            if isinstance(spec, tuple) and isinstance(spec[0], torch.Size):
                shape, stride = spec
                storage = sum((n - 1) * st for n, st in zip(shape, stride, strict=True)) + 1
                args.append(torch.randn(storage).as_strided(shape, stride))
            else:
                args.append(spec)
        replay.append((func, args))

    def run() -> None:
        for func, args in replay:
            func(*args)

    return run


class _CountCalls(TorchDispatchMode):
    """Counts the operator calls that do work, neither a matrix product nor a view."""

    def __init__(self) -> None:
        super().__init__()
        self.calls = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func not in _PRODUCTS and not func.is_view:
            self.calls += 1
        return func(*args, **(kwargs or {}))


def calls_of(update: Callable[[], None]) -> int:
    """Operator calls of one ``update()`` other than matrix products and views."""
    counter = _CountCalls()
    with counter:
        update()
    return counter.calls


def smallest_call_ms(repeats: int) -> float:
    """The cost of one PyTorch call that does almost nothing (an out-of-place add on 16
    floats: dispatch and one small allocation), fastest of ``repeats``: what every call of
    an update pays at least."""
    x = torch.zeros(16)
    best = float("inf")
    for _ in range(repeats):
        started = time.perf_counter()
        for _ in range(1000):
            x.add(1.0)
        best = min(best, (time.perf_counter() - started))
    return best  # ms per call: seconds per 1000 calls


def measure(name: str, members: int, data: Transitions, updates: int, repeats: int) -> dict[str, float]:
    """Fastest ms per update of the reference agent and of groups of 1 and ``members``."""
    scenario = default_scenario()
    config = resolve_support(PRESETS[name].make_config(), scenario.reward,
                             builtin_rewards().bounds(scenario.reward.kind))  # C51's support from the reward
    shift, scale = observation_normalisation(scenario)
    obs_dim, n_actions = data.obs.shape[1], 3
    agent = DQNAgent(obs_dim, n_actions, config, seed=0, total_steps=100_000, obs_shift=shift, obs_scale=scale)
    agent.observe(data)
    runs = {"agent": timer(agent.update, updates)}
    for k in sorted({1, members}):
        group = GroupLearner(obs_dim, n_actions, config, list(range(k)), 100_000, shift, scale)
        for member in range(k):
            group.observe(member, data)
        runs[f"K={k}"] = timer(group.update, updates)
        if k == members:
            runs["products"] = timer(products_of(group.update), updates)
            calls = calls_of(group.update)
    for run in runs.values():  # warm up
        run()
    best = {key: float("inf") for key in runs}
    for _ in range(repeats):
        for key, run in runs.items():
            best[key] = min(best[key], run())
    best["calls"] = calls
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="*", default=list(PRESETS))
    parser.add_argument("--members", type=int, default=3, help="K of the larger group (default 3)")
    parser.add_argument("--updates", type=int, default=60, help="updates per timed repeat")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--transitions", type=int, default=5000, help="transitions in each buffer")
    args = parser.parse_args()
    configure_torch(1)
    data = collect(args.transitions)
    K = args.members
    call_ms = smallest_call_ms(args.repeats)
    print(f"ms per update, batch 128, 1 torch thread, fastest of {args.repeats} × {args.updates} updates\n")
    print(f"{'preset':<13} {'agent':>7} {'K=1':>7} {'÷agent':>7} {f'K={K}':>7} {'/member':>8} {'÷agent':>7}"
          f" {'products':>9} {'share':>6} {'calls':>6} {'floor':>7} {'share':>6}")
    total = {"update": 0.0, "products": 0.0, "floor": 0.0, "calls": 0}
    for name in args.presets:
        ms = measure(name, K, data, args.updates, args.repeats)
        agent, one, many, products, calls = ms["agent"], ms["K=1"], ms[f"K={K}"], ms["products"], int(ms["calls"])
        floor = products + calls * call_ms
        print(
            f"{name:<13} {agent:7.2f} {one:7.2f} {one / agent:7.2f} {many:7.2f} {many / K:8.2f} {many / K / agent:7.2f}"
            f" {products:9.2f} {products / many:6.0%} {calls:6d} {floor:7.2f} {floor / many:6.0%}"
        )
        total["update"] += many
        total["products"] += products
        total["floor"] += floor
        total["calls"] += calls
    print(f"\n{'sum':<13} {'':>7} {'':>7} {'':>7} {total['update']:7.2f} {'':>8} {'':>7} {total['products']:9.2f}"
          f" {total['products'] / total['update']:6.0%} {total['calls']:6d} {total['floor']:7.2f}"
          f" {total['floor'] / total['update']:6.0%}")
    print(f"\nproducts: the update's bmm/baddbmm calls replayed alone. calls: its other operator calls"
          f" (views not counted).\nfloor: products + calls × {call_ms * 1e3:.2f} µs, the cost of one almost empty"
          f" PyTorch call measured in this run: the least an update written with these calls can cost in eager"
          f" mode.\nThe sum is one lockstep step of every listed preset's K-member group (experiment 1: all"
          f" eight), so 1e5 steps cost at least 1e5 × that sum, spread over the cores.")


if __name__ == "__main__":
    main()
