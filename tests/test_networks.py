"""Shapes, parameter counts and horizon checks of the denoiser and value networks, for every preset."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from rediffuser.diffusion import networks
from rediffuser.diffusion.factory import build_diffusion, build_value
from rediffuser.diffusion.networks import (
    LinearAttention,
    Mish,
    ShortSequenceConv1d,
    ShortSequenceConvTranspose1d,
    TemporalUnet,
    ValueNetwork,
    check_horizon,
    parameter_count,
    set_short_sequence_lengths,
    use_reference_kernels,
)
from rediffuser.errors import ConfigError
from rediffuser.presets import PRESETS, TASKS, diffuser_preset, task_dims, value_preset


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("task", TASKS)
def test_every_preset_builds_and_keeps_shapes(task, preset):
    obs_dim, act_dim = task_dims(task)
    config = diffuser_preset(task, preset)
    diffusion = build_diffusion(config, obs_dim, act_dim)
    x = torch.randn(2, config.diffusion.horizon, obs_dim + act_dim)
    t = torch.tensor([0, config.diffusion.n_diffusion_steps - 1])
    with torch.no_grad():
        assert diffusion.network(x, t, {0: x[:, 0, act_dim:]}).shape == x.shape
        value = build_value(value_preset(task, preset), obs_dim, act_dim)
        assert value(x, t).shape == (2, 1)


def test_parameter_counts_match_the_published_models():
    hopper = TemporalUnet(14, 32, (1, 2, 4, 8))
    maze = TemporalUnet(6, 32, (1, 4, 8))
    assert parameter_count(hopper) == 3_956_302  # published: about 3.96M
    assert parameter_count(maze) == 3_682_118  # published: about 3.68M


@pytest.mark.parametrize("horizon", [32, 64, 128, 384])
def test_value_network_takes_long_horizons(horizon):
    value = ValueNetwork(14, horizon, 8, (1, 2, 4, 8))
    assert value(torch.randn(3, horizon, 14), torch.zeros(3, dtype=torch.long)).shape == (3, 1)


def test_impossible_horizon_is_a_clear_error():
    with pytest.raises(ConfigError, match="not divisible by 8"):
        check_horizon(100, (1, 2, 4, 8))
    unet = TemporalUnet(6, 8, (1, 2, 4))
    with pytest.raises(ConfigError, match="horizon 18 is not divisible by 4"):
        unet(torch.randn(1, 18, 6), torch.zeros(1, dtype=torch.long))


def test_unet_output_depends_on_the_step():
    unet = TemporalUnet(6, 8, (1, 2))
    x = torch.randn(2, 8, 6)
    with torch.no_grad():
        a = unet(x, torch.tensor([0, 0]))
        b = unet(x, torch.tensor([5, 5]))
    assert not torch.allclose(a, b)


def test_attention_variant_runs_and_its_attention_contributes():
    from rediffuser.diffusion.networks import LinearAttention

    torch.manual_seed(0)
    unet = TemporalUnet(23, 32, (1, 4, 8), attention=True)
    x, t = torch.randn(2, 4, 23), torch.tensor([1, 2])
    with torch.no_grad():
        out = unet(x, t)
        assert out.shape == (2, 4, 23)
        attention = [m for m in unet.modules() if isinstance(m, LinearAttention)]
        assert attention and len(attention) >= len((1, 4, 8))
        plain = TemporalUnet(23, 32, (1, 4, 8), attention=False)
        assert sum(p.numel() for p in unet.parameters()) > sum(p.numel() for p in plain.parameters())
        for module in attention:  # silence every attention layer: the output changes
            for parameter in module.parameters():
                parameter.zero_()
        assert not torch.allclose(unet(x, t), out)


def test_fast_mish_matches_aten_mish_and_its_gradient():
    x = torch.cat([torch.linspace(-60.0, 60.0, 4001), torch.tensor([0.0, 19.999, 20.0, 20.001, 1e4, -1e4])])
    fast = Mish()
    assert torch.allclose(fast(x.clone()), torch.nn.functional.mish(x), atol=2e-6, rtol=1e-6)
    inplace_input = x.clone()
    assert torch.allclose(Mish(inplace=True)(inplace_input), torch.nn.functional.mish(x), atol=2e-6, rtol=1e-6)
    assert torch.equal(Mish()(x), Mish()(x)) and torch.isnan(fast(torch.tensor([float("nan")]))).all()
    leaf = x.clone().requires_grad_(True)
    (fast_grad,) = torch.autograd.grad(fast(leaf).sum(), leaf)
    (aten_grad,) = torch.autograd.grad(torch.nn.functional.mish(leaf).sum(), leaf)
    assert torch.allclose(fast_grad, aten_grad, atol=3e-6)
    half = leaf.detach().bfloat16().requires_grad_(True)
    (fast_half,) = torch.autograd.grad(fast(half).sum(), half)
    (aten_half,) = torch.autograd.grad(torch.nn.functional.mish(half).sum(), half)
    assert fast_half.dtype == torch.bfloat16 and torch.allclose(fast_half.float(), aten_half.float(), atol=1e-2)
    double = torch.linspace(-8.0, 8.0, 97, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(fast, (double,))


def test_in_place_mish_leaves_inputs_that_others_read_untouched():
    x = torch.randn(3, 4)
    before = x.clone()
    Mish()(x)
    assert torch.equal(x, before)  # only Mish(inplace=True), after GroupNorm, overwrites
    model = TemporalUnet(transition_dim=6, dim=8, dim_mults=(1, 2))
    trajectories, steps = torch.randn(2, 16, 6), torch.tensor([1, 3])
    copy = trajectories.clone()
    with torch.inference_mode():
        model(trajectories, steps)
    assert torch.equal(trajectories, copy)


@pytest.mark.parametrize("attention", [False, True])
def test_fast_kernels_equal_the_reference_numerics(attention):
    torch.manual_seed(0)
    model = TemporalUnet(transition_dim=6, dim=8, dim_mults=(1, 2, 4), attention=attention)
    value = ValueNetwork(transition_dim=6, horizon=16, dim=8, dim_mults=(1, 2))
    x, t = torch.randn(4, 16, 6), torch.tensor([0, 5, 9, 19])
    for network in (model, value):
        with torch.inference_mode():
            fast = network(x, t)
            reference = use_reference_kernels(network)(x, t)
        assert torch.allclose(fast, reference, atol=1e-5, rtol=1e-5)
        use_reference_kernels(network, False)
        leaf = x.clone().requires_grad_(True)
        (fast_grad,) = torch.autograd.grad(network(leaf, t).square().sum(), leaf)
        use_reference_kernels(network)
        (reference_grad,) = torch.autograd.grad(network(leaf, t).square().sum(), leaf)
        assert torch.allclose(fast_grad, reference_grad, atol=1e-4, rtol=1e-4)
        use_reference_kernels(network, False)
    assert all(not m.reference for m in model.modules() if isinstance(m, Mish))


@pytest.mark.parametrize("length", [1, 2, 3, 6])
@pytest.mark.parametrize(("kernel", "stride", "padding"), [(1, 1, 0), (3, 1, 1), (3, 2, 1), (5, 1, 2)])
def test_short_sequence_conv_is_the_convolution_with_its_gradients(length, kernel, stride, padding, monkeypatch):
    torch.manual_seed(length * 10 + kernel)
    conv = ShortSequenceConv1d(5, 7, kernel, stride=stride, padding=padding).double()
    conv.short_max_length = 8
    x = torch.randn(3, 5, length, dtype=torch.float64, requires_grad=True)
    calls = _count_short_calls(monkeypatch)
    short = conv(x)
    assert calls == [(3, 5, length)]  # the short path ran
    direct = nn.functional.conv1d(x, conv.weight, conv.bias, stride, padding)
    assert short.shape == direct.shape
    torch.testing.assert_close(short, direct, atol=1e-12, rtol=0)
    cotangent = torch.randn_like(direct)
    grads_short = torch.autograd.grad(short, (x, conv.weight, conv.bias), cotangent)
    grads_direct = torch.autograd.grad(direct, (x, conv.weight, conv.bias), cotangent)
    for a, b in zip(grads_short, grads_direct, strict=True):
        torch.testing.assert_close(a, b, atol=1e-12, rtol=0)


@pytest.mark.parametrize("length", [1, 2, 3])
@pytest.mark.parametrize(("kernel", "stride", "padding", "output_padding"), [(4, 2, 1, 0), (3, 3, 1, 2), (5, 1, 2, 0)])
def test_short_sequence_transposed_conv_is_the_transposed_convolution(
    length, kernel, stride, padding, output_padding, monkeypatch
):
    torch.manual_seed(length)
    conv = ShortSequenceConvTranspose1d(6, 4, kernel, stride, padding, output_padding).double()
    conv.short_max_length = 4
    x = torch.randn(2, 6, length, dtype=torch.float64, requires_grad=True)
    calls = _count_short_calls(monkeypatch)
    short = conv(x)
    assert calls == [(2, 6, length)]
    direct = nn.functional.conv_transpose1d(x, conv.weight, conv.bias, stride, padding, output_padding)
    assert short.shape == direct.shape
    torch.testing.assert_close(short, direct, atol=1e-12, rtol=0)
    cotangent = torch.randn_like(direct)
    for a, b in zip(
        torch.autograd.grad(short, (x, conv.weight, conv.bias), cotangent),
        torch.autograd.grad(direct, (x, conv.weight, conv.bias), cotangent),
        strict=True,
    ):
        torch.testing.assert_close(a, b, atol=1e-12, rtol=0)


@pytest.mark.parametrize(
    ("conv", "length"),
    [
        (lambda: ShortSequenceConv1d(4, 4, 5), 2),
        (lambda: ShortSequenceConv1d(4, 4, 3, padding=1), 0),
        (lambda: ShortSequenceConv1d(4, 4, 3, padding=2), 0),
        (lambda: ShortSequenceConvTranspose1d(4, 4, 1, padding=1), 1),
    ],
    ids=["kernel-longer-than-input", "empty-sequence", "empty-sequence-padded", "transposed-empty-output"],
)
def test_impossible_short_convolutions_behave_as_pytorch_does(conv, length, monkeypatch):
    """Shapes outside the short path's reach (an empty sequence, a kernel longer than the padded input, an empty
    output) take PyTorch's own path: its error, word for word under the same threads, or its result."""
    layer = conv()
    layer.short_max_length = 4
    x = torch.randn(2, 4, length)
    pytorch_forward = type(layer).__mro__[1].forward  # nn.Conv1d's or nn.ConvTranspose1d's
    try:
        expected, error = pytorch_forward(layer, x), None
    except RuntimeError as raised:
        expected, error = None, str(raised)
    calls = _count_short_calls(monkeypatch)
    if error is None:
        torch.testing.assert_close(layer(x), expected, atol=0, rtol=0)
    else:
        with pytest.raises(RuntimeError) as ours:
            layer(x)
        assert str(ours.value) == error
    assert calls == []


def _count_short_attention_calls(monkeypatch) -> list[int]:
    """Record the sequence length of every short-form attention from now on."""
    calls, original = [], networks._short_linear_attention

    def counted(q, k, v):
        calls.append(q.shape[-1])
        return original(q, k, v)

    monkeypatch.setattr(networks, "_short_linear_attention", counted)
    return calls


def _count_short_calls(monkeypatch) -> list[tuple[int, ...]]:
    """Record the input shape of every :func:`short_sequence_conv1d` call from now on."""
    calls, original = [], networks.short_sequence_conv1d

    def counted(x, *args, **kwargs):
        calls.append(tuple(x.shape))
        return original(x, *args, **kwargs)

    monkeypatch.setattr(networks, "short_sequence_conv1d", counted)
    return calls


def test_short_sequence_conv_takes_the_direct_path_beyond_its_length(monkeypatch):
    conv = ShortSequenceConv1d(4, 4, 3, padding=1)
    conv.short_max_length = 2
    calls = _count_short_calls(monkeypatch)
    for length in (1, 2, 3, 8):
        conv(torch.randn(1, 4, length))
    conv.reference = True
    conv(torch.randn(1, 4, 1))
    assert [shape[-1] for shape in calls] == [1, 2]


@pytest.mark.parametrize("length", [1, 2, 3, 4])
def test_short_linear_attention_equals_the_reference_order(length, monkeypatch):
    torch.manual_seed(length)
    attention = LinearAttention(8).double()
    attention.short_max_length = 4
    x = torch.randn(3, 8, length, dtype=torch.float64, requires_grad=True)
    calls = _count_short_attention_calls(monkeypatch)
    short = attention(x)
    assert calls == [length]
    attention.reference = True
    reference = attention(x)
    torch.testing.assert_close(short, reference, atol=1e-12, rtol=0)
    attention.reference = False
    cotangent = torch.randn_like(reference)
    (grad_short,) = torch.autograd.grad(attention(x), x, cotangent)
    attention.reference = True
    (grad_reference,) = torch.autograd.grad(attention(x), x, cotangent)
    torch.testing.assert_close(grad_short, grad_reference, atol=1e-12, rtol=0)


def test_halfcheetah_value_network_with_short_kernels_is_the_reference_function(monkeypatch):
    torch.manual_seed(0)
    network = ValueNetwork(23, horizon=4, dim=16, dim_mults=(1, 4, 8)).double()
    x, t = torch.randn(5, 4, 23, dtype=torch.float64, requires_grad=True), torch.tensor([0, 3, 5, 9, 19])
    calls = _count_short_calls(monkeypatch)
    fast = network(x, t)
    assert len(calls) > 5
    (fast_grad,) = torch.autograd.grad(fast.sum(), x)
    reference = use_reference_kernels(network)(x, t)
    (reference_grad,) = torch.autograd.grad(reference.sum(), x)
    torch.testing.assert_close(fast, reference, atol=1e-10, rtol=0)
    torch.testing.assert_close(fast_grad, reference_grad, atol=1e-10, rtol=0)


def test_halfcheetah_unet_with_short_kernels_is_the_reference_function(monkeypatch):
    torch.manual_seed(0)
    network = TemporalUnet(23, dim=16, dim_mults=(1, 4, 8), attention=True).double()
    x, t = torch.randn(5, 4, 23, dtype=torch.float64, requires_grad=True), torch.tensor([0, 3, 5, 9, 19])
    calls = _count_short_calls(monkeypatch)
    fast = network(x, t)
    assert len(calls) > 10  # the inner levels (1 and 2 steps) and the attention projections took the short form
    (fast_grad,) = torch.autograd.grad(fast.square().sum(), x)
    use_reference_kernels(network)
    reference = network(x, t)
    (reference_grad,) = torch.autograd.grad(reference.square().sum(), x)
    torch.testing.assert_close(fast, reference, atol=1e-10, rtol=0)
    torch.testing.assert_close(fast_grad, reference_grad, atol=1e-9, rtol=0)


def _assert_same_unless_short(output: torch.Tensor, without: torch.Tensor, horizon: int) -> None:
    """Bit for bit where the short kernels do not apply (horizon >= 32), float32 rounding apart where they do."""
    if horizon >= 32:
        assert torch.equal(output, without)
    else:
        torch.testing.assert_close(output, without, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("task", TASKS)
def test_only_short_horizon_denoisers_take_the_short_kernels(task, monkeypatch):
    """Maze2D, hopper, walker2d and KUKA models (horizon >= 32, no attention) and their value networks run exactly as
    before the short kernels existed, so committed results of those tasks are unchanged bit for bit."""
    import copy

    dims = task_dims(task)
    calls = _count_short_calls(monkeypatch)
    attention_calls = _count_short_attention_calls(monkeypatch)
    for preset in ("quick", "paper"):
        config = diffuser_preset(task, preset)
        horizon = config.diffusion.horizon
        x, t = torch.randn(1, horizon, sum(dims)), torch.zeros(1, dtype=torch.long)
        with torch.inference_mode():
            value = build_value(value_preset(task, preset), *dims).model
            value_output = value(x, t)
            assert bool(calls) == (horizon < 32), f"{task} {preset}: the value network (horizon {horizon})"
            _assert_same_unless_short(value_output, set_short_sequence_lengths(value, 0, 0)(x, t), horizon)
            calls.clear()
            diffusion = build_diffusion(config, *dims)
            conditions = {0: x[:, 0, dims[1] :]}  # the conditions go in as features where a model embeds them
            output = diffusion.network(x, t, conditions)
            reference = copy.deepcopy(diffusion)
            set_short_sequence_lengths(reference.model, 0, 0)
            without = reference.network(x, t, conditions)
        assert bool(calls) == (horizon < 32), f"{task} {preset} (horizon {horizon})"
        assert bool(attention_calls) == (horizon < 32 and config.model.attention)
        _assert_same_unless_short(output, without, horizon)
        calls.clear()
        attention_calls.clear()


def test_a_unet_says_whether_it_takes_the_short_kernels():
    cheetah = TemporalUnet(23, dim=16, dim_mults=(1, 4, 8), attention=True)
    hopper = TemporalUnet(14, dim=16, dim_mults=(1, 2, 4, 8))
    assert cheetah.takes_short_kernels(4) and cheetah.takes_short_kernels(16)  # its attention, on 4 steps
    assert not cheetah.takes_short_kernels(32)
    assert not hopper.takes_short_kernels(32) and hopper.takes_short_kernels(16)
    assert not use_reference_kernels(cheetah).takes_short_kernels(4)
