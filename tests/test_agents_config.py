"""DQNFamilyConfig validation and the eight presets of SPEC §4."""

import pytest
from pydantic import ValidationError

from apsim.agents.config import DQNFamilyConfig
from apsim.agents.presets import PRESETS, PresetSpec

SWITCHES = ("double", "dueling", "prioritized", "noisy", "distributional")

EXPECTED_SWITCHES = {
    "dqn": set(),
    "ddqn": {"double"},
    "dueling": {"dueling"},
    "dueling-ddqn": {"dueling", "double"},
    "per": {"dueling", "double", "prioritized"},
    "noisy": {"dueling", "double", "prioritized", "noisy"},
    "categorical": {"distributional", "noisy"},
    "rainbow": {"dueling", "double", "prioritized", "noisy", "distributional"},
}


def test_defaults_are_the_shared_defaults_of_spec():
    cfg = DQNFamilyConfig()
    assert not any(getattr(cfg, s) for s in SWITCHES)
    assert cfg.n_step == 1
    assert (cfg.lr, cfg.gamma, cfg.batch_size, cfg.buffer_size) == (1e-3, 0.99, 128, 100_000)
    assert (cfg.eps_start, cfg.eps_final, cfg.eps_decay) == (1.0, 0.01, 30_000)
    assert cfg.target_update_interval == 100
    assert cfg.loss == "mse"
    # C51's support is derived from the scenario's reward unless given (SPEC §4)
    assert (cfg.atoms, cfg.v_min, cfg.v_max) == (51, None, None)
    assert (cfg.per_alpha, cfg.per_beta_start, cfg.per_beta_end, cfg.per_eps) == (0.6, 0.4, 1.0, 1e-3)
    assert cfg.noisy_sigma0 == 0.5
    assert cfg.effective_learning_starts == 128
    assert DQNFamilyConfig(learning_starts=500).effective_learning_starts == 500


@pytest.mark.parametrize(
    "bad",
    [
        {"lr": 0},
        {"gamma": 0},
        {"gamma": 1.01},
        {"batch_size": 0},
        {"buffer_size": 0},
        {"n_step": 0},
        {"learning_starts": 0},
        {"target_update_interval": 0},
        {"eps_start": 1.5},
        {"eps_decay": 0},
        {"per_beta_start": -0.1},
        {"per_eps": 0},
        {"atoms": 1},
        {"grad_clip_norm": 0},
        {"loss": "l1"},
        {"v_min": 10, "v_max": 10},
        {"v_min": 20, "v_max": 10},
        {"shared_layers": 5},
        {"plain_layers": 5},
        {"no_such_field": 1},
    ],
)
def test_invalid_values_are_rejected(bad):
    with pytest.raises(ValidationError):
        DQNFamilyConfig(**bad)


def test_assignment_is_validated():
    cfg = DQNFamilyConfig()
    with pytest.raises(ValidationError):
        cfg.lr = -1.0


def test_presets_are_the_eight_algorithms_of_spec():
    assert list(PRESETS) == list(EXPECTED_SWITCHES)
    for name, spec in PRESETS.items():
        assert isinstance(spec, PresetSpec)
        assert spec.name == name
        assert spec.summary and "\n" not in spec.summary
        cfg = spec.make_config()
        assert isinstance(cfg, DQNFamilyConfig)
        assert {s for s in SWITCHES if getattr(cfg, s)} == EXPECTED_SWITCHES[name]


def test_preset_specific_defaults():
    rainbow = PRESETS["rainbow"].make_config()
    assert rainbow.n_step == 3
    assert (rainbow.hidden_layers, rainbow.shared_layers, rainbow.plain_layers) == (3, 1, 1)
    categorical = PRESETS["categorical"].make_config()
    assert categorical.atoms == 51 and categorical.plain_layers == 2 and categorical.n_step == 1
    assert PRESETS["noisy"].make_config().plain_layers == 0


def test_switches_stay_independently_overridable():
    cfg = PRESETS["rainbow"].make_config(n_step=1, dueling=False, prioritized=False)
    assert (cfg.n_step, cfg.dueling, cfg.prioritized, cfg.noisy) == (1, False, False, True)
    assert PRESETS["dqn"].make_config(double=True).double
    with pytest.raises(ValidationError):
        PRESETS["per"].make_config(per_alhpa=0.5)


def test_preset_is_frozen():
    with pytest.raises(AttributeError):
        PRESETS["dqn"].name = "x"  # type: ignore[misc]
