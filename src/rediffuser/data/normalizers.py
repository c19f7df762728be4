"""Per-dimension normalizers, fitted on real steps only (never on padding).

Diffuser normalizes every trajectory column before diffusion: Gaussian ``(x - mean) / std`` for locomotion and
limits ``[min, max] -> [-1, 1]`` for Maze2D (where x0 is then clipped to [-1, 1] during sampling).
Normalizers serialise to plain JSON so that checkpoints carry them without pickling.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from rediffuser.errors import CheckpointError, ConfigError

ArrayLike = np.ndarray | torch.Tensor

_EPS = 1e-6


@dataclass(frozen=True)
class Normalizer:
    """Affine per-dimension map ``normalize(x) = (x - shift) / scale`` and its inverse."""

    kind: ClassVar[str] = "identity"
    shift: np.ndarray
    scale: np.ndarray

    def normalize(self, x: ArrayLike) -> ArrayLike:
        shift, scale = self._like(x)
        return (x - shift) / scale

    def unnormalize(self, x: ArrayLike) -> ArrayLike:
        shift, scale = self._like(x)
        return x * scale + shift

    def _like(self, x: ArrayLike) -> tuple[Any, Any]:
        if isinstance(x, torch.Tensor):
            return (
                torch.as_tensor(self.shift, dtype=x.dtype, device=x.device),
                torch.as_tensor(self.scale, dtype=x.dtype, device=x.device),
            )
        return self.shift.astype(np.float32), self.scale.astype(np.float32)

    @property
    def dim(self) -> int:
        return int(self.shift.shape[0])

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "shift": self.shift.tolist(), "scale": self.scale.tolist()}

    def select(self, columns: slice | np.ndarray) -> Normalizer:
        """The normalizer of a subset of the columns (e.g. only the observation part of a trajectory)."""
        return type(self)(shift=self.shift[columns], scale=self.scale[columns])

    def __eq__(self, other: object) -> bool:
        return (
            isinstance(other, Normalizer)
            and self.kind == other.kind
            and np.array_equal(self.shift, other.shift)
            and np.array_equal(self.scale, other.scale)
        )

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, eq=False)
class GaussianNormalizer(Normalizer):
    """``(x - mean) / std`` per dimension (locomotion)."""

    kind: ClassVar[str] = "gaussian"

    @classmethod
    def fit(cls, x: np.ndarray) -> GaussianNormalizer:
        x = _check_fit_input(x)
        return cls(shift=x.mean(axis=0).astype(np.float64), scale=(x.std(axis=0) + _EPS).astype(np.float64))


@dataclass(frozen=True, eq=False)
class LimitsNormalizer(Normalizer):
    """``[min, max] -> [-1, 1]`` per dimension (Maze2D): shift = (max + min) / 2, scale = (max - min) / 2."""

    kind: ClassVar[str] = "limits"

    @classmethod
    def fit(cls, x: np.ndarray) -> LimitsNormalizer:
        x = _check_fit_input(x)
        low, high = x.min(axis=0).astype(np.float64), x.max(axis=0).astype(np.float64)
        return cls(shift=(high + low) / 2.0, scale=np.maximum((high - low) / 2.0, _EPS))


NORMALIZERS: dict[str, type[Normalizer]] = {"gaussian": GaussianNormalizer, "limits": LimitsNormalizer}


def _check_fit_input(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] == 0:
        raise ConfigError(f"a normalizer is fitted on a non-empty (N, dim) array, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise ConfigError("cannot fit a normalizer on data with NaN or infinite values; clean the dataset")
    return x


def fit_normalizer(kind: str, x: np.ndarray) -> Normalizer:
    """Fit the normalizer called ``kind`` ('gaussian' or 'limits') on the real steps ``x``."""
    if kind not in NORMALIZERS:
        raise ConfigError(f"unknown normalizer '{kind}'; choose one of {sorted(NORMALIZERS)}")
    return NORMALIZERS[kind].fit(x)  # type: ignore[attr-defined]


def normalizer_from_dict(payload: dict[str, Any]) -> Normalizer:
    """Rebuild a normalizer written by :meth:`Normalizer.to_dict`."""
    try:
        cls = NORMALIZERS[payload["kind"]]
        return cls(shift=np.asarray(payload["shift"], np.float64), scale=np.asarray(payload["scale"], np.float64))
    except (KeyError, TypeError, ValueError) as error:
        raise CheckpointError(f"the stored normalizer is unreadable ({error}); re-train or re-save it") from None
