"""Gaussian diffusion over trajectories (Ho et al., 2020; Janner et al., 2022), with inpainting conditions.

Notation: ``x_0`` a normalized trajectory ``[B, H, A + O]``; ``q(x_t | x_0) = N(sqrt(abar_t) x_0, (1 - abar_t) I)``
(Eq. 1 of DDPM); the denoiser predicts ``x_0`` (or the noise ``eps``); the reverse step samples the posterior
``q(x_{t-1} | x_t, x_0)`` with fixed variance ``beta~_t = beta_t (1 - abar_{t-1}) / (1 - abar_t)`` (DDPM Eq. 7).
Conditioning is inpainting: observation columns at the conditioned time indices are overwritten with the given
states in training (input and output) and after every reverse step; actions are never overwritten.

Samplers: ``ddpm`` (ancestral, every step), ``ddim`` (Song et al., 2021, Eq. 12) and ``dpm++2m`` (DPM-Solver++(2M),
Lu et al., 2022, Algorithm 2: the multistep second-order solver of the diffusion ODE in data prediction) on any
subsequence of the training steps; both reuse a DDPM-trained model unchanged. Value guidance (Diffuser Sec. 3.2):
before each reverse step, ``n_guide_steps`` times ``x_t += scale * beta~_t * grad_x J(x_t, t)`` (zero when
``t < t_stopgrad``, and not computed when ``scale`` is 0), re-applying the conditions each time.

Every sampling call takes an explicit ``torch.Generator``: the same generator state gives the same plan.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from rediffuser import randomness
from rediffuser.data.windows import Conditions
from rediffuser.errors import ConfigError

Sampler = Literal["ddpm", "ddim", "dpm++2m"]
SAMPLERS = ("ddpm", "ddim", "dpm++2m")


def cosine_beta_schedule(steps: int, s: float = 0.008) -> torch.Tensor:
    """Cosine schedule (Nichol & Dhariwal, 2021, Eq. 17) as the reference computes it, betas clipped to [0, 0.999]."""
    count = steps + 1
    x = torch.linspace(0, count, count, dtype=torch.float64)
    alphas_cumprod = torch.cos(((x / count) + s) / (1 + s) * math.pi * 0.5) ** 2
    alphas_cumprod = alphas_cumprod / alphas_cumprod[0]
    betas = 1 - (alphas_cumprod[1:] / alphas_cumprod[:-1])
    return betas.clamp(0.0, 0.999).float()


def schedule_buffers(steps: int) -> dict[str, torch.Tensor]:
    """Every per-step coefficient of the forward process and the posterior, computed in float64, stored float32."""
    betas = cosine_beta_schedule(steps).double()
    alphas = 1.0 - betas
    alphas_cumprod = torch.cumprod(alphas, dim=0)
    alphas_cumprod_prev = torch.cat([torch.ones(1, dtype=torch.float64), alphas_cumprod[:-1]])
    posterior_variance = betas * (1.0 - alphas_cumprod_prev) / (1.0 - alphas_cumprod)
    buffers = {
        "betas": betas,
        "alphas_cumprod": alphas_cumprod,
        "alphas_cumprod_prev": alphas_cumprod_prev,
        "sqrt_alphas_cumprod": alphas_cumprod.sqrt(),
        "sqrt_one_minus_alphas_cumprod": (1.0 - alphas_cumprod).sqrt(),
        "sqrt_recip_alphas_cumprod": (1.0 / alphas_cumprod).sqrt(),
        "sqrt_recipm1_alphas_cumprod": (1.0 / alphas_cumprod - 1).sqrt(),
        "posterior_variance": posterior_variance,
        "posterior_log_variance_clipped": posterior_variance.clamp(min=1e-20).log(),
        "posterior_mean_coef1": betas * alphas_cumprod_prev.sqrt() / (1.0 - alphas_cumprod),
        "posterior_mean_coef2": (1.0 - alphas_cumprod_prev) * alphas.sqrt() / (1.0 - alphas_cumprod),
    }
    return {name: value.float() for name, value in buffers.items()}


def _at(buffer: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Per-sample coefficient ``buffer[t]`` shaped ``[B, 1, 1]`` to broadcast over ``[B, H, C]``."""
    return buffer[t][:, None, None]


def noise_like(shape: tuple[int, ...], generator: randomness.Randomness, device: torch.device) -> torch.Tensor:
    """Standard normal noise drawn from ``generator`` (on its own device, so CPU and GPU runs share noise), or
    per episode from a :class:`~rediffuser.randomness.StreamView`."""
    return randomness.normal(shape, generator, device)


def noisy_training_input(
    module: nn.Module,
    x0: torch.Tensor,
    conditions: Conditions,
    generator: torch.Generator,
    shard: tuple[int, int] = (0, 1),
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Forward noising (DDPM Eq. 4): draw ``t ~ U{0..T-1}`` and ``eps``, return ``(x_t, t, eps)``; with the module's
    ``top_step_fraction`` > 0, that share of the steps comes from the top tenth of the schedule instead, and with its
    ``clean_step_fraction`` > 0 that share is step 0 (each drawn only when set: the default stream is DDPM's).

    The conditions are inpainted into ``x_t``. ``module`` carries the schedule buffers (``n_timesteps``,
    ``sqrt_alphas_cumprod``, ...). With ``shard = (rank, world)``, ``x0`` is that slice of a global batch of
    ``world`` equal slices: the steps and noise of the whole global batch are drawn and the slice's are used, so
    data-parallel training sees the noise of the one-process run.
    """
    rank, world = shard
    batch = x0.shape[0]
    rows = slice(rank * batch, (rank + 1) * batch)
    t = torch.randint(0, module.n_timesteps, (batch * world,), generator=generator, device=generator.device)
    top_fraction = getattr(module, "top_step_fraction", 0.0)
    if top_fraction > 0:  # a share of the steps from the top tenth (drawn only then: the default stream is DDPM's)
        low = module.n_timesteps - max(1, module.n_timesteps // 10)
        top = torch.randint(low, module.n_timesteps, (batch * world,), generator=generator, device=generator.device)
        pick = torch.rand(batch * world, generator=generator, device=generator.device) < top_fraction
        t = torch.where(pick, top, t)
    clean_fraction = getattr(module, "clean_step_fraction", 0.0)
    if clean_fraction > 0:
        pick = torch.rand(batch * world, generator=generator, device=generator.device) < clean_fraction
        t = torch.where(pick, torch.zeros_like(t), t)
    t = t[rows].to(x0.device)
    noise = noise_like((batch * world, *x0.shape[1:]), generator, x0.device)[rows]
    x_t = _at(module.sqrt_alphas_cumprod, t) * x0 + _at(module.sqrt_one_minus_alphas_cumprod, t) * noise
    return apply_training_conditions(x_t, conditions, module.action_dim), t, noise


def step_fractions(top: float, clean: float) -> tuple[float, float]:
    """Check the shares of training steps drawn from the top tenth and at step 0 (:func:`noisy_training_input`):
    each in [0, 1) and together below 1, so that some steps stay uniform."""
    for name, value in (("top_step_fraction", top), ("clean_step_fraction", clean)):
        if not 0.0 <= value < 1.0:
            raise ConfigError(f"{name} must be in [0, 1), got {value}")
    if top + clean >= 1.0:
        raise ConfigError(f"top_step_fraction + clean_step_fraction must be below 1, got {top} + {clean}")
    return top, clean


def apply_conditions(x: torch.Tensor, conditions: Conditions, action_dim: int) -> torch.Tensor:
    """Inpaint: overwrite the observation columns at each conditioned time index (in place; returns ``x``). The
    sampling loop's form: every condition row is a state."""
    for index, state in conditions.items():
        x[:, index, action_dim:] = state
    return x


def apply_training_conditions(x: torch.Tensor, conditions: Conditions, action_dim: int) -> torch.Tensor:
    """:func:`apply_conditions` where a row of NaN leaves that trajectory free at that index (training batches
    that condition each window on its first, last or both states, the KUKA windows)."""
    for index, state in conditions.items():
        if state.dtype.is_floating_point and bool(state.isnan().any()):
            x[:, index, action_dim:] = torch.where(state.isnan(), x[:, index, action_dim:], state)
        else:
            x[:, index, action_dim:] = state
    return x


def condition_features(
    conditions: Conditions, length: int, batch: int, observation_dim: int, device: torch.device | None = None
) -> torch.Tensor:
    """The conditioned states as one vector per trajectory, for a denoiser that embeds them
    (``ModelConfig.condition_embedding``): ``[B, 2 (O + 1)]``, the first row's state and a flag (1: conditioned),
    then the last row's; a free end (absent, or a NaN row of :func:`apply_training_conditions`) is zeros with flag
    0. Built on ``device`` (no copy between devices in the sampling loop). Conditions at other indices cannot be
    embedded (``ConfigError``)."""
    slots = {0: 0, length - 1: 1}
    features = torch.zeros(batch, 2, observation_dim + 1, device=device)
    for index, state in conditions.items():
        if index not in slots:
            raise ConfigError(
                f"a condition at index {index} cannot be embedded: only the first (0) and last ({length - 1}) rows"
            )
        state = state.expand(batch, observation_dim).to(features.device)
        given = ~state.isnan().any(dim=-1)
        features[:, slots[index], :observation_dim] = torch.where(given[:, None], state, 0.0)
        features[:, slots[index], observation_dim] = given.float()
    return features.flatten(1)


def _zeros_where_given(conditions: Conditions) -> Conditions:
    """The same conditions with every given state replaced by zeros (NaN rows stay free): with
    :func:`apply_training_conditions` on ones, a mask of the free entries."""
    return {index: torch.where(state.isnan(), state, 0.0) for index, state in conditions.items()}


def loss_weights(
    horizon: int,
    transition_dim: int,
    action_dim: int,
    action_weight: float,
    discount: float,
    observation_weight: float = 1.0,
    observation_weight_from: int = 0,
) -> torch.Tensor:
    """Weights ``[H, C]`` of the loss: ``discount^t`` over time normalized by its mean; first action weighted
    ``action_weight``; the observation columns from ``observation_weight_from`` on weighted ``observation_weight``
    (KUKA: the blocks' numbers, which a small model otherwise leaves where they are)."""
    discounts = discount ** torch.arange(horizon, dtype=torch.float32)
    discounts = discounts / discounts.mean()
    weights = discounts[:, None].repeat(1, transition_dim)
    weights[:, action_dim + observation_weight_from :] *= observation_weight
    weights[0, :action_dim] = action_weight
    return weights


@dataclass
class Guide:
    """Value guidance settings for sampling (Diffuser Sec. 3.2; defaults of the released locomotion models).

    Args:
        value: a network ``J(x_t, t) -> [B, 1]``.
        scale: step size of each gradient step.
        n_guide_steps: gradient steps before each reverse step.
        t_stopgrad: no guidance at diffusion steps ``t < t_stopgrad``.
        scale_by_variance: multiply the gradient by the posterior variance at t (the reference's fixed version);
            otherwise by the posterior standard deviation (an older branch).
    """

    value: Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
    scale: float = 0.1
    n_guide_steps: int = 2
    t_stopgrad: int = 2
    scale_by_variance: bool = True


@dataclass
class SampleResult:
    """The output of one sampling call: trajectories ``[B, H, C]`` (normalized), their values ``[B]`` at t = 0
    when guided, and the optional denoising chain ``[B, S + 1, H, C]``. Batch order is the conditions' order."""

    trajectories: torch.Tensor
    values: torch.Tensor | None = None
    chain: torch.Tensor | None = None

    def best_per_group(self, group_size: int) -> torch.Tensor:
        """Index of the highest-value sample in each consecutive group of ``group_size`` candidates.

        Without values (unguided), the first candidate of each group.
        """
        batch = self.trajectories.shape[0]
        if group_size < 1 or batch % group_size:
            raise ConfigError(f"a batch of {batch} samples cannot be split into groups of {group_size}")
        offsets = torch.arange(0, batch, group_size, device=self.trajectories.device)
        if self.values is None:
            return offsets
        return offsets + self.values.reshape(-1, group_size).argmax(dim=1)


class GaussianDiffusion(nn.Module):
    """Diffusion model over ``[H, A + O]`` trajectories with a denoiser network.

    Args:
        model: denoiser ``f(x_t, t) -> x_0`` (or ``eps`` when ``predict_epsilon``), shapes ``[B, H, C]``.
        horizon: training horizon H (sampling may use another valid horizon).
        observation_dim, action_dim: the column split; observations are the last ``observation_dim`` columns.
        n_diffusion_steps: T.
        predict_epsilon: the network predicts the noise instead of ``x_0``.
        predict_velocity: the network predicts ``v = sqrt(abar) eps - sqrt(1 - abar) x_0`` (Salimans & Ho, 2022,
            Sec. 4), so ``x_0 = sqrt(abar) x_t - sqrt(1 - abar) v``: the input passes through at low noise and the
            output is ``-x_0`` at the top (an ``x_0`` network must learn the identity at low noise).
        clip_denoised: clip the predicted ``x_0`` to [-1, 1] (Maze2D with the limits normalizer).
        action_weight, loss_discount, observation_weight, observation_weight_from: loss weights (see
            :func:`loss_weights`).
    """

    def __init__(
        self,
        model: nn.Module,
        horizon: int,
        observation_dim: int,
        action_dim: int,
        n_diffusion_steps: int = 20,
        predict_epsilon: bool = False,
        predict_velocity: bool = False,
        clip_denoised: bool = False,
        action_weight: float = 1.0,
        loss_discount: float = 1.0,
        loss: str = "l2",
        observation_weight: float = 1.0,
        observation_weight_from: int = 0,
        top_step_fraction: float = 0.0,
        clean_step_fraction: float = 0.0,
    ) -> None:
        super().__init__()
        self.top_step_fraction, self.clean_step_fraction = step_fractions(top_step_fraction, clean_step_fraction)
        if n_diffusion_steps < 1:
            raise ConfigError(f"n_diffusion_steps must be at least 1, got {n_diffusion_steps}")
        self.model = model
        # a denoiser built with a condition_dim (ModelConfig.condition_embedding) also takes condition_features
        self.embeds_conditions = bool(getattr(model, "condition_dim", 0))
        self.horizon = horizon
        self.observation_dim = observation_dim
        self.action_dim = action_dim
        self.transition_dim = observation_dim + action_dim
        self.n_timesteps = n_diffusion_steps
        if predict_epsilon and predict_velocity:
            raise ConfigError("predict_epsilon and predict_velocity exclude each other: set at most one")
        self.predict_epsilon = predict_epsilon
        self.predict_velocity = predict_velocity
        self.clip_denoised = clip_denoised
        self.action_weight = action_weight
        self.loss_discount = loss_discount
        if observation_weight <= 0 or not 0 <= observation_weight_from < observation_dim:
            raise ConfigError(
                f"observation_weight must be positive and observation_weight_from in [0, {observation_dim}), got "
                f"{observation_weight} and {observation_weight_from}"
            )
        self.observation_weights = (observation_weight, observation_weight_from)
        if loss not in ("l1", "l2"):
            raise ConfigError(f"unknown loss '{loss}'; choose l1 or l2")
        self.loss_type = loss

        for name, value in schedule_buffers(n_diffusion_steps).items():
            self.register_buffer(name, value, persistent=False)
        self.register_buffer(
            "weights",
            loss_weights(
                horizon, self.transition_dim, action_dim, action_weight, loss_discount, *self.observation_weights
            ),
            persistent=False,
        )

    # ----------------------------------------------------------------------------------------------- helpers
    def network(self, x_t: torch.Tensor, t: torch.Tensor, conditions: Conditions) -> torch.Tensor:
        """The denoiser's output at ``(x_t, t)``; the conditions go in as features where it embeds them."""
        if not self.embeds_conditions:
            return self.model(x_t, t)
        features = condition_features(conditions, x_t.shape[1], x_t.shape[0], self.observation_dim, x_t.device)
        return self.model(x_t, t, features.to(x_t.dtype))

    def predict_start(self, x_t: torch.Tensor, t: torch.Tensor, output: torch.Tensor) -> torch.Tensor:
        """``x_0`` from the network output: the output itself, ``(x_t - sqrt(1 - abar) eps) / sqrt(abar)``, or
        ``sqrt(abar) x_t - sqrt(1 - abar) v``."""
        if self.predict_epsilon:
            return _at(self.sqrt_recip_alphas_cumprod, t) * x_t - _at(self.sqrt_recipm1_alphas_cumprod, t) * output
        if self.predict_velocity:
            return _at(self.sqrt_alphas_cumprod, t) * x_t - _at(self.sqrt_one_minus_alphas_cumprod, t) * output
        return output

    def denoise(self, x_t: torch.Tensor, t: torch.Tensor, conditions: Conditions) -> torch.Tensor:
        """The model's estimate of ``x_0`` at ``(x_t, t)``, clipped if configured, with conditions inpainted."""
        x0 = self.predict_start(x_t, t, self.network(x_t, t, conditions))
        if self.clip_denoised:
            x0 = x0.clamp(-1.0, 1.0)
        return apply_conditions(x0, conditions, self.action_dim)

    # ---------------------------------------------------------------------------------------------- training
    def loss(
        self, x0: torch.Tensor, conditions: Conditions, generator: torch.Generator, shard: tuple[int, int] = (0, 1)
    ) -> torch.Tensor:
        """Weighted L2 (or L1) between the network output and ``x_0`` (or ``eps``, or ``v``) at a uniformly drawn
        step (DDPM Eq. 14); ``shard`` as in :func:`noisy_training_input`."""
        x_t, t, noise = noisy_training_input(self, x0, conditions, generator, shard)
        output = self.network(x_t, t, conditions)
        if self.predict_epsilon:
            target = noise
        elif self.predict_velocity:
            # v of the input as it is: an inpainted row (x_t = x_0 there) gets the v that returns x_0 exactly
            target = (_at(self.sqrt_alphas_cumprod, t) * x_t - x0) / _at(self.sqrt_one_minus_alphas_cumprod, t)
            free = apply_training_conditions(torch.ones_like(x_t), _zeros_where_given(conditions), self.action_dim)
            output = torch.where(free.bool(), output, target)  # no loss on the inpainted entries
        else:
            output = apply_training_conditions(output, conditions, self.action_dim)
            target = x0
        weights = (
            self.weights
            if x0.shape[1] == self.horizon
            else loss_weights(
                x0.shape[1],
                self.transition_dim,
                self.action_dim,
                self.action_weight,
                self.loss_discount,
                *self.observation_weights,
            ).to(x0.device)
        )
        error = (output - target).abs() if self.loss_type == "l1" else (output - target) ** 2
        return (error * weights).mean()

    # ---------------------------------------------------------------------------------------------- sampling
    def timesteps(self, sampler: Sampler, steps: int | None) -> list[int]:
        """The descending diffusion steps a sampler visits (all T for DDPM; an even subsequence for DDIM and
        DPM-Solver++)."""
        if sampler == "ddpm":
            if steps not in (None, self.n_timesteps):
                raise ConfigError(
                    f"the ddpm sampler takes every one of the {self.n_timesteps} steps; use --sampler ddim for "
                    f"{steps} steps"
                )
            return list(range(self.n_timesteps - 1, -1, -1))
        if sampler not in SAMPLERS:
            raise ConfigError(f"unknown sampler '{sampler}'; choose one of {', '.join(SAMPLERS)}")
        steps = self.n_timesteps if steps is None else steps
        if not 1 <= steps <= self.n_timesteps:
            raise ConfigError(f"{sampler} steps must be in [1, {self.n_timesteps}], got {steps}")
        grid = torch.linspace(0, self.n_timesteps - 1, steps).round().long().unique().tolist()
        return sorted(grid, reverse=True)

    def _guide(self, x: torch.Tensor, t: torch.Tensor, conditions: Conditions, guide: Guide) -> torch.Tensor:
        if int(t[0]) < guide.t_stopgrad or guide.scale == 0.0:  # a zero step moves nothing: skip its gradients
            return x
        factor = _at(self.posterior_variance, t)
        if not guide.scale_by_variance:
            factor = factor.sqrt()
        for _ in range(guide.n_guide_steps):
            with torch.enable_grad():
                x_in = x.detach().requires_grad_(True)
                (gradient,) = torch.autograd.grad(guide.value(x_in, t).sum(), x_in)
            x = apply_conditions(x.detach() + guide.scale * factor * gradient, conditions, self.action_dim)
        return x

    def _ddpm_step(
        self, x: torch.Tensor, t: torch.Tensor, conditions: Conditions, generator: torch.Generator
    ) -> torch.Tensor:
        x0 = self.denoise(x, t, conditions)
        mean = _at(self.posterior_mean_coef1, t) * x0 + _at(self.posterior_mean_coef2, t) * x
        if int(t[0]) == 0:
            return mean
        std = (0.5 * _at(self.posterior_log_variance_clipped, t)).exp()
        return mean + std * noise_like(tuple(x.shape), generator, x.device)

    def _ddim_step(
        self,
        x: torch.Tensor,
        t: torch.Tensor,
        t_prev: int,
        conditions: Conditions,
        eta: float,
        generator: torch.Generator,
    ) -> torch.Tensor:
        x0 = self.denoise(x, t, conditions)
        abar = _at(self.alphas_cumprod, t)
        eps = (x - abar.sqrt() * x0) / (1.0 - abar).sqrt()
        if t_prev < 0:
            return x0
        abar_prev = self.alphas_cumprod[t_prev]
        sigma = eta * ((1 - abar_prev) / (1 - abar) * (1 - abar / abar_prev)).sqrt()
        x_prev = abar_prev.sqrt() * x0 + (1 - abar_prev - sigma**2).clamp(min=0).sqrt() * eps
        if eta > 0:
            x_prev = x_prev + sigma * noise_like(tuple(x.shape), generator, x.device)
        return x_prev

    def _dpm_solver_step(
        self,
        x: torch.Tensor,
        t: int,
        t_prev: int,
        x0: torch.Tensor,
        history: tuple[torch.Tensor, float] | None,
        final: bool,
    ) -> tuple[torch.Tensor, float]:
        """One DPM-Solver++(2M) update from step ``t`` to the less noisy ``t_prev`` (Lu et al., 2022, Alg. 2).

        With ``alpha = sqrt(abar)``, ``sigma = sqrt(1 - abar)``, ``lambda = log(alpha / sigma)`` and
        ``h = lambda_prev - lambda_t``: ``x_prev = (sigma_prev / sigma_t) x - alpha_prev (e^{-h} - 1) D``, where
        ``D = x0`` on the first step (and, for stability, on the last update of a short schedule) and otherwise
        ``D = (1 + 1 / 2r) x0 - (1 / 2r) x0_last`` with ``r = h_last / h``. Returns ``x_prev`` and ``h``.
        """
        abar_t, abar_prev = self.alphas_cumprod[t], self.alphas_cumprod[t_prev]
        alpha_prev, sigma_t, sigma_prev = abar_prev.sqrt(), (1 - abar_t).sqrt(), (1 - abar_prev).sqrt()
        h = float(torch.log(alpha_prev / sigma_prev) - torch.log(abar_t.sqrt() / sigma_t))
        estimate = x0
        if history is not None and not final:
            x0_last, h_last = history
            half_inverse_r = 0.5 * h / h_last
            estimate = (1.0 + half_inverse_r) * x0 - half_inverse_r * x0_last
        return (sigma_prev / sigma_t) * x - alpha_prev * math.expm1(-h) * estimate, h

    @torch.no_grad()
    def sample(
        self,
        conditions: Conditions,
        generator: torch.Generator,
        batch_size: int | None = None,
        horizon: int | None = None,
        sampler: Sampler = "ddpm",
        steps: int | None = None,
        eta: float = 0.0,
        guide: Guide | None = None,
        return_chain: bool = False,
    ) -> SampleResult:
        """Sample trajectories that satisfy ``conditions`` exactly.

        Args:
            conditions: ``{time index: states [B, O]}`` (normalized); ``B`` is the batch size.
            generator: the random generator that makes the call reproducible.
            batch_size: defaults to the conditions' batch size.
            horizon: defaults to the training horizon; any horizon the network accepts.
            sampler: ``"ddpm"`` (ancestral, all steps), ``"ddim"`` (``steps`` of them, ``eta`` noise) or
                ``"dpm++2m"`` (``steps`` model calls of DPM-Solver++(2M), deterministic after the initial noise).
            guide: optional value guidance; the samples' values are returned for ranking
                (:meth:`SampleResult.best_per_group`).
            return_chain: also return the intermediate ``x_t``.
        """
        horizon = self.horizon if horizon is None else horizon
        if conditions:
            batch_size = next(iter(conditions.values())).shape[0] if batch_size is None else batch_size
        if batch_size is None:
            raise ConfigError("give batch_size when sampling without conditions")
        for index, state in conditions.items():
            if not 0 <= index < horizon:
                raise ConfigError(f"condition index {index} lies outside the horizon {horizon}")
            if state.shape != (batch_size, self.observation_dim):
                raise ConfigError(
                    f"condition at {index} has shape {tuple(state.shape)}, "
                    f"expected ({batch_size}, {self.observation_dim})"
                )
        device = self.betas.device
        schedule = self.timesteps(sampler, steps)
        x = noise_like((batch_size, horizon, self.transition_dim), generator, device)
        x = apply_conditions(x, conditions, self.action_dim)
        chain = [x] if return_chain else None
        history: tuple[torch.Tensor, float] | None = None
        for position, step in enumerate(schedule):
            t = torch.full((batch_size,), step, dtype=torch.long, device=device)
            if guide is not None:
                x = self._guide(x, t, conditions, guide)
            t_prev = schedule[position + 1] if position + 1 < len(schedule) else -1
            if sampler == "ddpm":
                x = self._ddpm_step(x, t, conditions, generator)
            elif sampler == "ddim":
                x = self._ddim_step(x, t, t_prev, conditions, eta, generator)
            else:
                x0 = self.denoise(x, t, conditions)
                if t_prev < 0:
                    x = x0
                else:
                    final = position + 2 == len(schedule) and len(schedule) < 15  # lower order at the end
                    x, h = self._dpm_solver_step(x, step, t_prev, x0, history, final)
                    history = (x0, h)
            x = apply_conditions(x, conditions, self.action_dim)
            if chain is not None:
                chain.append(x)
        values = None
        if guide is not None:
            values = guide.value(x, torch.zeros(batch_size, dtype=torch.long, device=device)).reshape(-1)
        return SampleResult(x, values, None if chain is None else torch.stack(chain, dim=1))


class ValueDiffusion(nn.Module):
    """A value network trained on noisy trajectories ``x_t`` of the same cosine schedule (Diffuser Sec. 3.2).

    ``loss`` regresses ``J(x_t, t)`` on the window's discounted return with MSE; calling the module evaluates
    ``J(x, t)`` (the guide used by :meth:`GaussianDiffusion.sample`).
    """

    def __init__(
        self,
        model: nn.Module,
        observation_dim: int,
        action_dim: int,
        n_diffusion_steps: int,
        clean_step_fraction: float = 0.0,
    ) -> None:
        super().__init__()
        _, self.clean_step_fraction = step_fractions(0.0, clean_step_fraction)
        self.model = model
        self.observation_dim = observation_dim
        self.action_dim = action_dim
        self.n_timesteps = n_diffusion_steps
        for name, value in schedule_buffers(n_diffusion_steps).items():
            self.register_buffer(name, value, persistent=False)

    def forward(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return self.model(x, t)

    def loss(
        self,
        x0: torch.Tensor,
        conditions: Conditions,
        values: torch.Tensor,
        generator: torch.Generator,
        shard: tuple[int, int] = (0, 1),
    ) -> torch.Tensor:
        """MSE between ``J(x_t, t)`` and the target values, ``x_t`` drawn by forward noising at uniform t."""
        x_t, t, _ = noisy_training_input(self, x0, conditions, generator, shard)
        return ((self.model(x_t, t) - values) ** 2).mean()
