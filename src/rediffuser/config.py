"""Typed configurations with named presets (``paper``, ``quick``, ``tiny``) per task family.

Each field is documented once, in its ``metadata["help"]``; the command line lists these in ``--help`` and accepts
overrides as ``--set section.field=value`` (e.g. ``--set train.batch_size=64``).
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
from dataclasses import dataclass, field, fields
from typing import Any, Union, get_args, get_origin, get_type_hints

from rediffuser.errors import ConfigError


def doc(default: Any, help: str) -> Any:
    """A dataclass field with a default and its one-line documentation."""
    if isinstance(default, (list, dict, tuple)):
        return field(default_factory=lambda: default, metadata={"help": help})
    return field(default=default, metadata={"help": help})


@dataclass
class ModelConfig:
    """The temporal U-Net denoiser."""

    dim: int = doc(32, "base channel width of the U-Net")
    dim_mults: tuple[int, ...] = doc((1, 2, 4, 8), "width multipliers per resolution level")
    attention: bool = doc(False, "linear attention after each residual pair (HalfCheetah)")
    condition_embedding: bool = doc(
        False,
        "also feed the conditioned first / last states to every residual block, embedded beside the step (not in "
        "Diffuser; KUKA's Diffuser otherwise ignores its first state)",
    )


@dataclass
class DiffusionConfig:
    """The diffusion process and its loss."""

    horizon: int = doc(32, "planning horizon H (divisible by 2^(levels-1))")
    n_diffusion_steps: int = doc(20, "diffusion steps T of the cosine schedule")
    predict_epsilon: bool = doc(False, "predict the noise instead of x0")
    predict_velocity: bool = doc(
        False, "predict v = sqrt(abar) eps - sqrt(1 - abar) x0 (Salimans & Ho, 2022) instead of x0 (not Diffuser's)"
    )
    clip_denoised: bool = doc(False, "clip predicted x0 to [-1, 1] (limits normalizer)")
    action_weight: float = doc(10.0, "loss weight of the first action")
    loss_discount: float = doc(1.0, "per-step discount of the loss weights")
    loss: str = doc("l2", "training loss on the network output: l2 (Diffuser) or l1 (the reference's KUKA model)")
    observation_weight: float = doc(1.0, "loss weight of the observation columns from observation_weight_from on")
    observation_weight_from: int = doc(0, "first observation column weighted observation_weight (KUKA: 7, the blocks)")
    top_step_fraction: float = doc(
        0.0,
        "fraction of training samples whose diffusion step is drawn from the top tenth of the schedule, where only "
        "the conditions tell x_0 (0: uniform, DDPM's)",
    )
    clean_step_fraction: float = doc(
        0.0,
        "fraction of training samples drawn at diffusion step 0, the all-but-clean window where a value model ranks "
        "finished candidates (guide scale 0); 0: uniform, the reference's",
    )


@dataclass
class DataConfig:
    """How windows are cut from the dataset."""

    normalizer: str = doc("gaussian", "per-dimension normalizer: gaussian or limits")
    windows: str = doc(
        "padded",
        "window kind: padded (locomotion), goal (Maze2D: first and last state), ends (KUKA: every window inside "
        "a demonstration, conditioned on its first, last or both states, a third each) or first (the same windows, "
        "conditioned on the first state only, as at test time)",
    )
    max_path_length: int = doc(1000, "episodes longer than this are cut into pieces")
    max_start: int | None = doc(
        None,
        "windows start at most this many rows into an episode (None: at every start; the KUKA quick preset: plans "
        "start at home, as at test time)",
    )
    min_episode_length: int = doc(
        1,
        "episodes (pieces) shorter than this give no windows; the normalizer still sees every step (1: all episodes)",
    )
    maze2d_resegment: bool = doc(False, "Maze2D: end a path where the agent leaves the goal (ignore timeouts)")
    termination_penalty: float = doc(-100.0, "added to the last reward of terminated episodes (value targets)")
    discount: float = doc(0.997, "discount of the value targets")


@dataclass
class TrainConfig:
    """The optimisation loop."""

    steps: int = doc(1_000_000, "optimizer steps")
    batch_size: int = doc(32, "windows per gradient step")
    learning_rate: float = doc(2e-4, "Adam learning rate")
    gradient_accumulation: int = doc(2, "batches accumulated per optimizer step")
    ema_decay: float = doc(0.995, "decay of the exponential moving average of the weights")
    ema_every: int = doc(10, "update the EMA every this many steps")
    ema_start: int = doc(2000, "before this step the EMA is a copy of the weights")
    save_every: int = doc(10_000, "write a checkpoint every this many steps")
    log_every: int = doc(100, "log metrics every this many steps")
    seed: int = doc(0, "seed of the window sampling and the diffusion noise")
    bf16: bool = doc(False, "compute the loss under bfloat16 autocast (faster on CPUs with AMX and on GPUs)")
    compile: bool = doc(False, "torch.compile the network's forward (pays on long runs; about a minute to compile)")


@dataclass
class DiffuserConfig:
    """Everything that defines a Diffuser training run."""

    model: ModelConfig = field(default_factory=ModelConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


@dataclass
class ValueConfig:
    """Everything that defines a value-function training run (trained on noisy trajectories)."""

    model: ModelConfig = field(default_factory=ModelConfig)
    diffusion: DiffusionConfig = field(default_factory=DiffusionConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=lambda: TrainConfig(steps=200_000))


# ------------------------------------------------------------------------------------------ serialisation
def to_dict(config: Any) -> dict[str, Any]:
    """Plain nested dict of a config (tuples become lists)."""
    return dataclasses.asdict(config)


def from_dict(cls: type, payload: dict[str, Any]) -> Any:
    """Rebuild a config of class ``cls`` from :func:`to_dict` output; unknown keys are an error."""
    hints = get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for key, value in payload.items():
        if key not in hints:
            raise ConfigError(f"unknown config field '{key}' for {cls.__name__}")
        kind = hints[key]
        if dataclasses.is_dataclass(kind):
            kwargs[key] = from_dict(kind, value)  # type: ignore[arg-type]
        elif isinstance(value, list):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    return cls(**kwargs)


def field_docs(config_cls: type) -> list[tuple[str, str, str]]:
    """(``section.field``, type, help) for every documented field of a two-level config class."""
    rows = []
    hints = get_type_hints(config_cls)
    for section in fields(config_cls):
        section_cls = hints[section.name]
        section_hints = get_type_hints(section_cls)
        for item in fields(section_cls):
            type_name = getattr(section_hints[item.name], "__name__", str(section_hints[item.name]))
            rows.append((f"{section.name}.{item.name}", type_name, item.metadata.get("help", "")))
    return rows


def _parse_value(text: str, kind: Any, name: str) -> Any:
    if get_origin(kind) in (Union, types.UnionType):  # an optional field: "none" / "null", else its own type
        if text.lower() in ("none", "null"):
            return None
        kind = next(arg for arg in get_args(kind) if arg is not type(None))
    try:
        if kind is bool:
            if text.lower() in ("1", "true", "yes", "on"):
                return True
            if text.lower() in ("0", "false", "no", "off"):
                return False
            raise ValueError(text)
        if kind is float:
            value = float(text)
            if not math.isfinite(value):
                raise ConfigError(f"{name} must be a finite number, got '{text}'")
            return value
        if kind in (int, str):
            return kind(float(text)) if kind is int and re.fullmatch(r"\d+(\.0*)?e\d+", text) else kind(text)
        parts = [part.strip() for part in text.strip("()[] ").split(",") if part.strip()]
        return tuple(int(part) if re.fullmatch(r"-?\d+", part) else float(part) for part in parts)
    except ValueError:
        raise ConfigError(f"cannot read '{text}' as the value of {name}") from None


def apply_overrides(config: Any, overrides: list[str]) -> Any:
    """Return a copy of ``config`` with ``section.field=value`` overrides applied."""
    config = dataclasses.replace(config)
    for override in overrides:
        if "=" not in override:
            raise ConfigError(f"override '{override}' must look like section.field=value, e.g. train.steps=1000")
        path, text = override.split("=", 1)
        parts = path.strip().split(".")
        if len(parts) != 2:
            raise ConfigError(f"override '{override}' must name a section and a field, e.g. train.steps=1000")
        section_name, field_name = parts
        if not hasattr(config, section_name):
            raise ConfigError(f"unknown config section '{section_name}'; see --help for the fields")
        section = dataclasses.replace(getattr(config, section_name))
        hints = get_type_hints(type(section))
        if field_name not in hints:
            raise ConfigError(f"unknown config field '{path}'; see --help for the fields")
        setattr(section, field_name, _parse_value(text.strip(), hints[field_name], path))
        setattr(config, section_name, section)
    return config
