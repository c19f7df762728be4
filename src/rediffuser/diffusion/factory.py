"""Build the diffusion and value models described by a configuration."""

from __future__ import annotations

from rediffuser.config import DiffuserConfig, ValueConfig
from rediffuser.diffusion.gaussian import GaussianDiffusion, ValueDiffusion
from rediffuser.diffusion.networks import TemporalUnet, ValueNetwork, check_horizon


def build_diffusion(config: DiffuserConfig, observation_dim: int, action_dim: int) -> GaussianDiffusion:
    """A :class:`GaussianDiffusion` with a temporal U-Net, as ``config`` says (horizon checked up front)."""
    check_horizon(config.diffusion.horizon, config.model.dim_mults)
    network = TemporalUnet(
        observation_dim + action_dim,
        config.model.dim,
        config.model.dim_mults,
        config.model.attention,
        condition_dim=2 * (observation_dim + 1) if config.model.condition_embedding else 0,
    )
    return GaussianDiffusion(
        network,
        horizon=config.diffusion.horizon,
        observation_dim=observation_dim,
        action_dim=action_dim,
        n_diffusion_steps=config.diffusion.n_diffusion_steps,
        predict_epsilon=config.diffusion.predict_epsilon,
        predict_velocity=config.diffusion.predict_velocity,
        clip_denoised=config.diffusion.clip_denoised,
        action_weight=config.diffusion.action_weight,
        loss_discount=config.diffusion.loss_discount,
        loss=config.diffusion.loss,
        observation_weight=config.diffusion.observation_weight,
        observation_weight_from=config.diffusion.observation_weight_from,
        top_step_fraction=config.diffusion.top_step_fraction,
        clean_step_fraction=config.diffusion.clean_step_fraction,
    )


def build_value(config: ValueConfig, observation_dim: int, action_dim: int) -> ValueDiffusion:
    """A :class:`ValueDiffusion` over trajectories of the configured horizon."""
    network = ValueNetwork(
        observation_dim + action_dim, config.diffusion.horizon, config.model.dim, config.model.dim_mults
    )
    return ValueDiffusion(
        network,
        observation_dim,
        action_dim,
        config.diffusion.n_diffusion_steps,
        clean_step_fraction=config.diffusion.clean_step_fraction,
    )
