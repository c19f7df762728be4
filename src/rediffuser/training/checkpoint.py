"""Self-describing checkpoints: weights in safetensors, everything else in JSON. Loading never unpickles.

A checkpoint is a folder::

    checkpoint/
      weights.safetensors   model.* (raw weights) and ema.* (the weights planning uses)
      meta.json             kind, config, normalizer, dataset (name, fingerprint, dims), version, git commit, step
      trainer.safetensors   optimizer moments and the torch generator state (for exact resume)
      trainer.json          step, optimizer hyper-parameters, the numpy generator state

The folder is written under a temporary name and renamed into place, so a reader never sees half of it.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from rediffuser import __version__
from rediffuser._io import current_umask, write_json_atomic
from rediffuser.data.normalizers import Normalizer, normalizer_from_dict
from rediffuser.errors import CheckpointError

FORMAT = "rediffuser-checkpoint"
FORMAT_VERSION = 1
CHECKPOINT_DIR = "checkpoint"
WEIGHTS_FILE = "weights.safetensors"


def git_commit() -> str | None:
    """The commit of the source tree the package runs from, when it is a git checkout."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


@dataclass
class Checkpoint:
    """A loaded checkpoint: its metadata and tensors (``weights``; ``trainer`` only when present)."""

    path: Path
    meta: dict[str, Any]
    weights: dict[str, torch.Tensor]
    trainer_tensors: dict[str, torch.Tensor] | None = None
    trainer_state: dict[str, Any] | None = None

    @property
    def kind(self) -> str:
        return str(self.meta["kind"])

    @property
    def normalizer(self) -> Normalizer:
        return normalizer_from_dict(self.meta["normalizer"])

    def state_dict(self, prefix: str = "ema") -> dict[str, torch.Tensor]:
        """The weights stored under ``prefix.`` (``ema`` for planning, ``model`` for the raw weights)."""
        marker = prefix + "."
        state = {key[len(marker) :]: value for key, value in self.weights.items() if key.startswith(marker)}
        if not state:
            raise CheckpointError(f"{self.path} holds no '{prefix}' weights; it is incomplete, re-train or re-export")
        return state


def save_checkpoint(
    folder: str | os.PathLike[str],
    weights: dict[str, torch.Tensor],
    meta: dict[str, Any],
    trainer_tensors: dict[str, torch.Tensor] | None = None,
    trainer_state: dict[str, Any] | None = None,
) -> Path:
    """Write a checkpoint folder atomically (temporary folder, then rename over the old one)."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "version": __version__,
        "git_commit": git_commit(),
        **meta,
    }
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".tmp", dir=folder.parent))
    try:
        save_file({k: v.detach().contiguous().cpu() for k, v in weights.items()}, str(tmp / WEIGHTS_FILE))
        write_json_atomic(tmp / "meta.json", meta)
        if trainer_tensors is not None:
            save_file({k: v.contiguous().cpu() for k, v in trainer_tensors.items()}, str(tmp / "trainer.safetensors"))
            write_json_atomic(tmp / "trainer.json", trainer_state or {})
        mask = current_umask()
        for item in tmp.iterdir():
            os.chmod(item, 0o666 & ~mask)
        os.chmod(tmp, 0o777 & ~mask)
        old = folder.with_name(f".{folder.name}.old")
        if folder.exists():
            shutil.rmtree(old, ignore_errors=True)
            os.replace(folder, old)
        os.replace(tmp, folder)
        shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


SHIPPED_PREFIX = "shipped:"


def resolve_checkpoint_dir(path: str | os.PathLike[str]) -> Path:
    """Accept a checkpoint folder, a run folder that contains ``checkpoint/``, or ``shipped:NAME`` (a checkpoint
    that ships in the package, :data:`rediffuser.assets.SHIPPED`)."""
    if str(path).startswith(SHIPPED_PREFIX):
        from rediffuser.assets import shipped_checkpoint

        return shipped_checkpoint(str(path)[len(SHIPPED_PREFIX) :])
    path = Path(path).expanduser()
    if (path / "meta.json").exists():
        return path
    if (path / CHECKPOINT_DIR / "meta.json").exists():
        return path / CHECKPOINT_DIR
    interrupted = path.with_name(f".{path.name}.old")
    if (interrupted / "meta.json").exists():
        return interrupted
    if (path / f".{CHECKPOINT_DIR}.old" / "meta.json").exists():
        return path / f".{CHECKPOINT_DIR}.old"
    raise CheckpointError(f"no checkpoint at {path} (no meta.json); pass a run folder written by 'rediffuser train'")


def weights_digest(path: str | os.PathLike[str]) -> str:
    """SHA-256 of a checkpoint's weights file (a run folder, a checkpoint folder or ``shipped:NAME``): what results
    computed with the checkpoint record to name it."""
    return hashlib.sha256((resolve_checkpoint_dir(path) / WEIGHTS_FILE).read_bytes()).hexdigest()


def load_checkpoint(path: str | os.PathLike[str], with_trainer: bool = False) -> Checkpoint:
    """Read a checkpoint folder without executing code; raise :class:`CheckpointError` on any problem."""
    folder = resolve_checkpoint_dir(path)
    try:
        meta = json.loads((folder / "meta.json").read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise CheckpointError(
            f"{folder / 'meta.json'} is unreadable ({error}); the checkpoint is corrupt: re-train or copy it again"
        ) from None
    validate_meta(meta, folder)
    weights = _load_tensors(folder / WEIGHTS_FILE)
    checkpoint = Checkpoint(path=folder, meta=meta, weights=weights)
    if with_trainer and (folder / "trainer.safetensors").exists():
        checkpoint.trainer_tensors = _load_tensors(folder / "trainer.safetensors")
        try:
            checkpoint.trainer_state = json.loads((folder / "trainer.json").read_text())
            _require(checkpoint.trainer_state, {"step": int, "param_groups": list, "numpy_rng": dict}, "trainer.json")
        except (OSError, ValueError, CheckpointError) as error:
            raise CheckpointError(
                f"{folder / 'trainer.json'} is missing or corrupt ({error}); the run cannot resume, "
                "start it in a new --out folder"
            ) from None
    return checkpoint


KINDS = ("diffuser", "value", "confidence", "bc")
_MODEL_SCHEMA = {"task": str, "config": dict, "normalizer": dict, "dataset": dict}
_DATASET_SCHEMA = {"name": str, "fingerprint": str, "observation_dim": int, "action_dim": int}
_CONFIDENCE_SCHEMA = {"task": str, "output_dim": int, "distance": str, "input": dict, "normalization": dict}


def _require(payload: Any, schema: dict[str, type], where: str) -> None:
    """Every field of ``schema`` present with its type (``int`` means a true integer, not a bool or a float)."""
    if not isinstance(payload, dict):
        raise CheckpointError(f"{where} must be a JSON object, got {type(payload).__name__}")
    for name, kind in schema.items():
        value = payload.get(name)
        if value is None:
            raise CheckpointError(f"{where} lacks '{name}'")
        if kind is int and (isinstance(value, bool) or not isinstance(value, int)):
            raise CheckpointError(f"{where} field '{name}' must be an integer, got {value!r}")
        if kind is not int and not isinstance(value, kind):
            raise CheckpointError(f"{where} field '{name}' must be a {kind.__name__}, got {type(value).__name__}")


def _finite_list(value: Any, length: int | None, where: str) -> list[float]:
    if not isinstance(value, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise CheckpointError(f"{where} must be a list of numbers")
    if length is not None and len(value) != length:
        raise CheckpointError(f"{where} has {len(value)} entries, expected {length}")
    if not all(math.isfinite(v) for v in value):
        raise CheckpointError(f"{where} holds NaN or infinite values")
    return value


def validate_meta(meta: Any, folder: Path) -> None:
    """Check every field of a checkpoint's meta.json that loading relies on; one-line :class:`CheckpointError`."""
    where = str(folder / "meta.json")
    try:
        _validate_meta(meta, where)
    except CheckpointError as error:
        raise CheckpointError(f"{error}; the checkpoint is corrupt or not rediffuser's, re-train it") from None


def _validate_meta(meta: Any, where: str) -> None:
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{where} lacks format '{FORMAT}' (not a rediffuser checkpoint)")
    _require(meta, {"format_version": int, "kind": str}, where)
    if meta["format_version"] > FORMAT_VERSION:
        raise CheckpointError(
            f"{where} was written by a newer rediffuser (format {meta['format_version']}); upgrade the package"
        )
    if meta["format_version"] < 1:
        raise CheckpointError(f"{where} has format_version {meta['format_version']}, expected 1..{FORMAT_VERSION}")
    if meta["kind"] not in KINDS:
        raise CheckpointError(f"{where} has kind {meta['kind']!r}, expected one of {', '.join(KINDS)}")
    if "step" in meta:
        _require(meta, {"step": int}, where)
    if meta["kind"] == "confidence":
        _require(meta, _CONFIDENCE_SCHEMA, where)
        _require(meta["input"], {"channels": int, "length": int}, f"{where} input")
        normalization = meta["normalization"]
        _require(normalization, {"kind": str, "mean": list, "std": list}, f"{where} normalization")
        _finite_list(normalization["std"], len(_finite_list(normalization["mean"], None, f"{where} mean")), "std")
        return
    _require(meta, _MODEL_SCHEMA, where)
    dataset = meta["dataset"]
    _require(dataset, _DATASET_SCHEMA, f"{where} dataset")
    if dataset["observation_dim"] < 1 or dataset["action_dim"] < 0:
        raise CheckpointError(f"{where} dataset dimensions must be positive (actions: 0 for state-only plans)")
    normalizer = meta["normalizer"]
    _require(normalizer, {"kind": str, "shift": list, "scale": list}, f"{where} normalizer")
    width = dataset["observation_dim"] + dataset["action_dim"]
    _finite_list(normalizer["shift"], width, f"{where} normalizer shift")
    if min(_finite_list(normalizer["scale"], width, f"{where} normalizer scale")) <= 0:
        raise CheckpointError(f"{where} normalizer scale must be positive")


def _load_tensors(path: Path) -> dict[str, torch.Tensor]:
    if not path.exists():
        raise CheckpointError(f"{path} is missing; the checkpoint is incomplete, re-train or copy it again")
    try:
        return load_file(str(path))
    except (SafetensorError, OSError, ValueError) as error:
        raise CheckpointError(f"{path} is corrupt ({error}); re-train or copy the checkpoint again") from None


def require_same_data(meta: dict[str, Any], fingerprint: str, what: str = "this dataset") -> None:
    """Refuse a checkpoint trained on other data than ``fingerprint``."""
    trained_on = meta.get("dataset", {}).get("fingerprint")
    if trained_on != fingerprint:
        name = meta.get("dataset", {}).get("name", "?")
        raise CheckpointError(
            f"the checkpoint was trained on dataset '{name}' (fingerprint {trained_on}), not on {what} "
            f"(fingerprint {fingerprint}); use the matching dataset or re-train"
        )


def require_compatible(diffuser_meta: dict[str, Any], value_meta: dict[str, Any]) -> None:
    """Refuse a value model paired with a diffusion model trained on other data or another normalizer."""
    for key in ("fingerprint",):
        a = diffuser_meta.get("dataset", {}).get(key)
        b = value_meta.get("dataset", {}).get(key)
        if a != b:
            raise CheckpointError(
                f"the value model was trained on other data (dataset {key} {b}) than the diffusion model ({a}); "
                "train the value model on the diffusion model's dataset"
            )
    if diffuser_meta.get("normalizer") != value_meta.get("normalizer"):
        raise CheckpointError(
            "the value model uses another normalizer than the diffusion model; train both on the same dataset "
            "with the same data settings"
        )
    if (
        diffuser_meta["config"]["diffusion"]["n_diffusion_steps"]
        != value_meta["config"]["diffusion"]["n_diffusion_steps"]
        or diffuser_meta["config"]["diffusion"]["horizon"] != value_meta["config"]["diffusion"]["horizon"]
    ):
        raise CheckpointError(
            "the value model was trained for another horizon or number of diffusion steps than the diffusion model; "
            "train it with the diffusion model's preset"
        )


def export_checkpoint(source: str | os.PathLike[str], destination: str | os.PathLike[str]) -> Path:
    """Write a planning-only copy of a checkpoint: the EMA weights and the metadata (no optimizer state)."""
    from rediffuser.outputs import EXPORTED_CHECKPOINT, claim_output

    checkpoint = load_checkpoint(source)
    destination = Path(destination).expanduser()
    if destination.resolve() in (checkpoint.path.resolve(), Path(source).expanduser().resolve()):
        raise CheckpointError(f"--out {destination} is the checkpoint being exported; choose another folder")
    claim_output(destination, EXPORTED_CHECKPOINT)
    weights = {key: value for key, value in checkpoint.weights.items() if key.startswith("ema.")}
    if not weights:
        raise CheckpointError(f"{checkpoint.path} holds no EMA weights to export")
    meta = {k: v for k, v in checkpoint.meta.items() if k not in ("format", "format_version")}
    meta["exported_from"] = str(checkpoint.path)
    return save_checkpoint(destination, weights, meta)
