"""Which Diffuser a set of decisions (and the confidence model trained on them) came from.

The confidence function of ReDiffuser is trained on the *historical decisions of one pretrained Diffuser*
(Sec. 3.2): it measures how much a new decision looks like what that model planned before. Paired with another
Diffuser it measures nothing useful, so every decisions file and confidence checkpoint records the identity of its
source model, and loaders refuse a mismatch.

The identity is a digest of the model's weights (the EMA weights that plan) plus, when the checkpoint's metadata is
known, its task and dataset fingerprint (for readable error messages).
"""

from __future__ import annotations

import hashlib
from typing import Any

import torch
from torch import nn

from rediffuser.errors import CheckpointError


def weights_digest(module: nn.Module) -> str:
    """SHA-256 (first 16 hex digits) of a module's state dict: names and float32 CPU bytes, in sorted order.

    Independent of the device the module lives on; identical for a checkpoint and its exported copy.
    """
    digest = hashlib.sha256()
    for name, tensor in sorted(module.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().to("cpu", torch.float32).contiguous().numpy().tobytes())
    return digest.hexdigest()[:16]


def diffuser_identity(diffusion: nn.Module, meta: dict[str, Any] | None = None) -> dict[str, Any]:
    """The identity of a Diffuser: its weights digest, horizon and steps, and (with ``meta``) task and dataset."""
    identity: dict[str, Any] = {
        "weights_sha256": weights_digest(diffusion),
        "horizon": int(getattr(diffusion, "horizon", 0)),
        "n_diffusion_steps": int(getattr(diffusion, "n_timesteps", 0)),
    }
    if meta:
        dataset = meta.get("dataset", {})
        identity.update(
            task=meta.get("task"),
            dataset_name=dataset.get("name"),
            dataset_fingerprint=dataset.get("fingerprint"),
            step=meta.get("step"),
        )
    return identity


def describe_identity(identity: dict[str, Any]) -> str:
    """A short human-readable form: ``weights 1a2b... (task maze2d-umaze, dataset maze2d-umaze-v1)``."""
    extras = [f"{key} {identity[key]}" for key in ("task", "dataset_name") if identity.get(key)]
    suffix = f" ({', '.join(extras)})" if extras else ""
    return f"weights {identity.get('weights_sha256', '?')}{suffix}"


def require_same_diffuser(trained_on: dict[str, Any], identity: dict[str, Any], what: str) -> None:
    """Refuse ``what`` (a confidence model, a decisions file) whose source Diffuser is not ``identity``."""
    if trained_on.get("weights_sha256") != identity.get("weights_sha256"):
        raise CheckpointError(
            f"{what} comes from another Diffuser ({describe_identity(trained_on)}) than this one "
            f"({describe_identity(identity)}); collect decisions with this Diffuser ('rediffuser decisions "
            "collect') and train the confidence model on them"
        )
