"""Files shipped inside the package: small pretrained checkpoints made by the project's own commands."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from rediffuser.errors import CheckpointError

SHIPPED = {
    "maze2d-umaze-quick-diffuser": "checkpoints/maze2d-umaze-quick-diffuser",
    "maze2d-umaze-quick-confidence": "checkpoints/maze2d-umaze-quick-confidence",
}


def shipped_checkpoint(name: str) -> Path:
    """The folder of a shipped checkpoint (see its README.md for the command and config that made it)."""
    if name not in SHIPPED:
        raise CheckpointError(f"no shipped checkpoint '{name}'; shipped: {', '.join(SHIPPED)}")
    folder = Path(str(resources.files("rediffuser") / "assets" / SHIPPED[name]))
    if not (folder / "meta.json").exists():
        raise CheckpointError(
            f"the shipped checkpoint '{name}' is missing from this install ({folder}); reinstall the package "
            "or run the command with --from-scratch"
        )
    return folder
