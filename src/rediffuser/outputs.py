"""The one rule for where a command may write, enforced before it does any work.

A command writes only into a destination that is new, empty, or recognisably its own earlier output of the same
kind; then it says on stderr what it replaces. Anything else (a user's folder, a run folder with resume state, a
file some other program wrote, a path below a regular file, an unwritable place) is refused with one line that
names the problem and the fix, and nothing is touched. :func:`claim_output` is called by every command for every
``--out`` (and by library functions that replace folders, such as :func:`export_checkpoint`).
"""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from rediffuser.errors import ConfigError


@dataclass(frozen=True)
class OutputKind:
    """A kind of output: its name in messages, whether it is a folder, and how to recognise an earlier one."""

    name: str
    folder: bool
    recognise: Callable[[Path], bool]
    example: str
    verb: str = "replacing"


def _json_object(path: Path) -> dict | None:
    try:
        payload = json.loads(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    return payload if isinstance(payload, dict) else None


def _is_result_json(path: Path) -> bool:
    payload = _json_object(path)
    return payload is not None and ("machine" in payload and ("overall" in payload or "summary" in payload))


def _is_matplotlib_png(path: Path) -> bool:
    try:
        with path.open("rb") as handle:
            head = handle.read(4096)
    except OSError:
        return False
    return head.startswith(b"\x89PNG") and b"matplotlib" in head.lower()


def _is_generated_dataset(path: Path) -> bool:
    import h5py

    try:
        if not h5py.is_hdf5(path):
            return False
        with h5py.File(path, "r") as handle:
            return "generator_version" in handle.attrs
    except (OSError, ValueError):
        return False


def _is_decisions_file(path: Path) -> bool:
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(path), framework="numpy") as handle:
            return "rediffuser" in (handle.metadata() or {})
    except (SafetensorError, OSError, ValueError):
        return False


def _only(path: Path, allowed: set[str]) -> bool:
    """Whether every entry of folder ``path`` is one of ``allowed`` (hidden temporary leftovers included)."""
    return all(entry.name in allowed or entry.name.endswith((".tmp", ".old")) for entry in path.iterdir())


def _is_exported_checkpoint(path: Path) -> bool:
    meta = _json_object(path / "meta.json")
    return (
        meta is not None
        and meta.get("format") == "rediffuser-checkpoint"
        and _only(path, {"meta.json", "weights.safetensors"})
    )


def _is_training_run(path: Path) -> bool:
    return _only(path, {"checkpoint", ".checkpoint.old", "metrics.jsonl", "tensorboard", "progress.txt"})


def _is_experiment(path: Path) -> bool:
    marker = _json_object(path / "experiment.json") or _json_object(path / "summary.json")
    return marker is not None and "preset" in marker


def _is_behaviour_run(path: Path) -> bool:
    config = _json_object(path / "config.json")
    return (
        config is not None
        and "updates_every" in config
        and _only(path, {"config.json", "curve.jsonl", "state", "replay", "snapshots", "replay_rebuilds.json"})
    )


RESULT_JSON = OutputKind("result file", False, _is_result_json, "results.json")
PLOT = OutputKind("plot", False, _is_matplotlib_png, "results.png")
DATASET = OutputKind("generated dataset", False, _is_generated_dataset, "dataset.hdf5")
DECISIONS = OutputKind("decisions file", False, _is_decisions_file, "decisions.safetensors")
EXPORTED_CHECKPOINT = OutputKind("exported checkpoint", True, _is_exported_checkpoint, "exported-model")
TRAINING_RUN = OutputKind("training run", True, _is_training_run, "runs/my-run", "resuming")
EXPERIMENT = OutputKind("experiment folder", True, _is_experiment, "results/my-experiment", "resuming")
BEHAVIOUR_RUN = OutputKind("behaviour run", True, _is_behaviour_run, "runs/behaviour/hopper", "resuming")
BEHAVIOUR_PACK = OutputKind(
    "packed behaviour run", True, _is_behaviour_run, "results/behaviour/runs/hopper", "replacing"
)


def _nearest_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if candidate.exists():
            return candidate
    return Path.cwd()


def claim_output(path: str | os.PathLike[str], kind: OutputKind, option: str = "--out", quiet: bool = False) -> Path:
    """Check that ``path`` may receive a ``kind`` output (see the module docstring); return it expanded.

    Raises :class:`ConfigError` (one line, nothing changed) when it may not. Prints a one-line notice on stderr
    when it replaces (or, for folders, resumes into) an earlier output of the same kind.
    """
    path = Path(path).expanduser()
    blocker = next((p for p in path.parents if p.exists() and not p.is_dir()), None)
    if blocker is not None:
        raise ConfigError(f"cannot write {option} {path}: {blocker} is a file, not a folder; choose another {option}")
    if path.exists():
        if kind.folder and not path.is_dir():
            raise ConfigError(
                f"{option} {path} is a file, but a folder is needed for the {kind.name}; choose a new folder"
            )
        if not kind.folder and path.is_dir():
            raise ConfigError(f"{option} {path} is a folder; give a file name, e.g. {option} {path / kind.example}")
        if kind.folder and not any(path.iterdir()):
            pass
        elif kind.recognise(path):
            if not quiet:
                print(f"note: {kind.verb} the earlier {kind.name} at {path}", file=sys.stderr)
        else:
            what = "holds files that rediffuser did not write" if kind.folder else "is a file rediffuser did not write"
            raise ConfigError(
                f"{option} {path} {what} (it is no earlier {kind.name}); nothing was changed: "
                f"choose a new {option} or move it away yourself"
            )
    anchor = path if (kind.folder and path.is_dir()) else _nearest_existing(path.parent)
    if not os.access(anchor, os.W_OK | os.X_OK):
        raise ConfigError(f"cannot write {option} {path}: {anchor} is not writable; choose a writable location")
    return path
