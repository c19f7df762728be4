"""Gaussian diffusion: schedule, exact conditioning, samplers, determinism, guidance, and learning."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rediffuser.config import DiffuserConfig, DiffusionConfig, ModelConfig
from rediffuser.data.windows import WindowDataset
from rediffuser.diffusion.factory import build_diffusion
from rediffuser.diffusion.gaussian import (
    GaussianDiffusion,
    Guide,
    ValueDiffusion,
    condition_features,
    cosine_beta_schedule,
    loss_weights,
    noisy_training_input,
)
from rediffuser.errors import ConfigError

from synthetic import straight_paths


def _tiny(horizon=16, steps=10, clip=True, dim=8, condition_embedding=False, velocity=False) -> torch.nn.Module:
    torch.manual_seed(0)
    config = DiffuserConfig(
        model=ModelConfig(dim=dim, dim_mults=(1, 2), condition_embedding=condition_embedding),
        diffusion=DiffusionConfig(
            horizon=horizon, n_diffusion_steps=steps, clip_denoised=clip, action_weight=1.0, predict_velocity=velocity
        ),
    )
    return build_diffusion(config, observation_dim=4, action_dim=2).eval()


def test_cosine_schedule():
    betas = cosine_beta_schedule(64)
    assert betas.shape == (64,)
    assert (betas > 0).all() and (betas <= 0.999).all()
    assert (betas[1:] >= betas[:-1]).all()  # noise grows with t
    alphas_cumprod = torch.cumprod(1 - betas.double(), 0)
    assert alphas_cumprod[-1] < 1e-3


def test_loss_weights():
    weights = loss_weights(4, 5, 2, action_weight=10.0, discount=0.5)
    discounts = torch.tensor([1, 0.5, 0.25, 0.125])
    discounts = discounts / discounts.mean()
    assert weights[0, :2].tolist() == [10.0, 10.0]
    torch.testing.assert_close(weights[1:, 0], discounts[1:])
    torch.testing.assert_close(weights[:, 3], discounts)


class _ZeroDenoiser(torch.nn.Module):
    def forward(self, x, t):
        return torch.zeros_like(x)


def test_observation_weight_scales_the_loss_of_the_chosen_columns_only():
    plain = loss_weights(4, 5, 2, action_weight=10.0, discount=1.0)
    weighted = loss_weights(4, 5, 2, 10.0, 1.0, observation_weight=5.0, observation_weight_from=1)
    assert torch.equal(weighted[:, :3], plain[:, :3])  # actions and observation column 0 untouched
    assert torch.equal(weighted[:, 3:], 5.0 * plain[:, 3:])
    diffusion = GaussianDiffusion(
        _ZeroDenoiser(), horizon=16, observation_dim=4, action_dim=2, n_diffusion_steps=20, loss="l1",
        observation_weight=3.0, observation_weight_from=2,
    )  # fmt: skip
    x0 = torch.zeros(2, 16, 6)
    x0[..., 4:] = 1.0  # the error of a denoiser that outputs zeros lies in the weighted columns only
    conditions = {0: x0[:, 0, 2:]}
    loss = diffusion.loss(x0, conditions, torch.Generator().manual_seed(0))
    diffusion.observation_weights = (1.0, 2)
    diffusion.weights = loss_weights(16, 6, 2, 1.0, 1.0)
    torch.testing.assert_close(loss, 3.0 * diffusion.loss(x0, conditions, torch.Generator().manual_seed(0)))
    with pytest.raises(ConfigError, match="observation_weight_from"):
        GaussianDiffusion(_ShrinkDenoiser(), horizon=16, observation_dim=4, action_dim=2, observation_weight_from=4)


def test_top_step_fraction_draws_that_share_of_training_steps_from_the_top_tenth():
    def steps(fraction):
        diffusion = GaussianDiffusion(
            _ZeroDenoiser(), horizon=16, observation_dim=4, action_dim=2, n_diffusion_steps=100,
            top_step_fraction=fraction,
        )  # fmt: skip
        x0 = torch.zeros(4000, 16, 6)
        return noisy_training_input(diffusion, x0, {}, torch.Generator().manual_seed(0))[1]

    uniform, half = steps(0.0), steps(0.5)
    assert 0.08 < float((uniform >= 90).float().mean()) < 0.12  # the top tenth of a uniform draw
    assert 0.50 < float((half >= 90).float().mean()) < 0.60  # half from the top, plus the uniform draws' tenth
    assert int(half.min()) == 0 and int(half.max()) == 99
    with pytest.raises(ConfigError, match="top_step_fraction"):
        GaussianDiffusion(_ZeroDenoiser(), horizon=16, observation_dim=4, action_dim=2, top_step_fraction=1.0)


def test_clean_step_fraction_draws_that_share_of_value_training_steps_at_step_zero():
    network = torch.nn.Identity()

    def steps(fraction):
        value = ValueDiffusion(network, observation_dim=4, action_dim=2, n_diffusion_steps=100,
                               clean_step_fraction=fraction)  # fmt: skip
        return noisy_training_input(value, torch.zeros(4000, 16, 6), {}, torch.Generator().manual_seed(0))[1]

    uniform, most = steps(0.0), steps(0.75)
    assert 0.0 < float((uniform == 0).float().mean()) < 0.03  # one step in a hundred
    assert 0.74 < float((most == 0).float().mean()) < 0.79  # three quarters at step 0, plus the uniform hundredth
    assert int(most.max()) == 99
    # the uniform draws come first in the stream: the steps that are not moved to 0 are the uniform draw's
    kept = most != 0
    assert torch.equal(most[kept], uniform[kept])
    with pytest.raises(ConfigError, match="clean_step_fraction"):
        ValueDiffusion(network, 4, 2, 100, clean_step_fraction=1.0)
    with pytest.raises(ConfigError, match="below 1"):
        GaussianDiffusion(_ZeroDenoiser(), horizon=16, observation_dim=4, action_dim=2, top_step_fraction=0.5,
                          clean_step_fraction=0.5)  # fmt: skip


def _conditions(batch=4, horizon=16):
    g = torch.Generator().manual_seed(1)
    return {0: torch.rand(batch, 4, generator=g) * 2 - 1, horizon - 1: torch.rand(batch, 4, generator=g) * 2 - 1}


@pytest.mark.parametrize("sampler,steps", [("ddpm", None), ("ddim", 4), ("ddim", 10), ("dpm++2m", 3), ("dpm++2m", 10)])
def test_conditions_hold_exactly_in_samples(sampler, steps):
    diffusion = _tiny()
    conditions = _conditions()
    result = diffusion.sample(conditions, torch.Generator().manual_seed(0), sampler=sampler, steps=steps)
    x = result.trajectories
    assert x.shape == (4, 16, 6)
    assert torch.equal(x[:, 0, 2:], conditions[0])
    assert torch.equal(x[:, 15, 2:], conditions[15])
    assert x.abs().max() <= 1.0 + 1e-6  # clipped x0 for the limits normalizer


def test_condition_features_hold_each_end_and_a_flag():
    first, last = torch.tensor([[1.0, 2.0], [3.0, 4.0]]), torch.tensor([[5.0, 6.0], [float("nan")] * 2])
    features = condition_features({0: first, 7: last}, length=8, batch=2, observation_dim=2)
    assert features.tolist() == [[1, 2, 1, 5, 6, 1], [3, 4, 1, 0, 0, 0]]  # a NaN row: a free end, flag 0
    only_first = condition_features({0: torch.tensor([1.0, 2.0])}, length=8, batch=2, observation_dim=2)
    assert only_first.tolist() == [[1, 2, 1, 0, 0, 0]] * 2  # one state for the batch; the last end is free
    with pytest.raises(ConfigError, match="index 3 cannot be embedded"):
        condition_features({3: first}, length=8, batch=2, observation_dim=2)


def test_condition_embedding_gives_the_network_the_states_beside_its_input():
    plain, embedding = _tiny(), _tiny(condition_embedding=True)
    assert not plain.embeds_conditions and embedding.model.condition_dim == 2 * (4 + 1)
    x_t, t = torch.randn(4, 16, 6, generator=torch.Generator().manual_seed(0)), torch.full((4,), 9)
    conditions, moved = _conditions(), {index: state + 0.5 for index, state in _conditions().items()}
    with torch.inference_mode():  # the input rows stay as they are: only the embedded states differ
        assert torch.equal(plain.network(x_t, t, conditions), plain.network(x_t, t, moved))
        assert (embedding.network(x_t, t, conditions) - embedding.network(x_t, t, moved)).abs().mean() > 1e-3
    with pytest.raises(ValueError, match="embeds its conditions"):
        embedding.model(x_t, t)
    x = embedding.sample(conditions, torch.Generator().manual_seed(0), sampler="ddim", steps=4).trajectories
    assert torch.equal(x[:, 0, 2:], conditions[0]) and torch.equal(x[:, 15, 2:], conditions[15])


class _VelocityOracle(torch.nn.Module):
    """Outputs the true v of a known x_0 at every step: x_t and t are all it needs."""

    def __init__(self, x0, schedule):
        super().__init__()
        self.x0, self.schedule = x0, schedule

    def forward(self, x, t):
        abar = self.schedule.alphas_cumprod[t][:, None, None]
        return (abar.sqrt() * x - self.x0) / (1 - abar).sqrt()


def test_velocity_prediction_recovers_x0_and_an_oracle_has_no_loss():
    x0 = torch.rand(3, 16, 6, generator=torch.Generator().manual_seed(0)) * 2 - 1
    diffusion = GaussianDiffusion(
        _ZeroDenoiser(), horizon=16, observation_dim=4, action_dim=2, n_diffusion_steps=20, predict_velocity=True
    )
    diffusion.model = _VelocityOracle(x0, diffusion)
    t = torch.tensor([0, 9, 19])
    noise = torch.randn(x0.shape, generator=torch.Generator().manual_seed(1))
    x_t = (
        diffusion.sqrt_alphas_cumprod[t][:, None, None] * x0
        + diffusion.sqrt_one_minus_alphas_cumprod[t][:, None, None] * noise
    )
    v = (
        diffusion.sqrt_alphas_cumprod[t][:, None, None] * noise
        - diffusion.sqrt_one_minus_alphas_cumprod[t][:, None, None] * x0
    )
    torch.testing.assert_close(diffusion.model(x_t, t), v, atol=1e-3, rtol=1e-3)  # v = sqrt(abar) eps - ... x_0
    torch.testing.assert_close(diffusion.predict_start(x_t, t, v), x0, atol=1e-5, rtol=1e-5)
    conditions = {
        0: x0[:, 0, 2:],
        15: torch.where(torch.tensor([True, False, True])[:, None], float("nan"), x0[:, 15, 2:]),
    }
    assert float(diffusion.loss(x0, conditions, torch.Generator().manual_seed(0))) < 1e-8
    diffusion.model = _ZeroDenoiser()  # only the free entries count: a zero output is wrong there alone
    assert float(diffusion.loss(x0, conditions, torch.Generator().manual_seed(0))) > 0.1
    with pytest.raises(ConfigError, match="exclude each other"):
        GaussianDiffusion(
            _ZeroDenoiser(), horizon=16, observation_dim=4, action_dim=2, predict_epsilon=True, predict_velocity=True
        )


def test_same_generator_state_gives_the_same_plan_and_other_seeds_differ():
    diffusion = _tiny()
    conditions = _conditions()
    a = diffusion.sample(conditions, torch.Generator().manual_seed(7)).trajectories
    b = diffusion.sample(conditions, torch.Generator().manual_seed(7)).trajectories
    c = diffusion.sample(conditions, torch.Generator().manual_seed(8)).trajectories
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_sampling_at_another_horizon_and_its_errors():
    diffusion = _tiny()
    conditions = _conditions(horizon=8)
    x = diffusion.sample(conditions, torch.Generator().manual_seed(0), horizon=8).trajectories
    assert x.shape == (4, 8, 6) and torch.equal(x[:, 7, 2:], conditions[7])
    with pytest.raises(ConfigError, match="outside the horizon"):
        diffusion.sample(_conditions(horizon=16), torch.Generator(), horizon=8)
    with pytest.raises(ConfigError, match="not divisible"):
        diffusion.sample({0: torch.zeros(2, 4)}, torch.Generator(), horizon=9)
    with pytest.raises(ConfigError, match="ddim"):
        diffusion.sample({0: torch.zeros(2, 4)}, torch.Generator(), steps=3)
    with pytest.raises(ConfigError, match="shape"):
        diffusion.sample({0: torch.zeros(2, 3)}, torch.Generator())


def test_ddim_timesteps_cover_the_chain():
    diffusion = _tiny(steps=20)
    assert diffusion.timesteps("ddim", 5) == [19, 14, 10, 5, 0]
    assert diffusion.timesteps("ddpm", None) == list(range(19, -1, -1))


class _ShrinkDenoiser(torch.nn.Module):
    """Predicts x0 = 0.9 x_t: a stand-in for a trained denoiser, so that guidance effects reach the sample."""

    def forward(self, x, t):
        return 0.9 * x


def test_dpm_solver_first_order_is_ddim_and_second_order_differs_deterministically():
    """DPM-Solver++'s first-order update is DDIM (Lu et al., 2022, Sec. 4.1): with 2 steps both samplers meet."""
    diffusion, conditions = _tiny(), _conditions()

    def run(sampler, steps, seed=0):
        return diffusion.sample(conditions, torch.Generator().manual_seed(seed), sampler=sampler, steps=steps)

    torch.testing.assert_close(run("dpm++2m", 2).trajectories, run("ddim", 2).trajectories)
    second, ddim = run("dpm++2m", 6).trajectories, run("ddim", 6).trajectories
    assert not torch.allclose(second, ddim, atol=1e-4)
    assert torch.equal(second, run("dpm++2m", 6).trajectories)  # deterministic given the initial noise
    assert not torch.equal(second, run("dpm++2m", 6, seed=1).trajectories)


def test_dpm_solver_step_matches_its_formula():
    """One second-order update by hand: x_s = (sigma_s / sigma_t) x - alpha_s (e^-h - 1) D, D from two x0 estimates."""
    diffusion = _tiny()
    abar = diffusion.alphas_cumprod.double()
    x, x0, x0_last = (torch.randn(2, 16, 6, generator=torch.Generator().manual_seed(k)) for k in range(3))
    lam = lambda t: torch.log(abar[t].sqrt() / (1 - abar[t]).sqrt())  # noqa: E731
    t, s, h_last = 6, 3, 0.7
    h = float(lam(s) - lam(t))
    r = h_last / h
    expected = ((1 - abar[s]) / (1 - abar[t])).sqrt() * x - abar[s].sqrt() * np.expm1(-h) * (
        (1 + 1 / (2 * r)) * x0 - 1 / (2 * r) * x0_last
    )
    got, got_h = diffusion._dpm_solver_step(x, t, s, x0, (x0_last, h_last), final=False)
    assert got_h == pytest.approx(h)
    torch.testing.assert_close(got, expected.float(), rtol=1e-5, atol=1e-6)


def test_dpm_solver_works_with_value_guidance():
    diffusion = GaussianDiffusion(_ShrinkDenoiser(), horizon=16, observation_dim=4, action_dim=2, n_diffusion_steps=20)

    def value(x, t):
        return x[:, :, 2].mean(dim=1, keepdim=True)

    conditions = {0: torch.zeros(8, 4)}
    plain = diffusion.sample(conditions, torch.Generator().manual_seed(0), sampler="dpm++2m", steps=5).trajectories
    guide = Guide(value=value, scale=20.0, n_guide_steps=2, t_stopgrad=0)
    guided = diffusion.sample(conditions, torch.Generator().manual_seed(0), sampler="dpm++2m", steps=5, guide=guide)
    assert value(guided.trajectories, None).mean() > value(plain, None).mean()
    assert torch.equal(guided.trajectories[:, 0, 2:], conditions[0]) and guided.values.shape == (8,)


def test_value_guidance_raises_the_value_of_samples():
    diffusion = GaussianDiffusion(_ShrinkDenoiser(), horizon=16, observation_dim=4, action_dim=2, n_diffusion_steps=20)

    def value(x, t):  # prefers trajectories whose first observation column is large
        return x[:, :, 2].mean(dim=1, keepdim=True)

    conditions = {0: torch.zeros(16, 4)}
    unguided = diffusion.sample(conditions, torch.Generator().manual_seed(0)).trajectories
    guide = Guide(value=value, scale=20.0, n_guide_steps=2, t_stopgrad=0)
    guided = diffusion.sample(conditions, torch.Generator().manual_seed(0), guide=guide)
    assert value(guided.trajectories, None).mean() > value(unguided, None).mean() + 0.5
    assert torch.equal(guided.trajectories[:, 0, 2:], conditions[0])
    best = guided.best_per_group(4)
    assert torch.equal(best, guided.values.reshape(4, 4).argmax(dim=1) + torch.tensor([0, 4, 8, 12]))
    assert torch.allclose(guided.values, value(guided.trajectories, None).reshape(-1))


def test_a_zero_guide_scale_skips_the_gradients_and_equals_unguided_sampling():
    diffusion = GaussianDiffusion(_ShrinkDenoiser(), horizon=16, observation_dim=4, action_dim=2, n_diffusion_steps=20)
    calls = []

    def value(x, t):
        calls.append(torch.is_grad_enabled())
        return x[:, :, 2].mean(dim=1, keepdim=True)

    conditions = {0: torch.zeros(8, 4)}
    for sampler, steps in (("ddpm", None), ("dpm++2m", 5)):
        calls.clear()
        plain = diffusion.sample(conditions, torch.Generator().manual_seed(3), sampler=sampler, steps=steps)
        guide = Guide(value=value, scale=0.0, n_guide_steps=2, t_stopgrad=0)
        flat = diffusion.sample(conditions, torch.Generator().manual_seed(3), sampler=sampler, steps=steps, guide=guide)
        assert calls == [False]  # only the final ranking: no gradient step was computed
        assert torch.equal(flat.trajectories, plain.trajectories)
        assert torch.equal(flat.values, value(plain.trajectories, None).reshape(-1))


@pytest.mark.parametrize("condition_embedding,velocity", [(False, False), (True, False), (False, True)])
def test_training_loss_falls_and_a_tiny_model_learns_straight_paths(condition_embedding, velocity):
    data = straight_paths(n_paths=256, length=24, seed=0)
    windows = WindowDataset(data, horizon=16, kind="goal", normalizer="limits")
    diffusion = _tiny(horizon=16, steps=10, dim=16, condition_embedding=condition_embedding, velocity=velocity)
    diffusion.train()
    optimizer = torch.optim.Adam(diffusion.parameters(), lr=2e-3)
    rng, generator = np.random.default_rng(0), torch.Generator().manual_seed(0)
    losses = []
    for _ in range(800):
        batch = windows.sample(32, rng)
        loss = diffusion.loss(batch.trajectories, batch.conditions, generator)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    # v's target keeps a noise-like part at low noise (v = eps there), so its loss cannot fall as far
    assert np.mean(losses[-50:]) < (0.2 if velocity else 0.1) * np.mean(losses[:50])
    diffusion.eval()
    test = windows.windows(np.arange(0, len(windows), len(windows) // 16)[:16])
    plans = diffusion.sample(test.conditions, torch.Generator().manual_seed(0)).trajectories
    xy = windows.normalizer.unnormalize(plans)[:, :, 2:4].numpy()
    start, end = xy[:, :1], xy[:, -1:]
    direction = (end - start) / np.linalg.norm(end - start, axis=-1, keepdims=True)
    offset = xy - start
    off_line = np.abs(offset[..., 0] * direction[..., 1] - offset[..., 1] * direction[..., 0])
    assert np.median(off_line) < 0.15  # maze units; the data lie exactly on the lines


def test_precision_auto_follows_the_hardware(monkeypatch):
    import rediffuser.hardware as hardware

    cpu = torch.device("cpu")
    monkeypatch.setattr(hardware, "cpu_flags", lambda: frozenset({"avx2", "fma"}))
    assert hardware.resolve_precision("auto", cpu, quality_checked=True) == "fp32"  # AVX2: bf16 emulated, 16x slower
    monkeypatch.setattr(hardware, "cpu_flags", lambda: frozenset({"avx512f", "amx_bf16"}))
    assert hardware.resolve_precision("auto", cpu, quality_checked=True) == "bf16"
    assert hardware.resolve_precision("auto", cpu, quality_checked=False) == "fp32"  # no quality check: fp32
    for explicit in ("fp32", "bf16"):  # an explicit choice is kept, checked or not
        assert hardware.resolve_precision(explicit, cpu, quality_checked=False) == explicit
    with pytest.raises(ConfigError, match="unknown --precision 'fp16'"):
        hardware.resolve_precision("fp16", cpu, quality_checked=True)


def test_precision_auto_needs_the_tasks_bf16_check(monkeypatch):
    import dataclasses

    import rediffuser.hardware as hardware
    from rediffuser.tasks import get_task

    monkeypatch.setattr(hardware, "cpu_flags", lambda: frozenset({"avx512f", "amx_bf16"}))
    task = dataclasses.replace(get_task("hopper"), bf16_checks={"planning": "results/some-check.json"})
    assert task.precision("auto", "cpu", use="planning") == "bf16"
    assert task.precision("auto", "cpu", use="training") == "fp32"  # checked for planning only
    unchecked = dataclasses.replace(task, bf16_checks={})
    assert unchecked.precision("auto", "cpu", use="planning") == "fp32"


def test_bf16_planning_keeps_conditions_exact_and_stays_close_to_fp32():
    from rediffuser.data.normalizers import fit_normalizer
    from rediffuser.planning.diffuser import DiffuserPlanner

    diffusion = _tiny()
    normalizer = fit_normalizer("limits", np.random.default_rng(0).uniform(-1, 1, (100, 6)))
    starts, goals = np.random.default_rng(1).uniform(-0.5, 0.5, (2, 3, 4))
    plans = {}
    for precision in ("fp32", "bf16"):
        planner = DiffuserPlanner(diffusion, normalizer, sampler="ddim", steps=4, precision=precision)
        assert planner.describe()["precision"] == precision
        result = planner.sample(starts, goals, torch.Generator().manual_seed(0))
        assert result.trajectories.dtype == torch.float32
        conditions = planner.conditions(starts, goals, 16)
        assert torch.equal(result.trajectories[:, 0, 2:], conditions[0])
        assert torch.equal(result.trajectories[:, 15, 2:], conditions[15])
        plans[precision] = result.trajectories
    assert not torch.equal(plans["bf16"], plans["fp32"])  # autocast was on
    torch.testing.assert_close(plans["bf16"], plans["fp32"], atol=0.1, rtol=0.1)


def test_compiled_denoiser_matches_eager_and_keeps_its_state_dict():
    from rediffuser.hardware import compile_module

    diffusion, conditions = _tiny(), _conditions()
    keys = list(diffusion.state_dict())
    eager = diffusion.sample(conditions, torch.Generator().manual_seed(0), sampler="ddim", steps=3).trajectories
    compile_module(diffusion.model, backend="aot_eager")  # the graph capture; benchmarks time the inductor backend
    compiled = diffusion.sample(conditions, torch.Generator().manual_seed(0), sampler="ddim", steps=3).trajectories
    torch.testing.assert_close(compiled, eager, atol=1e-5, rtol=1e-5)
    assert list(diffusion.state_dict()) == keys


def test_planning_compilation_compiles_twice_as_the_batch_shrinks():
    # dynamic=None: the first batch compiles statically, the first change once more with a symbolic batch; the
    # later sizes (episodes ending one by one) reuse that graph instead of compiling each (dynamic=False would)
    from rediffuser.hardware import compile_module

    graphs = []

    def counting_backend(graph, example_inputs):
        graphs.append(graph)
        return graph.forward

    def graphs_after_each_batch(dynamic):
        torch._dynamo.reset()
        graphs.clear()
        diffusion = _tiny()
        compile_module(diffusion.model, backend=counting_backend, dynamic=dynamic)
        counts = []
        try:
            for batch in (6, 5, 4, 2):
                diffusion.sample(_conditions(batch), torch.Generator().manual_seed(0), sampler="ddim", steps=2)
                counts.append(len(graphs))
        finally:
            torch._dynamo.reset()
        return counts

    first, second, *later = graphs_after_each_batch(None)
    assert second == 2 * first and later == [second, second]  # compiled at 6 and at 5, never again
    static = graphs_after_each_batch(False)
    assert static == [first * k for k in (1, 2, 3, 4)]  # training's setting: every batch size compiles


def _planner(elite: int, candidates: int = 8, guided: bool = True):
    from rediffuser.data.normalizers import GaussianNormalizer
    from rediffuser.planning.diffuser import DiffuserPlanner

    diffusion = GaussianDiffusion(_ShrinkDenoiser(), horizon=16, observation_dim=4, action_dim=2, n_diffusion_steps=20)
    normalizer = GaussianNormalizer(shift=np.full(6, 0.5), scale=np.full(6, 2.0))

    def value(x, t):  # prefers a large first action component
        return x[:, 0, :1]

    guide = Guide(value=value, scale=0.0, n_guide_steps=2, t_stopgrad=0) if guided else None
    return DiffuserPlanner(diffusion, normalizer, candidates, "dpm++2m", 5, guide=guide, elite=elite)


def test_elite_executes_the_mean_first_action_of_the_best_candidates_by_value():
    observations = np.zeros((3, 4), np.float32)
    best_only = _planner(elite=1).plan(observations, None, torch.Generator().manual_seed(0))
    elite = _planner(elite=3).plan(observations, None, torch.Generator().manual_seed(0))
    for one, three in zip(best_only, elite, strict=True):
        assert np.array_equal(one.candidates, three.candidates) and one.chosen == three.chosen
        assert np.array_equal(one.actions, one.candidates[one.chosen, :, :2])  # elite 1: the best one's, exactly
        top3 = np.argsort(-one.values)[:3]
        np.testing.assert_allclose(three.actions[0], one.candidates[top3, 0, :2].mean(axis=0), rtol=1e-6)
        assert np.array_equal(three.actions[1:], one.actions[1:])
        assert np.array_equal(three.observations, one.observations)
        assert three.actions[0, 0] < one.actions[0, 0]  # the best by value has the largest first component
    everyone = _planner(elite=8).plan(observations, None, torch.Generator().manual_seed(0))
    np.testing.assert_allclose(everyone[0].actions[0], best_only[0].candidates[:, 0, :2].mean(axis=0), rtol=1e-6)


def test_elite_mean_action_ranks_by_value_and_keeps_ties_in_order():
    from rediffuser.planning.diffuser import elite_mean_action

    actions = np.array([[0.0, 1.0], [2.0, 3.0], [4.0, 5.0], [6.0, 7.0]])
    np.testing.assert_array_equal(elite_mean_action(actions, np.array([0.1, 0.9, 0.5, 0.9]), 2), [4.0, 5.0])
    np.testing.assert_array_equal(elite_mean_action(actions, np.array([0.1, 0.9, 0.5, 0.9]), 1), [2.0, 3.0])


@pytest.mark.parametrize(
    "elite,candidates,guided,message",
    [(0, 8, True, "--elite must be in"), (9, 8, True, "--elite must be in"), (2, 8, False, "pass a value model")],
)
def test_impossible_elite_settings_are_refused(elite, candidates, guided, message):
    from rediffuser.planning.options import PlannerOptions

    with pytest.raises(ConfigError, match=message):
        _planner(elite, candidates, guided)
    with pytest.raises(ConfigError, match=message):
        PlannerOptions(candidates=candidates, elite=elite, value="value-run" if guided else None)
