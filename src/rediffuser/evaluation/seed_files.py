"""An evaluation that resumes: each seed's result is kept beside the result file as soon as it exists.

``rediffuser eval --out R.json`` keeps ``.R.json.parts/`` until ``R.json`` is written: ``key.json`` (everything the
results depend on: the planner's settings, the environment, episodes, the weights' digests, the package version),
one ``seed{N}.json`` per finished seed and the plot of the first seed (``plot-seed{N}.png``). Run the same command
again after an interruption and the finished seeds are read back instead of rolled out again; a folder of another
key is started afresh. Every episode draws from its own random stream (:mod:`rediffuser.randomness`), so a seed
read back is the seed rolled out again, up to the wall-clock timing.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rediffuser._io import write_json_atomic
from rediffuser.errors import ConfigError

KEY_FILE = "key.json"
NO_PLOT_FILE = "no-plot"  # the task draws no figure of these decisions


def parts_folder(out: str | Path) -> Path:
    """Where the seeds of the evaluation written to ``out`` are kept until it is (``.NAME.parts`` beside it)."""
    out = Path(out)
    return out.with_name(f".{out.name}.parts")


def normalized(key: dict[str, Any]) -> dict[str, Any]:
    """``key`` as it reads back from JSON (tuples as lists), so that a stored key compares equal."""
    return json.loads(json.dumps(key))


@dataclass
class SeedFiles:
    """The finished seeds of one evaluation (see the module's docstring); made by :meth:`open`. Nothing is written
    before the first seed has finished (:meth:`claim`, then its plot and :meth:`store`), so an evaluation refused
    at its start leaves no folder behind."""

    folder: Path
    key: dict[str, Any]
    reusable: bool  # whether the folder holds seeds made under ``key``

    @classmethod
    def open(cls, folder: str | Path, key: dict[str, Any]) -> SeedFiles:
        """The seed files in ``folder``: read back when they were made under ``key``; otherwise seed files there of
        another key are replaced when the first seed has finished (anything else there is refused then)."""
        folder, key = Path(folder), normalized(key)
        files = cls(folder, key, _stored_key(folder) == key)
        files.check_ours()
        return files

    def check_ours(self) -> None:
        """Refuse a path in the way of the seed files that rediffuser did not make (nothing is deleted)."""
        if not (self.folder.exists() or self.folder.is_symlink()):
            return
        if not (self.folder.is_dir() and not self.folder.is_symlink() and (self.folder / KEY_FILE).is_file()):
            raise ConfigError(
                f"{self.folder} is in the way of the evaluation's seed files and was not made by rediffuser: "
                "move it, or pass another --out"
            )

    def path(self, seed: int) -> Path:
        return self.folder / f"seed{seed}.json"

    def plot(self, seed: int) -> Path:
        """The plot of ``seed``'s first decisions, made when that seed finished as an evaluation's first (after
        :meth:`claim`)."""
        return self.folder / f"plot-seed{seed}.png"

    @property
    def no_plot(self) -> Path:
        """Present when the first seed finished and its task drew no plot."""
        return self.folder / NO_PLOT_FILE

    def load(self, seed: int) -> tuple[dict[str, Any], str] | None:
        """``(result, environment name)`` of a finished ``seed``, or None (not finished, or unreadable)."""
        if not self.reusable:
            return None
        try:
            stored = json.loads(self.path(seed).read_text())
            return stored["result"], stored["env"]
        except (OSError, ValueError, KeyError, TypeError):
            return None

    def store(self, seed: int, result: dict[str, Any], env: str) -> None:
        """Keep a finished seed's result (atomically) with the canonical name of the environment it ran on."""
        self.claim()
        write_json_atomic(self.path(seed), {"env": env, "result": result})

    def claim(self) -> None:
        """Make the folder this key's before anything is written into it: an earlier one of another key goes
        first."""
        if self.reusable:
            return
        self.check_ours()
        if self.folder.exists():
            shutil.rmtree(self.folder)  # the seed files of an evaluation of other settings
        write_json_atomic(self.folder / KEY_FILE, self.key)
        self.reusable = True

    def remove(self) -> None:
        """Drop the folder once the evaluation's result file is written."""
        shutil.rmtree(self.folder, ignore_errors=True)


def _stored_key(folder: Path) -> dict[str, Any] | None:
    try:
        return json.loads((folder / KEY_FILE).read_text())
    except (OSError, ValueError):
        return None
