"""Q-network architectures of SPEC §4 and the factorised NoisyLinear (Fortunato et al. 2018)."""

import copy
import math

import numpy as np
import pytest
import torch
from torch import nn
from torch.nn import functional as F

from apsim.agents.networks import QNetwork
from apsim.agents.noisy import NoisyLinear, load_noise_state, noise_state, noisy_layers, reset_noise, scale_noise
from apsim.agents.presets import PRESETS

#: An explicit C51 support (the presets derive theirs from the scenario's reward).
SUPPORT = {"v_min": -600.0, "v_max": 100.0}


def gen(seed=0):
    return torch.Generator().manual_seed(seed)


def linear_layers(module):
    return [m for m in module.modules() if isinstance(m, (nn.Linear, NoisyLinear))]


def shape(layer):
    return (layer.in_features, layer.out_features, isinstance(layer, NoisyLinear))


# ---------------------------------------------------------------- NoisyLinear
def test_noise_function_is_signed_square_root():
    torch.testing.assert_close(scale_noise(torch.tensor([-4.0, 0.0, 9.0])), torch.tensor([-2.0, 0.0, 3.0]))


def test_noisy_linear_initialisation():
    layer = NoisyLinear(16, 8, sigma0=0.5, generator=gen())
    bound = 1 / math.sqrt(16)
    assert layer.weight_mu.abs().max() <= bound and layer.bias_mu.abs().max() <= bound
    torch.testing.assert_close(layer.weight_sigma, torch.full((8, 16), 0.5 / 4))
    torch.testing.assert_close(layer.bias_sigma, torch.full((8,), 0.5 / 4))


def test_factorised_noise_has_one_vector_per_side():
    layer = NoisyLinear(16, 8, generator=gen())
    assert layer.eps_in.shape == (16,) and layer.eps_out.shape == (8,)
    assert layer.noise_size == 24
    assert "eps_in" not in layer.state_dict()  # noise is not a weight


def test_eval_mode_is_deterministic_and_uses_mean_weights():
    layer = NoisyLinear(5, 3, generator=gen()).eval()
    x = torch.randn(4, 5, generator=gen(1))
    y = layer(x)
    reset_noise(layer, gen(2))
    torch.testing.assert_close(layer(x), y)
    torch.testing.assert_close(y, F.linear(x, layer.weight_mu, layer.bias_mu))


def test_train_mode_uses_factorised_noise_and_changes_after_reset_noise():
    layer = NoisyLinear(5, 3, generator=gen()).train()
    x = torch.randn(4, 5, generator=gen(1))
    y1 = layer(x)
    torch.testing.assert_close(layer(x), y1)  # fixed between resets
    weight = layer.weight_mu + layer.weight_sigma * torch.outer(layer.eps_out, layer.eps_in)
    torch.testing.assert_close(y1, F.linear(x, weight, layer.bias_mu + layer.bias_sigma * layer.eps_out))
    reset_noise(layer, gen(3))
    assert not torch.allclose(layer(x), y1)


def test_a_new_layer_draws_its_first_noise_after_its_weights():
    layer = NoisyLinear(5, 3, generator=gen(4))
    g = gen(4)
    torch.empty(3, 5).uniform_(generator=g)  # μ_w, then μ_b
    torch.empty(3).uniform_(generator=g)
    expected = scale_noise(torch.randn(5 + 3, generator=g))  # then p + q normals, as reset_noise
    torch.testing.assert_close(torch.cat(noise_state(layer)), expected, rtol=0, atol=0)


def test_network_noise_is_one_draw_split_in_layer_order():
    net = QNetwork(4, 2, PRESETS["noisy"].make_config(hidden_size=8, hidden_layers=2, **SUPPORT), generator=gen())
    layers = noisy_layers(net)
    net.reset_noise(gen(6))
    z = scale_noise(torch.randn(sum(layer.in_features + layer.out_features for layer in layers), generator=gen(6)))
    torch.testing.assert_close(torch.cat(noise_state(net)), z, rtol=0, atol=0)


def test_noise_state_round_trip():
    net = QNetwork(4, 2, PRESETS["noisy"].make_config(**SUPPORT), generator=gen())
    saved = noise_state(net)
    x = torch.randn(3, 4, generator=gen(1))
    y = net(x)
    net.reset_noise(gen(5))
    load_noise_state(net, saved)
    torch.testing.assert_close(net(x), y)


# ---------------------------------------------------------------- architectures
def test_dqn_is_a_plain_mlp_of_four_hidden_layers():
    net = QNetwork(34, 3, PRESETS["dqn"].make_config(**SUPPORT), generator=gen())
    assert [shape(m) for m in linear_layers(net)] == [(34, 64, False)] + [(64, 64, False)] * 3 + [(64, 3, False)]
    assert sum(isinstance(m, nn.ReLU) for m in net.modules()) == 4
    assert net(torch.zeros(7, 34)).shape == (7, 3)


@pytest.mark.parametrize("name", ["dueling", "dueling-ddqn", "per"])
def test_dueling_has_two_streams_of_four_layers(name):
    net = QNetwork(34, 3, PRESETS[name].make_config(**SUPPORT), generator=gen())
    stream = [(34, 64, False)] + [(64, 64, False)] * 3
    assert [shape(m) for m in linear_layers(net.value)] == stream + [(64, 1, False)]
    assert [shape(m) for m in linear_layers(net.advantage)] == stream + [(64, 3, False)]
    assert linear_layers(net.trunk) == []


def test_noisy_preset_has_every_linear_layer_noisy():
    net = QNetwork(34, 3, PRESETS["noisy"].make_config(**SUPPORT), generator=gen())
    layers = linear_layers(net)
    assert len(layers) == 10 and all(isinstance(m, NoisyLinear) for m in layers)


def test_categorical_has_two_plain_then_noisy_layers_and_an_atom_head():
    net = QNetwork(34, 3, PRESETS["categorical"].make_config(**SUPPORT), generator=gen())
    assert [shape(m) for m in linear_layers(net)] == [
        (34, 64, False),
        (64, 64, False),
        (64, 64, True),
        (64, 64, True),
        (64, 3 * 51, True),
    ]
    obs = torch.randn(5, 34, generator=gen(1))
    assert net(obs).shape == (5, 3, 51)
    torch.testing.assert_close(net.probs(obs).sum(-1), torch.ones(5, 3))
    torch.testing.assert_close(net.q_values(obs), (net.probs(obs) * net.support).sum(-1))


def test_rainbow_has_a_plain_shared_layer_then_three_noisy_layers_per_stream():
    net = QNetwork(34, 3, PRESETS["rainbow"].make_config(**SUPPORT), generator=gen())
    assert [shape(m) for m in linear_layers(net.trunk)] == [(34, 64, False)]
    assert [shape(m) for m in linear_layers(net.value)] == [(64, 64, True), (64, 64, True), (64, 51, True)]
    assert [shape(m) for m in linear_layers(net.advantage)] == [(64, 64, True), (64, 64, True), (64, 153, True)]


@pytest.mark.parametrize("name", ["dueling", "rainbow"])
def test_dueling_combination_subtracts_the_mean_advantage(name):
    net = QNetwork(6, 4, PRESETS[name].make_config(**SUPPORT), generator=gen()).eval()
    obs = torch.randn(5, 6, generator=gen(1))
    h = net.trunk(obs)
    value = net.value(h).view(5, 1, -1)
    advantage = net.advantage(h).view(5, 4, -1)
    out = net(obs).view(5, 4, -1)
    torch.testing.assert_close(out.mean(dim=1, keepdim=True), value)  # mean_a Q = V, per atom
    torch.testing.assert_close(out - value, advantage - advantage.mean(1, keepdim=True))


def test_input_is_normalised_inside_the_model():
    cfg = PRESETS["dqn"].make_config(**SUPPORT)
    shift, scale = np.linspace(100, 200, 34), np.full(34, 50.0)
    normalised = QNetwork(34, 3, cfg, generator=gen(), obs_shift=shift, obs_scale=scale)
    plain = QNetwork(34, 3, cfg, generator=gen())
    obs = torch.randn(4, 34, generator=gen(1)) * 50 + 150
    expected = plain((obs - torch.tensor(shift, dtype=torch.float32)) / 50.0)
    torch.testing.assert_close(normalised(obs), expected)
    assert {"obs_shift", "obs_scale"} <= set(normalised.state_dict())
    with pytest.raises(ValueError):
        QNetwork(34, 3, cfg, generator=gen(), obs_scale=0.0)


@pytest.mark.parametrize("name", list(PRESETS))
def test_construction_is_seeded_and_leaves_the_global_rng_alone(name):
    cfg = PRESETS[name].make_config(**SUPPORT)
    before = torch.random.get_rng_state()
    a, b = (QNetwork(34, 3, cfg, generator=gen(7)) for _ in range(2))
    assert torch.equal(torch.random.get_rng_state(), before)
    for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert ka == kb and torch.equal(va, vb)
    a.reset_noise(gen(1))
    assert torch.equal(torch.random.get_rng_state(), before)


def test_a_copied_network_resets_its_own_noise():
    net = QNetwork(4, 2, PRESETS["noisy"].make_config(**SUPPORT), generator=gen())
    twin = copy.deepcopy(net)
    before = noise_state(net)
    twin.reset_noise(gen(3))
    for a, b in zip(noise_state(net), before, strict=True):
        assert torch.equal(a, b)
    assert not all(torch.equal(a, b) for a, b in zip(noise_state(twin), before, strict=True))
