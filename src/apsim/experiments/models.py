"""The experiment file schema (SPEC §2, "An experiment file"), validated like scenarios."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, field_validator

from apsim.errors import InputError
from apsim.scenario import Scenario, builtin_names, load_scenario, read_mapping, validate_model


SLUG_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$"


def _safe_slug(value: str) -> str:
    """A name that becomes one path component: no separators, no '..', not absolute."""
    if ".." in value:
        raise ValueError("must not contain '..'")
    return value


Slug = Annotated[str, Field(pattern=SLUG_PATTERN), AfterValidator(_safe_slug)]
"""A name used as a file name: 1-100 letters, digits, '.', '_' or '-', starting with a letter
or digit (so no '/', no '..' and nothing absolute)."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Overrides(_Strict):
    """Hyperparameters for every learning algorithm (``all``) and per algorithm (``per_algo``)."""

    all: dict[str, Any] = Field(default_factory=dict)
    per_algo: dict[str, dict[str, Any]] = Field(default_factory=dict)

    def for_algo(self, name: str) -> dict[str, Any]:
        return {**self.all, **self.per_algo.get(name, {})}


class Evaluation(_Strict):
    """How every agent is judged: episodes, evaluation seed, and bolus-skip probabilities."""

    episodes: Annotated[int, Field(ge=1)] = 100
    seed: Annotated[int, Field(ge=0)] = 1000
    skip_probs: list[Annotated[float, Field(ge=0, le=1)]] = Field(default_factory=lambda: [0.0], min_length=1)


class Experiment(_Strict):
    """One study: every algorithm × seed is trained (if it learns) and evaluated."""

    name: Slug = Field(description="Names the output directory runs/<name>/: letters, digits, '.', '_' or '-'.")
    scenario: str = Field(description="A path relative to the experiment file, or a built-in scenario name.")
    algorithms: list[str] = Field(min_length=1)
    seeds: list[Annotated[int, Field(ge=0)]] = Field(default_factory=lambda: [0, 1, 2], min_length=1)
    steps: Annotated[int, Field(ge=1)] = 100_000
    overrides: Overrides = Field(default_factory=Overrides)
    evaluation: Evaluation = Field(default_factory=Evaluation)
    reuse: Slug | None = Field(
        default=None,
        description="Name of an experiment whose output sits beside this one; its finished "
        "training runs are reused when their configuration matches.",
    )

    @field_validator("algorithms", "seeds")
    @classmethod
    def _unique(cls, value: list) -> list:
        if len(set(value)) != len(value):
            raise ValueError("entries must be unique")
        return value


def set_dotted(data: dict[str, Any], dotted: str, value: Any) -> None:
    """Set ``data["a"]["b"] = value`` for ``"a.b"``, creating intermediate mappings."""
    parts = dotted.split(".")
    node = data
    for part in parts[:-1]:
        child = node.get(part)
        if not isinstance(child, dict):
            child = {}
            node[part] = child
        node = child
    node[parts[-1]] = value


def load_experiment(path: Path, assignments: dict[str, Any] | None = None) -> tuple[Experiment, Scenario]:
    """The experiment in ``path`` with dotted ``--set`` assignments applied, and its scenario."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"experiment file {path} not found")  # anything else read_mapping refuses by name
    data = read_mapping(path)
    for key, value in (assignments or {}).items():
        set_dotted(data, key, value)
    experiment = validate_model(Experiment, data, str(path))
    scenario_path = path.parent / experiment.scenario
    if scenario_path.is_file():
        scenario = load_scenario(scenario_path)
    elif experiment.scenario in builtin_names():
        scenario = load_scenario(experiment.scenario)
    else:
        raise InputError(f"• scenario: {experiment.scenario!r} is neither a file next to {path.name} nor a built-in scenario")
    return experiment, scenario
