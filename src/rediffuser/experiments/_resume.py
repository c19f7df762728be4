"""What every experiment pipeline shares: its folder is marked as its own, and a seed's stored result is reused
only when it was computed with the same settings (so an interrupted experiment resumes where it stopped)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from rediffuser._io import write_json_atomic
from rediffuser.outputs import EXPERIMENT, claim_output


def open_experiment(out: Path, preset: str, config: Any) -> None:
    """Check ``out`` may hold this experiment and mark it (``experiment.json``) as the experiment's output."""
    claim_output(out, EXPERIMENT, quiet=True)
    if not (out / "experiment.json").exists():
        write_json_atomic(out / "experiment.json", {"preset": preset, "config": config.__dict__})


def stored_result(path: Path, settings: dict[str, Any]) -> dict[str, Any] | None:
    """The result stored at ``path`` if it was computed with ``settings`` (else None: compute it again)."""
    if not path.exists():
        return None
    stored = json.loads(path.read_text())
    return stored if stored.get("settings") == settings else None


def store_result(path: Path, result: dict[str, Any], settings: dict[str, Any]) -> dict[str, Any]:
    """Write ``result`` with the ``settings`` it was computed with (atomically); returns it."""
    result["settings"] = settings
    write_json_atomic(path, result)
    return result
