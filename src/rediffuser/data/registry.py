"""Named datasets and their local cache.

``resolve_dataset("maze2d-umaze-v1")`` generates D4RL's dataset once with the local recipe
(:mod:`rediffuser.data.maze2d_generator`, default size and seed 0), caches it under :func:`data_dir` and returns
its path; later calls reuse it. A cache file that is not HDF5, lacks a key, has the wrong size or was written by
another generator version, lacks the completion attribute, or whose bytes no longer match the SHA-256 recorded
beside it when it was written (``<name>.hdf5.sha256``) is reported on stderr and regenerated, never used.
Generation holds a per-dataset lock, so concurrent commands wait for one writer and then reuse its file; temporary
files that a killed writer left behind are removed on the next call. A path is returned as it is.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from rediffuser._io import exclusive_lock
from rediffuser.data.hdf5 import REQUIRED_KEYS, load_d4rl
from rediffuser.data.kuka_generator import DATASET_NAME as KUKA_DATASET
from rediffuser.data.kuka_generator import DEFAULT_OPERATIONS as KUKA_OPERATIONS
from rediffuser.data.kuka_generator import GENERATOR_VERSION as KUKA_GENERATOR_VERSION
from rediffuser.data.locomotion_generator import GENERATOR_VERSION as LOCOMOTION_GENERATOR_VERSION
from rediffuser.data.maze2d_generator import (
    COMPLETE_ATTR,
    DEFAULT_SIZES,
    GENERATOR_VERSION,
    write_maze2d,
)
from rediffuser.envs.locomotion import LOCOMOTION_ENVS
from rediffuser.envs.maze2d import GOAL_RADIUS, goal_xy, parse_env_name
from rediffuser.errors import DatasetError

DATA_DIR_ENV = "REDIFFUSER_DATA"
DEFAULT_DATA_DIR = "~/.cache/rediffuser/datasets"
MAZE2D_INFO_KEYS: tuple[str, ...] = ("infos/goal", "infos/qpos", "infos/qvel")


@dataclass(frozen=True)
class DatasetRecipe:
    """How a named dataset is made: its family's generator, size (a cap for medium-expert) and seed.

    ``family`` is ``maze2d`` (waypoint expert), ``locomotion`` (a shipped behaviour actor rolled out; ``env``
    and ``level`` name it: medium, expert, or medium-expert, D4RL's concatenation of the two) or ``kuka`` (the
    inverse-kinematics expert; ``size`` counts demonstrations, not rows).
    """

    name: str
    size: int
    seed: int = 0
    family: str = "maze2d"
    env: str | None = None
    level: str | None = None

    @property
    def filename(self) -> str:
        return f"{self.name}.hdf5"

    @property
    def info_keys(self) -> tuple[str, ...]:
        return {"maze2d": MAZE2D_INFO_KEYS, "kuka": KUKA_INFO_KEYS}.get(self.family, LOCOMOTION_INFO_KEYS)

    @property
    def exact_size(self) -> bool:
        """Whether every file of this recipe has exactly ``size`` rows (medium-expert is capped at it; KUKA's
        ``size`` counts demonstrations)."""
        return self.level not in ("medium-expert", "medium-replay") and self.family != "kuka"

    @property
    def generator_version(self) -> str:
        return {"maze2d": GENERATOR_VERSION, "kuka": KUKA_GENERATOR_VERSION}.get(
            self.family, LOCOMOTION_GENERATOR_VERSION
        )


KUKA_INFO_KEYS: tuple[str, ...] = ("infos/block", "infos/target", "infos/tower")
LOCOMOTION_INFO_KEYS: tuple[str, ...] = ("next_observations", "infos/qpos", "infos/qvel", "infos/action_log_probs")
# Sizes; medium-expert is capped at its size, medium-replay is as long as the behaviour run up to medium.
LOCOMOTION_LEVELS = {"medium": 1_000_000, "expert": 1_000_000, "medium-expert": 2_000_000, "medium-replay": 4_000_000}

# D4RL's own files, found by name in $D4RL_DATASET_DIR or ~/.d4rl/datasets: (file name, size in bytes, sha256).
_HOPPER_MEDIUM_SHA256 = "5bdf1bc4a713c82941de44633df669b36c89850b652a25985166796d25cf71a0"
D4RL_FILES: dict[str, tuple[str, int, str | None]] = {
    "hopper-medium-v2": ("hopper_medium-v2.hdf5", 152_756_557, _HOPPER_MEDIUM_SHA256),
    "hopper-medium-replay-v2": ("hopper_medium_replay-v2.hdf5", 75_854_457, None),
    "hopper-medium-expert-v2": ("hopper_medium_expert-v2.hdf5", 304_537_315, None),
    "walker2d-medium-v2": ("walker2d_medium-v2.hdf5", 232_254_996, None),
    "walker2d-medium-replay-v2": ("walker2d_medium_replay-v2.hdf5", 86_323_963, None),
    "walker2d-medium-expert-v2": ("walker2d_medium_expert-v2.hdf5", 462_197_079, None),
    "halfcheetah-medium-v2": ("halfcheetah_medium-v2.hdf5", 237_727_262, None),
    "halfcheetah-medium-replay-v2": ("halfcheetah_medium_replay-v2.hdf5", 59_448_533, None),
    "halfcheetah-medium-expert-v2": ("halfcheetah_medium_expert-v2.hdf5", 474_567_252, None),
}


def d4rl_dirs() -> list[Path]:
    """Where D4RL keeps downloaded files: ``$D4RL_DATASET_DIR`` (if set) and ``~/.d4rl/datasets``."""
    dirs = [Path(os.environ["D4RL_DATASET_DIR"]).expanduser()] if os.environ.get("D4RL_DATASET_DIR") else []
    return [*dirs, Path("~/.d4rl/datasets").expanduser()]


def d4rl_file_problem(path: Path, name: str) -> str | None:
    """Why a user's D4RL file of ``name`` is not the published one (known size, wrong SHA-256), or None."""
    _, size, sha256 = D4RL_FILES[name]
    if sha256 is None or path.stat().st_size != size:
        return None
    actual = file_sha256(path)
    return None if actual == sha256 else f"has D4RL's size but SHA-256 {actual[:12]}..., not {sha256[:12]}..."


def find_d4rl_file(name: str) -> Path | None:
    """The user's own D4RL file for a dataset name, if one is on disk (checked against the known checksum)."""
    if name not in D4RL_FILES:
        return None
    for folder in d4rl_dirs():
        path = folder / D4RL_FILES[name][0]
        if path.is_file():
            problem = d4rl_file_problem(path, name)
            if problem is not None:
                raise DatasetError(f"{path} {problem} (a damaged download?); download it again or remove it")
            return path
    return None


KNOWN_DATASETS: dict[str, DatasetRecipe] = {
    f"maze2d-{maze}-v1": DatasetRecipe(f"maze2d-{maze}-v1", size) for maze, size in DEFAULT_SIZES.items()
}
KNOWN_DATASETS.update(
    {
        f"{env}-{level}-v2": DatasetRecipe(f"{env}-{level}-v2", size, 0, "locomotion", env, level)
        for env in LOCOMOTION_ENVS
        for level, size in LOCOMOTION_LEVELS.items()
    }
)

KNOWN_DATASETS[KUKA_DATASET] = DatasetRecipe(KUKA_DATASET, KUKA_OPERATIONS, 0, "kuka")


def data_dir() -> Path:
    """The dataset cache folder: ``$REDIFFUSER_DATA``, default ``~/.cache/rediffuser/datasets``."""
    return Path(os.environ.get(DATA_DIR_ENV) or DEFAULT_DATA_DIR).expanduser()


def known_datasets() -> tuple[str, ...]:
    """Names :func:`resolve_dataset` can generate (``-v1`` may be left off)."""
    return tuple(KNOWN_DATASETS)


def canonical_dataset_name(name: str) -> str | None:
    """The known dataset a name refers to (``maze2d-umaze`` -> ``maze2d-umaze-v1``), or None."""
    name = name.strip().lower().replace("_", "-").removesuffix(".hdf5")
    for candidate in (name, f"{name}-v1", f"{name}-v2", name.removesuffix("-v0")):
        if candidate in KNOWN_DATASETS:
            return candidate
    return None


def recipe(name: str) -> DatasetRecipe:
    """The recipe of a known dataset; raise :class:`DatasetError` listing the known ones otherwise."""
    canonical = canonical_dataset_name(name)
    if canonical is None:
        raise DatasetError(
            f"unknown dataset '{name}'; known datasets: {', '.join(known_datasets())} (or pass a file path)"
        )
    return KNOWN_DATASETS[canonical]


def _d4rl_name(name: str) -> str:
    return name.strip().lower().replace("_", "-").removesuffix(".hdf5").removesuffix("-v2") + "-v2"


def cache_path(name: str) -> Path:
    """Where the cached file of a known dataset lives (it may not exist yet)."""
    return data_dir() / recipe(name).filename


def cache_problem(path: Path, expected: DatasetRecipe) -> str | None:
    """Why ``path`` cannot serve as the cached ``expected`` dataset, or None if it can.

    Checks cheaply, without reading the arrays: HDF5 signature, required keys, row counts, the completion
    attribute, the environment name and the generator version.
    """
    if not path.is_file():
        return "missing"
    if not h5py.is_hdf5(path):
        return "not an HDF5 file"
    try:
        with h5py.File(path, "r") as handle:
            keys = (*REQUIRED_KEYS, *expected.info_keys)
            missing = [key for key in keys if key not in handle]
            if missing:
                return f"missing keys {missing}"
            rows = {key: handle[key].shape[0] if handle[key].shape else 0 for key in keys}
            attrs = dict(handle.attrs)
            size = expected.size if expected.exact_size else int(attrs.get("size", -1))
            if set(rows.values()) != {size} or (expected.exact_size and size > expected.size):
                return f"wrong size (rows {sorted(set(rows.values()))}, expected {size})"
            if expected.family == "kuka" and int(attrs.get("operations", -1)) != expected.size:
                return f"holds {attrs.get('operations')} demonstrations, expected {expected.size}"
    except (OSError, KeyError, ValueError) as error:
        return f"unreadable ({error})"
    if not attrs.get(COMPLETE_ATTR, False):
        return f"no '{COMPLETE_ATTR}' attribute (half-written)"
    if _text(attrs.get("env_name")) != expected.name:
        return f"made for {_text(attrs.get('env_name'))!r}"
    version, seed = _text(attrs.get("generator_version")), int(attrs.get("seed", -1))
    if version != expected.generator_version or seed != expected.seed:
        return "made by another generator version or seed"
    recorded = checksum_path(path)
    if not recorded.is_file():
        return "no content checksum recorded beside it"
    if recorded.read_text().strip() != file_sha256(path):
        return "its bytes do not match the checksum recorded when it was written (changed or damaged)"
    return None


def checksum_path(path: Path) -> Path:
    """Where the SHA-256 of a cached dataset file is kept."""
    return path.with_name(path.name + ".sha256")


def file_sha256(path: Path, chunk: int = 1 << 20) -> str:
    """The SHA-256 of a file's bytes, read in 1 MiB chunks."""
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        while block := handle.read(chunk):
            digest.update(block)
    return digest.hexdigest()


@contextlib.contextmanager
def _cache_lock(target: Path) -> Iterator[None]:
    """An exclusive lock per cached dataset (a hidden ``.lock`` file beside it), held while checking or writing."""
    with exclusive_lock(target.parent / f".{target.name}.lock"):
        yield


def _remove_orphans(target: Path) -> None:
    """Delete temporary files of ``target`` left by a killed writer (safe: the caller holds the lock)."""
    for orphan in target.parent.glob(f".{target.name}.*.tmp"):
        orphan.unlink(missing_ok=True)
        print(f"removed {orphan}, left behind by an interrupted generation", file=sys.stderr)


def _text(value: Any) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def resolve_dataset(name_or_path: str | os.PathLike[str], progress: bool = True) -> Path:
    """A dataset file for ``name_or_path``: an existing path as it is; a known name -> its cached file,
    generated once (a message on stderr) and regenerated when the cache is damaged.

    Raises :class:`DatasetError` for a missing path or an unknown name (listing the known ones).
    """
    text = os.fspath(name_or_path)
    path = Path(text).expanduser()
    if path.is_file():
        d4rl_name = _d4rl_name(path.name)
        if d4rl_name in D4RL_FILES and path.name == D4RL_FILES[d4rl_name][0]:
            problem = d4rl_file_problem(path, d4rl_name)
            if problem is not None:
                print(f"warning: {path} {problem}; using it as given", file=sys.stderr)
        return path
    users_file = find_d4rl_file(_d4rl_name(text)) if "/" not in text else None
    if users_file is not None:
        return users_file
    canonical = canonical_dataset_name(text)
    if canonical is None:
        if path.suffix in (".hdf5", ".h5") or os.sep in text:
            raise DatasetError(
                f"dataset file not found: {path}; check the path or use one of {', '.join(known_datasets())}"
            )
        recipe(text)  # raises, listing the known names
    expected = KNOWN_DATASETS[str(canonical)]
    target = data_dir() / expected.filename
    with _cache_lock(target):
        _remove_orphans(target)
        _remove_orphans(checksum_path(target))
        problem = cache_problem(target, expected)
        if problem is None:
            return target
        require_sources(expected)
        if problem != "missing":
            print(f"cached {expected.name} at {target} is unusable ({problem}); regenerating it", file=sys.stderr)
        what = "demonstrations" if expected.family == "kuka" else "transitions"
        print(f"generating {expected.name} ({expected.size:,} {what}) once, cached at {target}", file=sys.stderr)
        write_cached(target, expected, progress)
        problem = cache_problem(target, expected)
    if problem is not None:  # pragma: no cover - a freshly written file is always complete
        raise DatasetError(f"generated {target} but it is unusable ({problem}); check the disk and retry")
    return target


def generate_once(path: Path, write: Callable[[Path], None]) -> Path:
    """``path``, written by ``write(temporary path)`` unless it exists; under the per-file lock, so processes that
    ask at once (the ranks of a ``torchrun`` experiment) wait for one writer and reuse its file."""
    from rediffuser._io import atomic_path

    path.parent.mkdir(parents=True, exist_ok=True)
    with _cache_lock(path):
        _remove_orphans(path)
        if not path.exists():
            with atomic_path(path, suffix=path.suffix) as tmp:
                write(tmp)
    return path


def write_cached(target: Path, expected: DatasetRecipe, progress: bool = True) -> Path:
    """Generate ``expected`` into ``target`` and record its checksum beside it (both written atomically)."""
    checksum_path(target).unlink(missing_ok=True)
    if expected.family == "maze2d":
        write_maze2d(target, expected.name, size=expected.size, seed=expected.seed, progress=progress)
    elif expected.family == "kuka":
        from rediffuser.data.kuka_generator import write_kuka

        write_kuka(target, expected.size, expected.seed, progress=progress)
    else:
        write_locomotion(target, expected, progress=progress)
    record_checksum(target)
    return target


def require_sources(expected: DatasetRecipe) -> None:
    """Refuse, before announcing a generation, a locomotion dataset whose shipped behaviour files are missing."""
    from rediffuser.assets import shipped_actor, shipped_replay

    if expected.family != "locomotion":
        return
    assert expected.env is not None
    if expected.level == "medium-replay":
        shipped_replay(expected.env)
    for level in ("medium", "expert") if expected.level == "medium-expert" else (expected.level,):
        if level in ("medium", "expert"):
            shipped_actor(expected.env, level)


def write_locomotion(
    target: Path, expected: DatasetRecipe, actor_path: Path | None = None, size: int | None = None,
    seed: int | None = None, progress: bool = True,
) -> dict[str, Any]:  # fmt: skip
    """Roll a behaviour actor out into ``target`` (medium-expert: the cached medium and expert files joined).
    Rollouts run on the shipped datasets' BLAS kernels (:func:`~rediffuser.data.locomotion_generator.
    with_rollout_numerics`), so that a seed gives the same file on every x86 CPU."""
    from rediffuser.assets import shipped_actor, shipped_replay
    from rediffuser.data.hdf5 import save_d4rl
    from rediffuser.data.locomotion_generator import concatenate_medium_expert, with_rollout_numerics

    assert expected.env is not None and expected.level is not None
    seed = expected.seed if seed is None else seed
    if expected.level == "medium-expert":
        medium = load_d4rl(resolve_dataset(f"{expected.env}-medium-v2", progress=progress))
        expert = load_d4rl(resolve_dataset(f"{expected.env}-expert-v2", progress=progress))
        joined = concatenate_medium_expert(medium, expert, expected.name, size or expected.size)
        save_d4rl(target, joined)
        return {"rows": len(joined)}
    if expected.level == "medium-replay":  # the shipped files are found here, the rollout may run in a child
        paths, manifest = shipped_replay(expected.env)
        replay = (int(manifest["random_steps"]), int(manifest["until_step"]))
    else:
        paths, replay = [actor_path or shipped_actor(expected.env, expected.level)], None
    return with_rollout_numerics(
        _roll_out, target, expected.env, expected.name, list(paths), replay, size or expected.size, seed, progress
    )


def _roll_out(
    target: Path, env: str, name: str, actor_paths: list[Path], replay: tuple[int, int] | None, size: int,
    seed: int, progress: bool,
) -> dict[str, Any]:  # fmt: skip
    """:func:`write_locomotion`'s rollout: one actor's policy dataset, or (``replay`` = (random steps, until
    step)) the medium-replay stream of the run's snapshots."""
    from rediffuser.behaviour.actor import load_actor
    from rediffuser.data.hdf5 import save_d4rl
    from rediffuser.data.locomotion_generator import generate_policy_dataset, generate_replay_dataset

    actors = [load_actor(path) for path in actor_paths]
    if replay is not None:
        data, stats = generate_replay_dataset(actors, env, name, *replay, seed, progress)
    else:
        data, stats = generate_policy_dataset(actors[0], env, name, size, seed, progress)
    save_d4rl(target, data)
    return stats


def record_checksum(path: Path) -> None:
    """Write the SHA-256 of ``path`` beside it, atomically."""
    from rediffuser._io import atomic_path

    with atomic_path(checksum_path(path)) as tmp:
        tmp.write_text(file_sha256(path) + "\n")


def dataset_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Summary statistics of a D4RL-layout file (any environment; Maze2D extras when it is one).

    Keys: ``path``, ``file_mb``, ``size``, ``observation_dim``, ``action_dim``, ``goal_switches`` (timeouts),
    ``terminals``, ``reward_sum``, ``reward_mean``, ``observation_min`` / ``observation_max`` (per dim),
    ``action_min`` / ``action_max``, ``fingerprint``, ``attrs``; for Maze2D also ``velocity_abs_max`` (largest
    ``|vx|``, ``|vy|``), ``diffuser_paths`` (paths after Diffuser's re-segmentation: one ends wherever the
    ball leaves the G goal) and ``goal``. Raises :class:`DatasetError` for a missing, non-HDF5 or incomplete file.
    """
    path = Path(path).expanduser()
    data = load_d4rl(path)
    obs = data.observations
    info: dict[str, Any] = {
        "path": str(path),
        "file_mb": round(path.stat().st_size / 2**20, 2),
        "size": len(data),
        "observation_dim": data.observation_dim,
        "action_dim": data.action_dim,
        "goal_switches": int(data.timeouts.sum()),
        "terminals": int(data.terminals.sum()),
        "reward_sum": float(data.rewards.sum(dtype=np.float64)),
        "reward_mean": float(data.rewards.mean(dtype=np.float64)),
        "observation_min": obs.min(axis=0).tolist(),
        "observation_max": obs.max(axis=0).tolist(),
        "action_min": data.actions.min(axis=0).tolist(),
        "action_max": data.actions.max(axis=0).tolist(),
        "fingerprint": data.fingerprint(),
        "attrs": dict(data.attrs),
    }
    env_name = str(data.attrs.get("env_name", ""))
    if env_name.startswith("maze2d") and data.observation_dim == 4:
        goal = goal_xy(parse_env_name(env_name)[0])
        at_goal = np.hypot(obs[:, 0] - goal[0], obs[:, 1] - goal[1]) <= GOAL_RADIUS
        info["velocity_abs_max"] = float(np.abs(obs[:, 2:4]).max())
        info["diffuser_paths"] = int(np.count_nonzero(at_goal[:-1] & ~at_goal[1:]))
        info["goal"] = goal.tolist()
    return info
