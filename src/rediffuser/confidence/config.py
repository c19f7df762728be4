"""Typed settings of confidence-model training, with presets ``paper``, ``quick``, ``tiny`` and ``reference``.

Override a field on the command line as ``--set section.field=value`` (e.g. ``--set train.epochs=10``).

Where the paper and the reference code differ, the paper is the default and ``reference`` reproduces the code:

| setting | paper | reference code |
|---|---|---|
| distance d of Eq. 6 | squared Euclidean | Euclidean norm |
| batch size | 256 | 512 |
| truncation set | every horizon once per decision (Eq. 8) | full + H/gap copies of random horizons |
| input normalisation | not stated (we standardise per channel) | raw states |
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rediffuser.confidence.decisions import AUGMENTATIONS
from rediffuser.confidence.rnd import DISTANCES, NORMALIZATIONS
from rediffuser.config import doc
from rediffuser.errors import ConfigError

CONFIDENCE_PRESETS = ("paper", "quick", "tiny", "reference")


@dataclass
class RNDModelConfig:
    """The RND networks and the distance between their outputs."""

    output_dim: int = doc(
        0, "output size M; 0 = the paper's for the task (umaze 240, medium 336, large 384, KUKA 510, ...)"
    )
    distance: str = doc("sq_euclidean", "d of Eq. 6-7: sq_euclidean (paper) or euclidean (reference code)")
    normalization: str = doc(
        "standard", "input normalisation: standard (per-channel, fitted on the decisions) or none (raw states)"
    )


@dataclass
class AugmentationConfig:
    """Truncation augmentation of the historical decisions (Sec. 3.3.1)."""

    horizon_gap: int = doc(0, "gap between the horizons of the set; 0 = the task's (Maze2D 32, KUKA 8)")
    min_horizon: int = doc(0, "shortest horizon of the set; 0 = the task's (Maze2D: the gap, KUKA: 96)")
    augmentation: str = doc(
        "paper", "paper (every horizon once per decision, Eq. 8) or code (full + H/gap copies of random horizons)"
    )


@dataclass
class RNDTrainConfig:
    """Fitting the predictor to the target (Eq. 4) with Adam."""

    epochs: int = doc(100, "passes over the augmented decisions")
    batch_size: int = doc(256, "decisions per gradient step (paper 256, reference code 512)")
    learning_rate: float = doc(1e-4, "Adam learning rate")
    seed: int = doc(0, "seed of the network initialisation, the truncation horizons and the batch order")
    ema_decay: float = doc(0.0, "EMA decay of the predictor's weights (0: none, the paper's)")
    save_every_epochs: int = doc(10, "write a resumable checkpoint every this many epochs")
    bf16: bool = doc(False, "compute the loss under bfloat16 autocast (fp32 weights; pays on AMX CPUs and GPUs)")


@dataclass
class ConfidenceConfig:
    """Everything that defines a confidence-model training run."""

    model: RNDModelConfig = field(default_factory=RNDModelConfig)
    data: AugmentationConfig = field(default_factory=AugmentationConfig)
    train: RNDTrainConfig = field(default_factory=RNDTrainConfig)


def confidence_preset(preset: str) -> ConfidenceConfig:
    """The named settings: ``paper``; ``quick`` (20 epochs); ``tiny`` (tests: gap 4, M 32, 3 epochs of 64);
    ``reference`` (the reference code's distance, batch, truncation set and raw inputs)."""
    if preset == "paper":
        return ConfidenceConfig()
    if preset == "quick":
        return ConfidenceConfig(train=RNDTrainConfig(epochs=20))
    if preset == "tiny":
        return ConfidenceConfig(
            model=RNDModelConfig(output_dim=32),
            data=AugmentationConfig(horizon_gap=4),
            train=RNDTrainConfig(epochs=3, batch_size=64),
        )
    if preset == "reference":
        return ConfidenceConfig(
            model=RNDModelConfig(distance="euclidean", normalization="none"),
            data=AugmentationConfig(augmentation="code"),
            train=RNDTrainConfig(batch_size=512),
        )
    raise ConfigError(f"unknown preset '{preset}'; choose one of {', '.join(CONFIDENCE_PRESETS)}")


def check_confidence_config(config: ConfidenceConfig) -> None:
    """Raise a one-line :class:`ConfigError` for any setting that cannot work."""
    choices = {
        "model.distance": (config.model.distance, DISTANCES),
        "model.normalization": (config.model.normalization, NORMALIZATIONS),
        "data.augmentation": (config.data.augmentation, AUGMENTATIONS),
    }
    for name, (value, allowed) in choices.items():
        if value not in allowed:
            raise ConfigError(f"{name} must be one of {', '.join(allowed)}, got '{value}'")
    if not 0.0 <= config.train.ema_decay < 1.0:
        raise ConfigError(f"train.ema_decay must be in [0, 1), got {config.train.ema_decay}")
    if config.data.horizon_gap < 0:
        raise ConfigError(f"data.horizon_gap must be 0 (the task's) or positive, got {config.data.horizon_gap}")
    if config.data.min_horizon < 0:
        raise ConfigError(f"data.min_horizon must be 0 (the task's) or positive, got {config.data.min_horizon}")
    for name in ("epochs", "batch_size", "save_every_epochs"):
        if getattr(config.train, name) < 1:
            raise ConfigError(f"train.{name} must be at least 1, got {getattr(config.train, name)}")
    if config.train.learning_rate <= 0:
        raise ConfigError(f"train.learning_rate must be positive, got {config.train.learning_rate}")
    if config.model.output_dim < 0:
        raise ConfigError(f"model.output_dim must be 0 (the paper's) or positive, got {config.model.output_dim}")
