"""An evaluation that resumes: each seed's result is kept beside the result file as soon as it exists.

``rediffuser eval --out R.json`` keeps ``.R.json.parts/`` until ``R.json`` is written: ``key.json`` (everything the
results depend on: the planner's settings, the environment, episodes, the weights' digests, the package version),
one ``seed{N}.json`` per finished seed and the plot of the first seed. Run the same command again after an
interruption and the finished seeds are read back instead of rolled out again; a folder of another key is started
afresh. Every episode draws from its own random stream (:mod:`rediffuser.randomness`), so a seed read back is the
seed rolled out again, up to the wall-clock timing.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rediffuser._io import write_json_atomic

KEY_FILE = "key.json"
PLOT_FILE = "plot.png"
NO_PLOT_FILE = "no-plot"  # the task draws no figure of these decisions


def parts_folder(out: str | Path) -> Path:
    """Where the seeds of the evaluation written to ``out`` are kept until it is (``.NAME.parts`` beside it)."""
    out = Path(out)
    return out.with_name(f".{out.name}.parts")


def normalized(key: dict[str, Any]) -> dict[str, Any]:
    """``key`` as it reads back from JSON (tuples as lists), so that a stored key compares equal."""
    return json.loads(json.dumps(key))


@dataclass(frozen=True)
class SeedFiles:
    """The finished seeds of one evaluation (see the module's docstring); made by :meth:`open`."""

    folder: Path
    key: dict[str, Any]

    @classmethod
    def open(cls, folder: str | Path, key: dict[str, Any]) -> SeedFiles:
        """The seed files in ``folder`` when they were made under ``key``; otherwise an empty folder for ``key``
        (what was there, made under another key, is removed)."""
        folder, key = Path(folder), normalized(key)
        if _stored_key(folder) != key:
            if folder.is_dir() and not folder.is_symlink():
                shutil.rmtree(folder)
            elif folder.exists() or folder.is_symlink():
                folder.unlink()
            write_json_atomic(folder / KEY_FILE, key)
        return cls(folder, key)

    def path(self, seed: int) -> Path:
        return self.folder / f"seed{seed}.json"

    @property
    def plot(self) -> Path:
        """The first seed's plot, made when that seed finished."""
        return self.folder / PLOT_FILE

    @property
    def no_plot(self) -> Path:
        """Present when the first seed finished and its task drew no plot."""
        return self.folder / NO_PLOT_FILE

    def load(self, seed: int) -> tuple[dict[str, Any], str] | None:
        """``(result, environment name)`` of a finished ``seed``, or None (not finished, or unreadable)."""
        try:
            stored = json.loads(self.path(seed).read_text())
            return stored["result"], stored["env"]
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def store(self, seed: int, result: dict[str, Any], env: str) -> None:
        """Keep a finished seed's result (atomically) with the canonical name of the environment it ran on."""
        write_json_atomic(self.path(seed), {"env": env, "result": result})

    def remove(self) -> None:
        """Drop the folder once the evaluation's result file is written."""
        shutil.rmtree(self.folder, ignore_errors=True)


def _stored_key(folder: Path) -> dict[str, Any] | None:
    try:
        return json.loads((folder / KEY_FILE).read_text())
    except (OSError, ValueError):
        return None
