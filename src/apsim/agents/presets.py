"""The eight named algorithms of SPEC §4, as presets of the DQN family.

Each preset is a pydantic subclass of :class:`~apsim.agents.config.DQNFamilyConfig` that
changes defaults only: it inherits validation and ``extra="forbid"``, and every switch can
still be overridden (``RainbowConfig(n_step=1)`` is valid). A field a preset changes is the
family's field with another default (:func:`preset_default`), so it keeps its bounds and its
description.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pydantic.fields import FieldInfo

from apsim.agents.config import DQNFamilyConfig


def preset_default(name: str, value: Any) -> Any:
    """The family's field ``name`` with the default ``value``: its bounds and description stay.

    (A subclass that writes ``n_step: int = 3`` would replace the field, and lose ``ge=1``.)
    """
    return FieldInfo.merge_field_infos(DQNFamilyConfig.model_fields[name], default=value)


class DQNConfig(DQNFamilyConfig):
    """DQN (Mnih et al. 2015): MLP 34→64→64→64→64→n_actions, hard target copy, ε-greedy."""


class DDQNConfig(DQNFamilyConfig):
    """Double DQN (van Hasselt et al. 2016): online net selects, target net evaluates."""

    double: bool = preset_default("double", True)


class DuelingConfig(DQNFamilyConfig):
    """Dueling DQN (Wang et al. 2016): two streams of 4 layers, V + A − mean(A)."""

    dueling: bool = preset_default("dueling", True)


class DuelingDDQNConfig(DQNFamilyConfig):
    """Dueling + double DQN."""

    dueling: bool = preset_default("dueling", True)
    double: bool = preset_default("double", True)


class PERConfig(DQNFamilyConfig):
    """Prioritized replay (Schaul et al. 2016), α = 0.6, β 0.4 → 1, on dueling + double."""

    dueling: bool = preset_default("dueling", True)
    double: bool = preset_default("double", True)
    prioritized: bool = preset_default("prioritized", True)


class NoisyConfig(DQNFamilyConfig):
    """NoisyNet (Fortunato et al. 2018) in every linear layer, on dueling + double + PER."""

    dueling: bool = preset_default("dueling", True)
    double: bool = preset_default("double", True)
    prioritized: bool = preset_default("prioritized", True)
    noisy: bool = preset_default("noisy", True)


class CategoricalConfig(DQNFamilyConfig):
    """C51 (Bellemare et al. 2017): 51 atoms, layers 1–2 plain, 3–4 and output noisy, no ε."""

    distributional: bool = preset_default("distributional", True)
    noisy: bool = preset_default("noisy", True)
    plain_layers: int = preset_default("plain_layers", 2)


class RainbowConfig(DQNFamilyConfig):
    """Rainbow (Hessel et al. 2018): dueling + double + PER + noisy + C51 + 3-step returns.

    One plain shared layer before the dueling split, then 3 noisy layers per stream (2
    hidden + the stream's output layer).
    """

    dueling: bool = preset_default("dueling", True)
    double: bool = preset_default("double", True)
    prioritized: bool = preset_default("prioritized", True)
    noisy: bool = preset_default("noisy", True)
    distributional: bool = preset_default("distributional", True)
    n_step: int = preset_default("n_step", 3)
    hidden_layers: int = preset_default("hidden_layers", 3)
    shared_layers: int = preset_default("shared_layers", 1)
    plain_layers: int = preset_default("plain_layers", 1)


@dataclass(frozen=True)
class PresetSpec:
    """A named preset: its config class and a one-line summary for ``apsim algos``."""

    name: str
    config_cls: type[DQNFamilyConfig]
    summary: str

    def make_config(self, **overrides: Any) -> DQNFamilyConfig:
        """The preset's config with ``overrides`` applied (validated; unknown keys raise)."""
        return self.config_cls(**overrides)


def _spec(name: str, cls: type[DQNFamilyConfig]) -> PresetSpec:
    summary = (cls.__doc__ or name).strip().splitlines()[0]
    return PresetSpec(name=name, config_cls=cls, summary=summary)


PRESETS: dict[str, PresetSpec] = {
    spec.name: spec
    for spec in (
        _spec("dqn", DQNConfig),
        _spec("ddqn", DDQNConfig),
        _spec("dueling", DuelingConfig),
        _spec("dueling-ddqn", DuelingDDQNConfig),
        _spec("per", PERConfig),
        _spec("noisy", NoisyConfig),
        _spec("categorical", CategoricalConfig),
        _spec("rainbow", RainbowConfig),
    )
}


def make_dqn_policy(config: DQNFamilyConfig, scenario: Any, seed: int = 0) -> Any:
    """The factory of every preset: a :class:`~apsim.agents.algorithm.DQNPolicy`.

    torch is imported here, on first use, so that listing algorithms or evaluating a baseline
    never pays for it.
    """
    from apsim.agents.algorithm import DQNPolicy

    return DQNPolicy(config, scenario, seed)


def register_presets(register) -> None:
    """Register the eight presets of SPEC §4 (``dqn`` … ``rainbow``)."""
    for spec in PRESETS.values():
        register(spec.name, make_dqn_policy, spec.config_cls, spec.summary, kind="learning")
