"""Winograd F(4, 5) convolutions (issue 11): the algorithm's matrices, equality with the direct convolution, the
module's fallbacks and cache, and planning with ``--conv winograd``."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from rediffuser.assets import shipped_checkpoint
from rediffuser.cli import main
from rediffuser.config import DiffuserConfig, DiffusionConfig, ModelConfig
from rediffuser.data.normalizers import fit_normalizer
from rediffuser.diffusion import networks
from rediffuser.diffusion.factory import build_diffusion
from rediffuser.diffusion.networks import (
    WINOGRAD_POINTS,
    TemporalConv,
    TemporalUnet,
    choose_conv_algorithm,
    resolve_conv_algorithm,
    set_conv_algorithm,
    winograd_conv1d,
    winograd_matrices,
)
from rediffuser.errors import ConfigError
from rediffuser.planning.diffuser import DiffuserPlanner
from rediffuser.planning.options import PlannerOptions


def test_the_matrices_compute_a_correlation_exactly_in_float64():
    a_t, g_matrix, b_t = winograd_matrices(4, 5, WINOGRAD_POINTS)
    assert a_t.shape == (4, 8) and g_matrix.shape == (8, 5) and b_t.shape == (8, 8)
    rng = np.random.default_rng(0)
    for _ in range(5):
        d, g = torch.from_numpy(rng.normal(size=8)), torch.from_numpy(rng.normal(size=5))
        expected = torch.stack([(d[i : i + 5] * g).sum() for i in range(4)])
        torch.testing.assert_close(a_t @ ((g_matrix @ g) * (b_t @ d)), expected, rtol=0, atol=1e-12)
    with pytest.raises(ConfigError, match="needs 7 finite points"):
        winograd_matrices(4, 5, WINOGRAD_POINTS[:-1])


@pytest.mark.parametrize("batch,channels,out_channels,length", [(1, 3, 2, 4), (2, 64, 128, 16), (3, 8, 5, 40)])
def test_winograd_equals_the_direct_convolution(batch, channels, out_channels, length):
    generator = torch.Generator().manual_seed(batch)
    x = torch.randn(batch, channels, length, generator=generator, dtype=torch.float64)
    weight = torch.randn(out_channels, channels, 5, generator=generator, dtype=torch.float64) / (5 * channels) ** 0.5
    bias = torch.randn(out_channels, generator=generator, dtype=torch.float64)
    exact = F.conv1d(x, weight, bias, padding=2)
    torch.testing.assert_close(winograd_conv1d(x, weight, bias), exact, rtol=0, atol=1e-12)
    torch.testing.assert_close(winograd_conv1d(x, weight, None), exact - bias[:, None], rtol=0, atol=1e-12)
    # in float32 its rounding error stays within a small multiple of the dot products' error bound,
    # eps * sum |x| |w| (the direct kernel's own error depends on the CPU's summation order: AVX2 vs AVX-512)
    winograd = winograd_conv1d(x.float(), weight.float(), bias.float()).double()
    direct = F.conv1d(x.float(), weight.float(), bias.float(), padding=2).double()
    bound = torch.finfo(torch.float32).eps * (F.conv1d(x.abs(), weight.abs(), bias.abs(), padding=2).max())
    assert (direct - exact).abs().max() <= 4 * bound
    assert (winograd - exact).abs().max() <= 16 * bound


def test_the_module_keeps_the_conv1d_state_dict_and_falls_back_where_winograd_does_not_apply():
    conv = TemporalConv(64, 64, 5)
    reference = torch.nn.Conv1d(64, 64, 5, padding=2)
    assert conv.state_dict().keys() == reference.state_dict().keys()
    conv.load_state_dict(reference.state_dict())
    set_conv_algorithm(conv, "winograd")
    x = torch.randn(2, 64, 12, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        fast, direct = conv(x), reference(x)
        assert not torch.equal(fast, direct)  # the Winograd path ran
        torch.testing.assert_close(fast, direct, rtol=1e-4, atol=1e-5)
        assert torch.equal(conv(x[..., :10]), reference(x[..., :10]))  # a length that is not a multiple of 4
        with torch.autocast("cpu", dtype=torch.bfloat16):
            assert torch.equal(conv(x), reference(x))  # autocast: the direct bf16 kernel
    assert torch.equal(conv(x), reference(x))  # gradients recorded (training, value guidance): direct
    narrow = set_conv_algorithm(TemporalConv(32, 64, 5), "winograd")
    with torch.no_grad():
        assert torch.equal(narrow(x[:, :32]), F.conv1d(x[:, :32], narrow.weight, narrow.bias, padding=2))


def test_the_cached_transformed_kernels_follow_new_weights():
    conv = set_conv_algorithm(TemporalConv(64, 64, 5), "winograd")
    x = torch.randn(1, 64, 8, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        before = conv(x)
        conv.weight.mul_(2.0)  # an in-place update, as the EMA and load_state_dict do
        conv.bias.zero_()
        torch.testing.assert_close(conv(x), F.conv1d(x, conv.weight, None, padding=2), rtol=1e-4, atol=1e-5)
    assert not torch.allclose(before, conv(x))


def test_unet_outputs_agree_and_unknown_algorithms_are_refused():
    torch.manual_seed(0)
    net = TemporalUnet(6, dim=32, dim_mults=(1, 4)).eval()
    x, t = torch.randn(3, 16, 6), torch.tensor([0, 5, 9])
    with torch.no_grad():
        direct = set_conv_algorithm(net, "direct")(x, t)
        winograd = set_conv_algorithm(net, "winograd")(x, t)
    assert not torch.equal(direct, winograd)
    torch.testing.assert_close(winograd, direct, rtol=1e-4, atol=1e-5)
    with pytest.raises(ConfigError, match="unknown convolution algorithm 'fft'"):
        set_conv_algorithm(net, "fft")
    with pytest.raises(ConfigError, match="unknown --conv 'fft'"):
        PlannerOptions(conv="fft")
    assert resolve_conv_algorithm("auto", torch.device("cpu")) == "auto"  # decided by a measurement there
    assert resolve_conv_algorithm("auto", torch.device("cuda")) == "direct"
    assert resolve_conv_algorithm("direct", torch.device("cpu")) == "direct"
    with pytest.raises(ConfigError, match="decided by measuring a call"):
        set_conv_algorithm(net, "auto")


@pytest.mark.parametrize(
    ("winograd_seconds", "expected"), [(1 / 1.2, "winograd"), (1 / 1.05, "direct"), (1.5, "direct")]
)
def test_auto_takes_winograd_only_when_a_measured_call_is_clearly_faster(monkeypatch, winograd_seconds, expected):
    net = TemporalUnet(6, dim=32, dim_mults=(1, 4)).eval()
    layer = next(m for m in net.modules() if isinstance(m, TemporalConv))
    clock = [0.0]
    monkeypatch.setattr(networks.time, "perf_counter", lambda: clock[0])

    def call() -> None:  # a fake clock: each call costs what its algorithm is given to cost
        clock[0] += winograd_seconds if layer.algorithm == "winograd" else 1.0

    chosen, milliseconds = choose_conv_algorithm(net, call, repeats=2)
    assert chosen == expected
    assert milliseconds == pytest.approx({"direct": 1000.0, "winograd": 1000 * winograd_seconds})
    assert {m.algorithm for m in net.modules() if isinstance(m, TemporalConv)} == {expected}  # left on the choice


def test_a_compiled_winograd_unet_is_one_graph_that_follows_weight_updates():
    """Under torch.compile each Winograd convolution is one opaque operator (a module's cache would break the graph
    at every layer and recompile for each); eager and compiled calls share one kernel cache, one entry per layer
    across calls, rebuilt after an in-place weight update."""
    torch.manual_seed(0)
    net = set_conv_algorithm(TemporalUnet(6, dim=32, dim_mults=(1, 4)).eval(), "winograd")
    winograd_layers = [
        m for m in net.modules() if isinstance(m, TemporalConv) and min(m.in_channels, m.out_channels) >= 64
    ]
    x, t = torch.randn(3, 16, 6), torch.tensor([0, 5, 9])
    compiled = torch.compile(net.forward, fullgraph=True, backend="aot_eager")  # a graph break raises here
    networks._winograd_cache.clear()
    with torch.no_grad():
        eager = net(x, t)
        for _ in range(2):
            torch.testing.assert_close(compiled(x, t), eager, rtol=1e-5, atol=1e-6)
        assert len(networks._winograd_cache) == len(winograd_layers) > 0  # the eager call's entries, reused
        for parameter in net.parameters():
            parameter.mul_(1.1)
        updated = net(x, t)
        assert not torch.allclose(updated, eager)
        torch.testing.assert_close(compiled(x, t), updated, rtol=1e-5, atol=1e-6)
        assert len(networks._winograd_cache) == len(winograd_layers)  # rebuilt in place, not added


def test_a_compiled_winograd_unet_takes_a_symbolic_batch_and_matches_eager():
    """Planning compiles with ``dynamic=None``: the first batch statically, then one graph with a symbolic batch
    through the Winograd operator (its fake implementation), which every later batch size reuses."""
    from rediffuser.hardware import compile_module

    graphs = []

    def counting_backend(graph, example_inputs):
        graphs.append(graph)
        return graph.forward

    torch.manual_seed(0)
    net = set_conv_algorithm(TemporalUnet(6, dim=32, dim_mults=(1, 4)).eval(), "winograd")
    inputs = {batch: (torch.randn(batch, 16, 6), torch.arange(batch) % 10) for batch in (5, 4, 3, 2)}
    counts = []
    with torch.no_grad():
        eager = {batch: net(x, t) for batch, (x, t) in inputs.items()}
        torch._dynamo.reset()
        compile_module(net, backend=counting_backend, dynamic=None)
        try:
            for batch, (x, t) in inputs.items():
                torch.testing.assert_close(net(x, t), eager[batch], rtol=1e-5, atol=1e-6)
                counts.append(len(graphs))
        finally:
            torch._dynamo.reset()
    assert counts[0] >= 1 and counts[1:] == [2 * counts[0]] * 3  # compiled at 5 and at 4, never again


def test_the_winograd_operator_passes_pytorchs_operator_checks():
    torch.manual_seed(0)
    x, weight, bias = torch.randn(2, 64, 12), torch.randn(64, 64, 5), torch.randn(64)
    one_tile = torch.randn(3, 64, 4)  # a single tile: the products' layout is not the fake's without a copy
    torch.library.opcheck(torch.ops.rediffuser.winograd_conv1d, (one_tile, weight, bias), test_utils="test_faketensor")
    torch.library.opcheck(
        torch.ops.rediffuser.winograd_conv1d, (x, weight, bias), test_utils=("test_schema", "test_faketensor")
    )
    torch.testing.assert_close(
        torch.ops.rediffuser.winograd_conv1d(x, weight, None),
        F.conv1d(x, weight, padding=2),
        rtol=1e-4,
        atol=1e-4,
    )


def _planner_model() -> torch.nn.Module:
    torch.manual_seed(0)
    config = DiffuserConfig(
        model=ModelConfig(dim=32, dim_mults=(1, 4)),
        diffusion=DiffusionConfig(horizon=16, n_diffusion_steps=10, clip_denoised=True),
    )
    return build_diffusion(config, observation_dim=4, action_dim=2).eval()


def test_winograd_planning_keeps_conditions_exact_is_deterministic_and_close_to_direct():
    diffusion = _planner_model()
    normalizer = fit_normalizer("limits", np.random.default_rng(0).uniform(-1, 1, (100, 6)))
    starts, goals = np.random.default_rng(1).uniform(-0.5, 0.5, (2, 3, 4))
    plans = {}
    for conv in ("winograd", "direct"):  # both planners share one model: each sets its algorithm when it samples
        planner = DiffuserPlanner(diffusion, normalizer, sampler="ddim", steps=4, conv=conv)
        plans[planner.describe()["conv"]] = planner
    assert set(plans) == {"winograd", "direct"}
    results = {conv: planner.sample(starts, goals, torch.Generator().manual_seed(0)) for conv, planner in plans.items()}
    again = plans["winograd"].sample(starts, goals, torch.Generator().manual_seed(0))
    assert torch.equal(again.trajectories, results["winograd"].trajectories)
    conditions = plans["winograd"].conditions(starts, goals, 16)
    for result in results.values():
        assert torch.equal(result.trajectories[:, 0, 2:], conditions[0])
        assert torch.equal(result.trajectories[:, 15, 2:], conditions[15])
    assert not torch.equal(results["winograd"].trajectories, results["direct"].trajectories)
    torch.testing.assert_close(results["winograd"].trajectories, results["direct"].trajectories, rtol=1e-3, atol=1e-4)
    with pytest.raises(ConfigError, match="unknown convolution algorithm"):
        DiffuserPlanner(diffusion, normalizer, conv="fft")


def test_rediffuser_samples_with_the_diffusers_convolution_algorithm():
    from rediffuser.confidence.identity import diffuser_identity
    from rediffuser.confidence.rnd import ConfidenceModel
    from rediffuser.planning.rediffuser import ReDiffuserPlanner

    diffusion = _planner_model()
    normalizer = fit_normalizer("limits", np.random.default_rng(0).uniform(-1, 1, (100, 6)))
    diffuser = DiffuserPlanner(diffusion, normalizer, sampler="ddim", steps=2, conv="winograd")
    confidence = ConfidenceModel("maze2d-umaze", 4, 16, 32, source=diffuser_identity(diffusion))
    planner = ReDiffuserPlanner(diffuser, confidence, PlannerOptions(horizon_gap=8, samples_per_horizon=2))
    assert planner._sampler.conv == "winograd" and planner.describe()["diffuser"]["conv"] == "winograd"


def test_the_operator_cache_keeps_the_newest_kernels_and_rebuilds_after_updates(monkeypatch):
    monkeypatch.setattr(networks, "WINOGRAD_CACHE_SIZE", 3)
    networks._winograd_cache.clear()
    weights = [torch.randn(8, 8, 5) for _ in range(4)]
    first = networks.cached_winograd_weights(weights[0])
    for weight in weights[1:3]:
        networks.cached_winograd_weights(weight)
    assert networks.cached_winograd_weights(weights[0]) is first  # a hit, and now the most recently used
    networks.cached_winograd_weights(weights[3])  # evicts the least recently used: weights[1]
    cached_pointers = {key[0] for key in networks._winograd_cache}
    assert cached_pointers == {weights[i].data_ptr() for i in (0, 2, 3)}
    weights[3].mul_(2.0)  # an in-place update bumps the version: rebuilt, not the stale transform
    torch.testing.assert_close(networks.cached_winograd_weights(weights[3]), networks.winograd_weights(weights[3]))
    assert len(networks._winograd_cache) == 3  # in its entry's place
    assert networks.cached_winograd_weights(weights[0]) is first


def test_a_cache_entry_keeps_its_storage_when_the_parameter_data_is_swapped():
    # Module.to / .double() give a parameter new data; the entry must keep the old storage alive, or a later
    # tensor allocated at that address (same layout and version) would get another weight's kernels back.
    networks._winograd_cache.clear()
    conv = torch.nn.Conv1d(8, 8, 5)
    networks.cached_winograd_weights(conv.weight)
    conv.double().float()
    for key, (held, _, _) in networks._winograd_cache.items():
        assert held.data_ptr() == key[0]


def test_auto_planners_record_the_measured_choice_once_per_shape_and_skip_it_under_bf16():
    diffusion = _planner_model()
    normalizer = fit_normalizer("limits", np.random.default_rng(0).uniform(-1, 1, (100, 6)))
    first = DiffuserPlanner(diffusion, normalizer, n_candidates=3, sampler="ddim", steps=4, conv="auto")
    assert first.describe()["conv"] in ("direct", "winograd")  # resolved, never "auto"
    assert set(first.conv_measured_ms) == {"direct", "winograd"}
    again = DiffuserPlanner(diffusion, normalizer, n_candidates=3, sampler="ddim", steps=4, conv="auto")
    assert (again.conv, again.conv_measured_ms) == (first.conv, first.conv_measured_ms)  # one measurement
    options = {"sampler": "ddim", "steps": 4, "conv": "auto", "precision": "bf16"}
    bf16 = DiffuserPlanner(diffusion, normalizer, n_candidates=5, **options)
    assert (bf16.conv, bf16.conv_measured_ms) == ("direct", None)  # Winograd never runs under autocast


def test_eval_with_auto_records_the_resolved_algorithm_and_what_it_measured(tmp_path):
    out = tmp_path / "auto.json"
    checkpoint = str(shipped_checkpoint("maze2d-umaze-quick-diffuser"))
    options = ["--episodes", "1", "--seeds", "0", "--sampler", "dpm++2m", "--sampling-steps", "2", "--conv", "auto"]
    options += ["--precision", "fp32", "--no-progress", "--no-plot", "--out", str(out)]
    main(["eval", "--checkpoint", checkpoint, "--env", "maze2d-umaze-v1", *options])
    result = json.loads(out.read_text())
    assert result["planner"]["conv"] in ("direct", "winograd")
    assert set(result["timing"]["conv_measured_ms"]) == {"direct", "winograd"}
