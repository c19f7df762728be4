"""Reading and writing offline datasets in D4RL's HDF5 layout.

Layout: top-level arrays of length N, ``observations`` (N, obs_dim), ``actions`` (N, act_dim), ``rewards`` (N,)
(files with (N, 1) are squeezed), ``terminals`` (N,) and ``timeouts`` (N,) booleans, optionally
``next_observations`` (N, obs_dim) and a group ``infos/*`` of (N, ...) arrays. Float64 files are accepted and
converted to float32. Extra groups such as ``metadata/*`` are ignored, so a user's real
``~/.d4rl/datasets/hopper_medium-v2.hdf5`` loads unchanged.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from rediffuser._io import atomic_path
from rediffuser.errors import DatasetError

REQUIRED_KEYS: tuple[str, ...] = ("observations", "actions", "rewards", "terminals", "timeouts")


@dataclass
class OfflineDataset:
    """Transitions of one offline dataset, all arrays of length N (step-aligned)."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    next_observations: np.ndarray | None = None
    infos: dict[str, np.ndarray] = field(default_factory=dict)
    attrs: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        validate_arrays(self)

    def __len__(self) -> int:
        return int(self.observations.shape[0])

    @property
    def observation_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def action_dim(self) -> int:
        return int(self.actions.shape[1])

    def fingerprint(self) -> str:
        """A short content hash of the arrays a model learns from (observations, actions, rewards, flags).

        Checkpoints store it, so a model used with other data than it was trained on can be refused.
        """
        digest = hashlib.sha256()
        for name in ("observations", "actions", "rewards", "terminals", "timeouts"):
            array = np.ascontiguousarray(getattr(self, name))
            digest.update(name.encode())
            digest.update(str(array.shape).encode())
            digest.update(array.tobytes())
        return digest.hexdigest()[:16]


def validate_arrays(data: OfflineDataset) -> None:
    """Check shapes, dtypes and finiteness; raise :class:`DatasetError` naming the first problem."""
    n = data.observations.shape[0] if data.observations.ndim else 0
    if data.observations.ndim != 2 or n == 0:
        raise DatasetError(
            f"observations must be a non-empty (N, obs_dim) array, got shape {data.observations.shape}; "
            "regenerate or re-download the dataset"
        )
    if data.actions.ndim != 2:
        raise DatasetError(f"actions must be (N, act_dim), got shape {data.actions.shape}")
    for name in ("actions", "rewards", "terminals", "timeouts"):
        array = getattr(data, name)
        if array.shape[0] != n:
            raise DatasetError(
                f"'{name}' has {array.shape[0]} rows but observations have {n}: the file is inconsistent "
                "or truncated; regenerate it"
            )
    if data.rewards.ndim != 1 or data.terminals.ndim != 1 or data.timeouts.ndim != 1:
        raise DatasetError("rewards, terminals and timeouts must be one value per step (shape (N,))")
    if data.next_observations is not None and data.next_observations.shape != data.observations.shape:
        raise DatasetError(
            f"next_observations shape {data.next_observations.shape} differs from observations "
            f"{data.observations.shape}"
        )
    for name in ("observations", "actions", "rewards"):
        array = getattr(data, name)
        if not np.isfinite(array).all():
            bad = int(np.count_nonzero(~np.isfinite(array)))
            raise DatasetError(f"'{name}' contains {bad} NaN or infinite values; clean the dataset or regenerate it")


def _read_numeric(handle: h5py.File, key: str, path: Path, dtype: type = np.float32) -> np.ndarray:
    """Read ``key`` and convert it to ``dtype``; text, object or compound arrays are a one-line error."""
    array = np.asarray(_read_array(handle, key, path))
    if array.dtype.kind not in "biuf":
        raise DatasetError(
            f"'{key}' in {path} holds {array.dtype} values, not numbers; the file is not a usable dataset"
        )
    return array.astype(dtype, copy=False)


def _read_array(handle: h5py.File, key: str, path: Path) -> np.ndarray:
    try:
        return handle[key][()]
    except (OSError, KeyError, ValueError) as error:
        raise DatasetError(
            f"cannot read '{key}' from {path}: {error}; the file is corrupt or truncated, regenerate it"
        ) from None


def load_d4rl(path: str | os.PathLike[str]) -> OfflineDataset:
    """Load a D4RL-layout HDF5 file (Eq.-free: plain I/O); raise :class:`DatasetError` on any problem."""
    path = Path(path).expanduser()
    if not path.exists():
        raise DatasetError(f"dataset file not found: {path}; check the path or generate it (rediffuser data generate)")
    if not h5py.is_hdf5(path):
        raise DatasetError(f"{path} is not an HDF5 file (corrupt or wrong format); regenerate or re-download it")
    try:
        handle = h5py.File(path, "r")
    except OSError as error:
        raise DatasetError(f"cannot open {path} as HDF5 ({error}); the file is corrupt, regenerate it") from None
    with handle:
        missing = [key for key in REQUIRED_KEYS if key not in handle]
        if missing:
            raise DatasetError(
                f"{path} lacks the required keys {missing} (has {sorted(handle.keys())}); "
                "it is not a D4RL-layout dataset"
            )
        rewards = _read_numeric(handle, "rewards", path)
        if rewards.ndim == 2 and rewards.shape[1] == 1:
            rewards = rewards[:, 0]
        next_observations = None
        if "next_observations" in handle:
            next_observations = _read_numeric(handle, "next_observations", path)
        infos: dict[str, np.ndarray] = {}
        if "infos" in handle and isinstance(handle["infos"], h5py.Group):
            for key, item in handle["infos"].items():
                if isinstance(item, h5py.Dataset):
                    infos[key] = _read_array(handle, f"infos/{key}", path)
        attrs = {key: _plain(value) for key, value in handle.attrs.items()}
        return OfflineDataset(
            observations=_read_numeric(handle, "observations", path),
            actions=_read_numeric(handle, "actions", path),
            rewards=rewards,
            terminals=_read_numeric(handle, "terminals", path, bool),
            timeouts=_read_numeric(handle, "timeouts", path, bool),
            next_observations=next_observations,
            infos=infos,
            attrs=attrs,
        )


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def save_d4rl(path: str | os.PathLike[str], data: OfflineDataset, compression: str | None = "gzip") -> Path:
    """Write ``data`` in D4RL layout atomically (temporary file, then rename) and return the path."""
    path = Path(path).expanduser()
    try:
        with atomic_path(path, suffix=".hdf5") as tmp, h5py.File(tmp, "w") as handle:

            def put(key: str, array: np.ndarray) -> None:
                handle.create_dataset(key, data=array, compression=compression)

            put("observations", data.observations)
            put("actions", data.actions)
            put("rewards", data.rewards)
            put("terminals", data.terminals.astype(bool))
            put("timeouts", data.timeouts.astype(bool))
            if data.next_observations is not None:
                put("next_observations", data.next_observations)
            for key, array in data.infos.items():
                put(f"infos/{key}", array)
            for key, value in data.attrs.items():
                handle.attrs[key] = value
    except OSError as error:
        reason = error.strerror or str(error)
        raise DatasetError(f"cannot write {path}: {reason}; choose a writable --out") from None
    return path
