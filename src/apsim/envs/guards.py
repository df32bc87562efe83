"""Safety guards around any policy (SPEC §3, "Guard"): the contract and the registry.

A guard sits between the policy and the pump, as the safety layer of a real hybrid closed
loop does. Every minute it is handed the rate the policy asked for (already clipped by the
pump) and returns the rate to deliver; after the minute it is handed the new CGM reading.
It sees only what a pump sees: CGM readings, its own delivery record and the programmed
basal rate b*, never the model's state. The policy still chooses its action every control
step; the environment trains and judges the guarded system, records each minute the guard
overrode (``guarded`` in ``bg.csv``) and puts the delivered rates in the observation.

Guards are plugins: ``register_guards(register)`` calls ``register(name, factory, config,
summary)``; a scenario selects one with ``guard: {kind: NAME, ...options}``, whose options
are validated against ``config``.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from pydantic import BaseModel, ValidationError

from apsim.errors import InputError, validation_problems
from apsim.scenario.models import Guard as GuardSettings
from apsim.scenario.models import Scenario


_NAME = re.compile(r"^[a-z][a-z0-9_-]*$")
"""The names guards may take (as algorithms' names): lower-case letters, digits, '-' or '_'."""


@runtime_checkable
class Guard(Protocol):
    """The per-minute safety layer of n patients (arrays of shape (n,))."""

    def reset(self, index: np.ndarray, cgm_mgdl: np.ndarray, b_star: np.ndarray) -> None:
        """Start new episodes for patients ``index``: their first reading [mg/dL] and their
        programmed basal rate b* [mU/min]."""

    def rate(self, requested_mU_min: np.ndarray) -> np.ndarray:
        """The basal rate [mU/min] to deliver over the next minute, given the requested one."""

    def observe(self, cgm_mgdl: np.ndarray) -> None:
        """The reading [mg/dL] at the end of the minute just delivered."""

    def get_state(self) -> dict:
        """The guard's memory (numpy arrays), to checkpoint and resume exactly."""

    def set_state(self, state: dict) -> None:
        """Restore :meth:`get_state`."""


GuardFactory = Callable[[BaseModel, int], Guard]
"""``factory(config, n)``: a guard of n patients with validated options ``config``."""


@dataclass(frozen=True)
class GuardSpec:
    """A registered guard: its name, factory, options model, one-line summary and package."""

    name: str
    factory: GuardFactory
    config: type[BaseModel]
    summary: str
    package: str

    def options(self, values: dict[str, Any]) -> BaseModel:
        """The guard's options validated from a scenario's ``guard`` settings (without
        ``kind``); problems are an InputError with one ``guard.<field>: ...`` line each."""
        try:
            return self.config.model_validate(values)
        except ValidationError as err:
            raise InputError(*validation_problems(err, prefix="guard")) from None


class GuardRegistry:
    """Guards by name. Registering a name twice is an error."""

    def __init__(self) -> None:
        self._specs: dict[str, GuardSpec] = {}

    def register(self, name: str, factory: GuardFactory, config: type[BaseModel], summary: str = "",
                 package: str = "apsim") -> None:
        problems = [] if isinstance(name, str) and _NAME.match(name) else [
            f"guard name {name!r} must be lower-case letters, digits, '-' or '_'"]
        if not callable(factory):
            problems.append(f"guard {name!r}: factory is not callable")
        if not (isinstance(config, type) and issubclass(config, BaseModel)):
            problems.append(f"guard {name!r}: config must be a pydantic model class")
        if name in self._specs:
            problems.append(f"guard {name!r} is already registered by {self._specs[name].package}")
        if problems:
            raise ValueError("; ".join(problems))
        self._specs[name] = GuardSpec(name, factory, config, summary, package)

    def spec(self, name: str) -> GuardSpec:
        try:
            return self._specs[name]
        except KeyError:
            known = ", ".join(self.names()) or "none"
            raise InputError(f"guard.kind: unknown guard {name!r}; known guards: {known}") from None

    def names(self) -> list[str]:
        return sorted(self._specs)

    def specs(self) -> list[GuardSpec]:
        return [self._specs[n] for n in self.names()]

    def __contains__(self, name: object) -> bool:
        return name in self._specs


def builtin_guards() -> GuardRegistry:
    """A new registry holding only the built-in guards (what an env uses when given none)."""
    from apsim.envs.lgs import BUILTIN_GUARDS

    registry = GuardRegistry()
    for name, factory, config, summary in BUILTIN_GUARDS:
        registry.register(name, factory, config, summary)
    return registry


def make_guard(settings: GuardSettings | None, n: int, guards: GuardRegistry | None = None) -> Guard | None:
    """The guard a scenario's ``guard`` settings select, for n patients (None when off)."""
    if settings is None:
        return None
    spec = (guards if guards is not None else builtin_guards()).spec(settings.kind)
    return spec.factory(spec.options(settings.options), n)


def resolve_guard(scenario: Scenario, guards: GuardRegistry | None = None) -> Scenario:
    """``scenario`` with its guard's options validated and every default written out, so that
    a run's record names the guard in full (unchanged when the guard is off).

    Raises:
        InputError: an unknown guard, or options its config rejects (one line each).
    """
    if scenario.guard is None:
        return scenario
    spec = (guards if guards is not None else builtin_guards()).spec(scenario.guard.kind)
    options = spec.options(scenario.guard.options).model_dump(mode="json")
    return scenario.model_copy(update={"guard": GuardSettings(kind=spec.name, **options)})
