"""The hooks apsim plugins implement.

The project name ``apsim`` is the hookspec marker, the hookimpl marker and the entry-point
group. Hooks receive a ``register`` callback rather than returning values, so one plugin can
register any number of things and the registry checks each one.
"""

from __future__ import annotations

import pluggy

from apsim import hookimpl  # noqa: F401  (the root's marker: ``pluggy.HookimplMarker("apsim")``)

PROJECT_NAME = "apsim"

hookspec = pluggy.HookspecMarker(PROJECT_NAME)


@hookspec
def register_algorithms(register) -> None:
    """Register algorithms by calling
    ``register(name, factory, config, summary, kind="baseline" | "learning", requires=())``.

    ``factory(config, scenario, seed)`` returns an :class:`apsim.policy.Policy` (a
    :class:`apsim.policy.TrainablePolicy` when ``kind="learning"``). ``config`` is a pydantic
    model class with ``extra="forbid"`` whose defaults are the algorithm's defaults; ``apsim
    train --set key=value`` is validated against it. ``summary`` is one line. ``requires``
    names the distributions (e.g. ``"stable-baselines3"``) whose versions every run's
    ``config.json`` records beside apsim's and the plugins'.
    """


@hookspec
def register_rewards(register) -> None:
    """Register rewards by calling ``register(name, fn, summary, bounds=(r_min, r_max))``.

    ``fn(cgm_mgdl, settings)`` maps the CGM readings of one step, shape (n, step_min) in mg/dL,
    and the scenario's ``reward`` settings to rewards of shape (n,). Scenarios then select it
    with ``reward: {kind: name}``. ``bounds`` are the least and greatest reward one step can
    get (default None: unbounded); C51's support is derived from them, so a reward without
    bounds needs explicit ``v_min``/``v_max`` for the distributional presets.
    """


@hookspec
def register_guards(register) -> None:
    """Register safety guards by calling ``register(name, factory, config, summary)``.

    ``factory(options, n)`` returns an :class:`apsim.envs.guards.Guard` for n patients, with
    ``options`` an instance of ``config``, a pydantic model class (``extra="forbid"``) whose
    defaults are the guard's defaults. Scenarios then select it with ``guard: {kind: name,
    ...options}`` and ``apsim train|evaluate --guard name``.
    """
