"""Files shipped inside the package: small pretrained checkpoints made by the project's own commands."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from rediffuser.errors import CheckpointError

SHIPPED = {
    "maze2d-umaze-quick-diffuser": "checkpoints/maze2d-umaze-quick-diffuser",
    "maze2d-umaze-quick-confidence": "checkpoints/maze2d-umaze-quick-confidence",
    "maze2d-medium-quick-diffuser": "checkpoints/maze2d-medium-quick-diffuser",
    "maze2d-medium-quick-confidence": "checkpoints/maze2d-medium-quick-confidence",
    "hopper-medium-quick-diffuser": "checkpoints/hopper-medium-quick-diffuser",
    "hopper-medium-quick-value": "checkpoints/hopper-medium-quick-value",
    "hopper-medium-quick-confidence": "checkpoints/hopper-medium-quick-confidence",
}


def assets_root() -> Path:
    """The folder of the package's shipped files (``rediffuser/assets``)."""
    return Path(str(resources.files("rediffuser") / "assets"))


def shipped_actor(env: str, level: str) -> Path:
    """The shipped behaviour actor of ``env`` at ``level`` (medium / expert); see ``assets/behaviour/README.md``."""
    from rediffuser.errors import DatasetError

    path = assets_root() / "behaviour" / f"{env}-{level}.safetensors"
    if not path.is_file():
        raise DatasetError(
            f"this version ships no {level} behaviour actor for {env}; train one with 'rediffuser behaviour train "
            f"--env {env} --out DIR' and pass a snapshot with --actor DIR/snapshots/actor-stepN.safetensors"
        )
    return path


def shipped_replay(env: str) -> tuple[list[Path], dict]:
    """The shipped training snapshots of ``env``'s behaviour run up to its medium snapshot, and their manifest
    (``random_steps``, ``until_step``), from which ``<env>-medium-replay-v2`` is rolled out."""
    import json

    from rediffuser.errors import DatasetError

    folder = assets_root() / "behaviour" / f"{env}-replay"
    manifest = folder / "manifest.json"
    if not manifest.is_file():
        raise DatasetError(
            f"this version ships no replay snapshots for {env}, so {env}-medium-replay-v2 cannot be generated yet; "
            "pass your own D4RL file by path"
        )
    payload = json.loads(manifest.read_text())
    return [folder / name for name in payload["snapshots"]], payload


def shipped_checkpoint(name: str) -> Path:
    """The folder of a shipped checkpoint (see its README.md for the command and config that made it)."""
    if name not in SHIPPED:
        raise CheckpointError(f"no shipped checkpoint '{name}'; shipped: {', '.join(SHIPPED)}")
    folder = assets_root() / SHIPPED[name]
    if not (folder / "meta.json").exists():
        raise CheckpointError(
            f"the shipped checkpoint '{name}' is missing from this install ({folder}); reinstall the package "
            "or run the command with --from-scratch"
        )
    return folder
