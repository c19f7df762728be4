"""The confidence function: Random Network Distillation over decisions (ReDiffuser Sec. 3.2, Eq. 4, 6, 7).

Two randomly initialised networks map a decision ``tau`` (a ``[L, C]`` array, time-major) to an M-dimensional
vector: a frozen *target* ``f`` and a trained *predictor* ``f_hat``. The predictor is fitted to the target on the
historical decisions D_tau (Eq. 4); the confidence of a new decision is

    c(tau) = -d(f_hat(tau), f(tau)) <= 0                                            (Eq. 7)

with ``d`` the squared Euclidean distance (Eq. 6, the paper's default, ``distance="sq_euclidean"``) or the
Euclidean norm (the reference code's ``nn.PairwiseDistance``, ``distance="euclidean"``). Near 0: like the
historical decisions; very negative: out of distribution.

Architectures (:data:`ARCHITECTURES`): 1-D convolutions over time (LeakyReLU after each), optionally an adaptive
average pool, flattened; the target adds ``Linear(F -> M)``, the predictor the same backbone (independently
initialised) plus ``Linear(F -> hidden) -> ReLU -> Linear(hidden -> M) -> ReLU -> Linear(M -> M)``. HalfCheetah
(horizon 4) uses fully connected layers on the flattened decision instead of convolutions. Every weight is
orthogonal with gain sqrt(2), every bias zero.

Input normalisation: ``standard`` subtracts a per-channel mean and divides by a per-channel standard deviation,
both fitted on the training decisions (in the RND layout) and stored with the model; ``none`` feeds the raw
environment units (the reference code). The paper does not say.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from rediffuser.confidence.identity import require_same_diffuser
from rediffuser.errors import CheckpointError, ConfigError
from rediffuser.tasks import get_task
from rediffuser.training.checkpoint import load_checkpoint, save_checkpoint

Distance = Literal["sq_euclidean", "euclidean"]
DISTANCES = ("sq_euclidean", "euclidean")
NORMALIZATIONS = ("standard", "none")
CHECKPOINT_KIND = "confidence"


@dataclass(frozen=True)
class RNDArchitecture:
    """The layers of one task's RND networks.

    Args:
        name: the architecture's name.
        convs: ``(out_channels, kernel, stride)`` of each 1-D convolution over time.
        pool: adaptive average pool length after the convolutions (``None``: flatten the convolution output).
        mlp: widths of fully connected backbone layers on the flattened decision (used instead of convolutions).
        predictor_hidden: width of the predictor's first extra layer (``None``: M).
    """

    name: str
    convs: tuple[tuple[int, int, int], ...] = ()
    pool: int | None = None
    mlp: tuple[int, ...] = ()
    predictor_hidden: int | None = None

    def conv_length(self, length: int) -> int:
        """The time length after the convolutions for an input of ``length`` (< 1: too short)."""
        for _, kernel, stride in self.convs:
            length = (length - kernel) // stride + 1 if length >= kernel else 0
        return length

    @property
    def min_length(self) -> int:
        """The shortest input the convolutions accept."""
        length = 1
        while self.convs and self.conv_length(length) < 1:
            length += 1
        return length


ARCHITECTURES = {
    # Maze2D, 4 x H: flatten 256 x 7 = 1792; predictor 1792 -> 896 -> M -> M.
    "maze2d": RNDArchitecture("maze2d", ((64, 4, 4), (128, 4, 2), (256, 3, 2)), pool=7, predictor_hidden=896),
    # Hopper, 11 x 32: flatten 176 x 5 = 880; predictor 880 -> 440 -> M -> M.
    "hopper": RNDArchitecture("hopper", ((88, 4, 2), (176, 3, 2), (176, 3, 1)), predictor_hidden=440),
    # Walker2d, 17 x 32: flatten 272 x 5 = 1360; predictor 1360 -> 680 -> M -> M.
    "walker2d": RNDArchitecture("walker2d", ((136, 4, 2), (272, 3, 2), (272, 3, 1)), predictor_hidden=680),
    # HalfCheetah, 4 x 17 flattened: 68 -> 800 -> 800 -> 800; predictor 800 -> 400 -> M -> M.
    "halfcheetah": RNDArchitecture("halfcheetah", mlp=(800, 800, 800), predictor_hidden=400),
    # KUKA, 39 x H: flatten 1248 (pool 1); predictor 1248 -> M -> M -> M.
    "kuka": RNDArchitecture("kuka", ((312, 8, 4), (624, 3, 2), (1248, 3, 2), (1248, 2, 1)), pool=1),
}


def architecture_of(task: str) -> RNDArchitecture:
    """The RND architecture of a task (named by its :class:`~rediffuser.tasks.ConfidenceSpec`)."""
    name = get_task(task).confidence.architecture
    if name not in ARCHITECTURES:
        raise ConfigError(f"task '{task}' names the RND architecture '{name}'; known: {', '.join(ARCHITECTURES)}")
    return ARCHITECTURES[name]


def default_output_dim(task: str) -> int:
    """The paper's M for ``task`` (Appendix: 240 umaze, 336 medium, 384 large, 510 KUKA, 150 / 250 / 30 ...)."""
    return get_task(task).confidence.output_dim


def _backbone(arch: RNDArchitecture, channels: int, length: int) -> tuple[nn.Sequential, int]:
    """The shared feature extractor and its output width for inputs ``[B, channels, length]``."""
    layers: list[nn.Module] = []
    if arch.mlp:
        layers.append(nn.Flatten())
        width = channels * length
        for size in arch.mlp:
            layers += [nn.Linear(width, size), nn.ReLU()]
            width = size
        return nn.Sequential(*layers), width
    width = channels
    for out_channels, kernel, stride in arch.convs:
        layers += [nn.Conv1d(width, out_channels, kernel, stride), nn.LeakyReLU()]
        width = out_channels
    if arch.pool is not None:
        layers.append(nn.AdaptiveAvgPool1d(arch.pool))
    layers.append(nn.Flatten())
    return nn.Sequential(*layers), width * (arch.pool or arch.conv_length(length))


def build_rnd_networks(
    arch: RNDArchitecture, channels: int, length: int, output_dim: int, generator: torch.Generator
) -> tuple[nn.Sequential, nn.Sequential]:
    """The frozen target ``f`` and the trainable predictor ``f_hat`` (orthogonal init, gain sqrt 2, zero bias)."""
    target_backbone, width = _backbone(arch, channels, length)
    target = nn.Sequential(target_backbone, nn.Linear(width, output_dim))
    hidden = arch.predictor_hidden or output_dim
    predictor_backbone, _ = _backbone(arch, channels, length)
    predictor = nn.Sequential(
        predictor_backbone,
        nn.Linear(width, hidden),
        nn.ReLU(),
        nn.Linear(hidden, output_dim),
        nn.ReLU(),
        nn.Linear(output_dim, output_dim),
    )
    for network in (target, predictor):
        for module in network.modules():
            if isinstance(module, (nn.Conv1d, nn.Linear)):
                nn.init.orthogonal_(module.weight, math.sqrt(2.0), generator=generator)
                nn.init.zeros_(module.bias)
    target.requires_grad_(False)
    return target, predictor


def rnd_distance(predicted: torch.Tensor, target: torch.Tensor, kind: Distance) -> torch.Tensor:
    """``d(y_hat, y)`` per row: squared Euclidean (Eq. 6, paper) or the Euclidean norm (reference code)."""
    difference = predicted - target
    if kind == "sq_euclidean":
        return difference.pow(2).sum(dim=-1)
    if kind == "euclidean":
        return difference.norm(dim=-1)
    raise ConfigError(f"unknown distance '{kind}'; choose one of {', '.join(DISTANCES)}")


class ConfidenceModel(nn.Module):
    """RND confidence function ``c(tau) = -d(f_hat(tau), f(tau))`` over decisions ``[L, C]`` (Eq. 7).

    Decisions are given time-major, ``[B, L, C]``, already in the task's layout (for Maze2D:
    :func:`rediffuser.confidence.decisions.decision_inputs`, target first, padded to ``L = H``). Inputs shorter
    than the convolutions accept (32 steps for Maze2D) are stretched by repeating every step
    ``ceil(min_length / L)`` times, so short test horizons work with the paper's layers.

    Args:
        task: the task's name (picks the architecture and the default M).
        channels: C, the state size (the task's observation size).
        length: L, the decision length (the Diffuser's horizon H).
        output_dim: M (0: the paper's size for the task).
        distance: ``sq_euclidean`` (paper) or ``euclidean`` (reference code).
        normalization: ``standard`` (per-channel statistics set by :meth:`fit_normalization`) or ``none``.
        generator: initialises the networks.
        source: the identity of the Diffuser whose decisions train it.
        info: free-form facts stored with the checkpoint (training set, horizon gap, ...).
    """

    def __init__(
        self,
        task: str,
        channels: int,
        length: int,
        output_dim: int = 0,
        distance: Distance = "sq_euclidean",
        normalization: str = "standard",
        generator: torch.Generator | None = None,
        source: dict[str, Any] | None = None,
        info: dict[str, Any] | None = None,
    ) -> None:
        super().__init__()
        if distance not in DISTANCES:
            raise ConfigError(f"unknown distance '{distance}'; choose one of {', '.join(DISTANCES)}")
        if normalization not in NORMALIZATIONS:
            raise ConfigError(f"unknown normalization '{normalization}'; choose one of {', '.join(NORMALIZATIONS)}")
        if output_dim < 0 or channels < 1 or length < 1:
            raise ConfigError(f"invalid confidence model size: M {output_dim}, channels {channels}, length {length}")
        self.task = task
        self.arch = architecture_of(task)
        self.channels = channels
        self.length = length
        self.output_dim = output_dim or default_output_dim(task)
        self.distance_kind: Distance = distance
        self.normalization = normalization
        self.source = dict(source or {})
        self.info = dict(info or {})
        self.stretch = math.ceil(self.arch.min_length / length) if length < self.arch.min_length else 1
        self.register_buffer("mean", torch.zeros(channels))
        self.register_buffer("std", torch.ones(channels))
        generator = generator if generator is not None else torch.Generator().manual_seed(0)
        self.target, self.predictor = build_rnd_networks(
            self.arch, channels, length * self.stretch, self.output_dim, generator
        )

    @property
    def device(self) -> torch.device:
        return self.mean.device

    def fit_normalization(self, decisions: np.ndarray) -> None:
        """With ``standard`` normalisation, store the per-channel mean and standard deviation (at least 1e-6) of
        ``decisions`` ``[B, L, C]`` (the training decisions, in the input layout); with ``none``, do nothing."""
        if self.normalization == "none":
            return
        flat = np.asarray(decisions, np.float64).reshape(-1, self.channels)
        self.mean.copy_(torch.as_tensor(flat.mean(axis=0), dtype=torch.float32))
        self.std.copy_(torch.as_tensor(np.maximum(flat.std(axis=0), 1e-6), dtype=torch.float32))

    def _prepare(self, decisions: torch.Tensor) -> torch.Tensor:
        if decisions.ndim != 3 or tuple(decisions.shape[1:]) != (self.length, self.channels):
            raise ConfigError(
                f"the confidence model scores decisions [B, {self.length}, {self.channels}], "
                f"got {tuple(decisions.shape)}"
            )
        x = ((decisions.to(self.device, torch.float32) - self.mean) / self.std).transpose(1, 2)
        return x.repeat_interleave(self.stretch, dim=2) if self.stretch > 1 else x

    def forward(self, decisions: torch.Tensor) -> torch.Tensor:
        """The RND distance ``d(f_hat(tau), f(tau))`` per decision, ``[B]`` (differentiable in the predictor)."""
        x = self._prepare(decisions)
        return rnd_distance(self.predictor(x), self.target(x), self.distance_kind)

    @torch.no_grad()
    def distance(self, decisions: np.ndarray | torch.Tensor, batch_size: int = 4096) -> np.ndarray:
        """The RND distance of each decision ``[B, L, C]``, as float64 numpy ``[B]`` (in chunks of ``batch_size``)."""
        if isinstance(decisions, np.ndarray):
            decisions = torch.from_numpy(np.ascontiguousarray(decisions))
        if len(decisions) == 0:
            return np.zeros(0)
        chunks = [self(decisions[i : i + batch_size]).double().cpu() for i in range(0, len(decisions), batch_size)]
        return torch.cat(chunks).numpy()

    def score(self, decisions: np.ndarray | torch.Tensor) -> np.ndarray:
        """The confidence ``c(tau) = -d(f_hat(tau), f(tau)) <= 0`` of each decision ``[B, L, C]`` (Eq. 7)."""
        return -self.distance(decisions)

    def describe(self) -> dict[str, Any]:
        """The model's settings, for result files."""
        return {
            "task": self.task,
            "architecture": self.arch.name,
            "output_dim": self.output_dim,
            "distance": self.distance_kind,
            "normalization": self.normalization,
            "length": self.length,
            "source": self.source,
        }

    # ------------------------------------------------------------------------------------------ checkpoint
    def meta(self) -> dict[str, Any]:
        """What a checkpoint records besides the weights (enough to rebuild the model)."""
        return {
            "kind": CHECKPOINT_KIND,
            "task": self.task,
            "architecture": self.arch.name,
            "output_dim": self.output_dim,
            "distance": self.distance_kind,
            "input": {"channels": self.channels, "length": self.length, "stretch": self.stretch},
            "normalization": {
                "kind": self.normalization,
                "mean": self.mean.cpu().tolist(),
                "std": self.std.cpu().tolist(),
            },
            "source": self.source,
            "info": self.info,
        }

    def save(self, folder: str | os.PathLike[str], extra_meta: dict[str, Any] | None = None) -> Path:
        """Write a self-describing checkpoint (kind ``confidence``): weights in safetensors, the rest in JSON."""
        weights = {f"rnd.{key}": value for key, value in self.state_dict().items()}
        return save_checkpoint(folder, weights, {**self.meta(), **(extra_meta or {})})


def load_confidence_model(
    path: str | os.PathLike[str],
    device: torch.device | str = "cpu",
    task: str | None = None,
    source: dict[str, Any] | None = None,
) -> ConfidenceModel:
    """Load a confidence checkpoint (never unpickling).

    Args:
        path: the checkpoint folder or a run folder that holds ``checkpoint/``.
        device: where to put the model.
        task: refuse a model trained for another task.
        source: the identity of the Diffuser it will score (:func:`diffuser_identity`); refuse a model trained on
            another Diffuser's decisions.

    Raises:
        CheckpointError: not a confidence checkpoint, another task or Diffuser, or weights that do not fit.
    """
    checkpoint = load_checkpoint(path)
    meta = checkpoint.meta
    if checkpoint.kind != CHECKPOINT_KIND:
        raise CheckpointError(
            f"{checkpoint.path} is a '{checkpoint.kind}' checkpoint, but a confidence model is needed; train one "
            "with 'rediffuser train confidence'"
        )
    if task is not None and meta.get("task") != task:
        raise CheckpointError(
            f"the confidence model {checkpoint.path} was trained for '{meta.get('task')}', not for '{task}'; "
            "train one on this task's decisions"
        )
    if source is not None:
        require_same_diffuser(meta.get("source", {}), source, f"the confidence model {checkpoint.path}")
    try:
        model = ConfidenceModel(
            meta["task"],
            int(meta["input"]["channels"]),
            int(meta["input"]["length"]),
            int(meta["output_dim"]),
            meta["distance"],
            meta["normalization"]["kind"],
            source=meta.get("source"),
            info=meta.get("info"),
        )
        prefix = "ema" if any(key.startswith("ema.") for key in checkpoint.weights) else "rnd"  # rnd: before 0.3
        model.load_state_dict(checkpoint.state_dict(prefix))
    except (KeyError, TypeError, RuntimeError) as error:
        raise CheckpointError(
            f"{checkpoint.path} does not describe a loadable confidence model ({str(error).splitlines()[0]}); "
            "the checkpoint is corrupt or from an incompatible version"
        ) from None
    return model.to(device).eval()
