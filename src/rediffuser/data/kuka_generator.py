"""Local generation of a KUKA stacking demonstration set (the reference's task-and-motion-planner set is out of
reach; :mod:`rediffuser.envs.kuka_expert` makes an equivalent one).

Towers are built one after another, tower ``k`` in a fresh scene whose block angles and expert randomisation come
from ``numpy``'s generator seeded with ``(seed, k)``; every kept operation is one demonstration, in tower order,
until ``operations`` demonstrations are collected. Towers are independent, so they are built in parallel worker
processes (one per core by default) and the file is the same for any number of workers.

Layout (D4RL's): ``observations`` ``[N, 39]`` float32 (one row per plan step, i.e. every 10 physics steps: the
reference recorded every 5 and its loader kept every second row), ``actions`` ``[N, 0]``, ``rewards`` (the stacking
reward), ``terminals`` all False, ``timeouts`` True on the last row of each demonstration, ``infos/block`` /
``infos/target`` (which block was put on which) and ``infos/tower`` per row. Validation statistics (expert
success rate, mean length, placement error) are in the file's attributes and returned.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

import rediffuser
from rediffuser.data.hdf5 import OfflineDataset, save_d4rl
from rediffuser.errors import ConfigError

GENERATOR_VERSION = "3"  # 2: twice as fast motions, operations of at least 136 rows; 3: of at least 200
DATASET_NAME = "kuka-stacking"
DEFAULT_OPERATIONS = 12_000
COMPLETE_ATTR = "complete"


def build_tower(seed: int, index: int) -> list[dict[str, Any]]:
    """Tower ``index`` of ``seed``: its operations (kept or not) as plain arrays and numbers."""
    from rediffuser.envs.kuka import KukaScene
    from rediffuser.envs.kuka_expert import IKExpert

    rng = np.random.default_rng([seed, index])
    scene = KukaScene()
    try:
        scene.reset(rng)
        operations = IKExpert(scene, rng).tower()
    finally:
        scene.close()
    return [
        {
            "states": op.states.astype(np.float32),
            "rewards": op.rewards.astype(np.float32),
            "block": op.block,
            "target": op.target,
            "kept": op.kept,
            "placement_error": op.placement_error,
            "others_moved": op.others_moved,
            "tower": index,
        }
        for op in operations
    ]


def _tower_job(job: tuple[int, int]) -> list[dict[str, Any]]:
    return build_tower(*job)


def _towers(seed: int, workers: int, expected: int) -> Iterator[list[dict[str, Any]]]:
    """Towers 0, 1, 2, ... in order, built ``workers`` at a time in worker processes; the first ``expected`` are
    queued at once, then more in rounds until the caller stops."""
    start = 0
    pool = multiprocessing.get_context("spawn").Pool(workers) if workers > 1 else None
    try:
        while True:
            count = expected if start == 0 else max(4 * workers, expected // 10)
            jobs = [(seed, k) for k in range(start, start + count)]
            yield from (map(_tower_job, jobs) if pool is None else pool.imap(_tower_job, jobs, chunksize=2))
            start += count
    finally:
        if pool is not None:
            pool.terminate()


def default_workers() -> int:
    """One worker per core this process may use."""
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def generate_kuka(
    operations: int = DEFAULT_OPERATIONS, seed: int = 0, workers: int | None = None, progress: bool = True
) -> tuple[OfflineDataset, dict[str, Any]]:
    """Collect ``operations`` kept demonstrations; returns the dataset and its validation statistics."""
    if operations < 1:
        raise ConfigError(f"--size (operations) must be at least 1, got {operations}")
    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise ConfigError(f"--workers must be at least 1, got {workers}")
    began = time.perf_counter()
    kept: list[dict[str, Any]] = []
    tried, succeeded, towers, full_towers = 0, 0, 0, 0
    bar = tqdm(total=operations, desc="kuka demos", unit="op", disable=not progress)
    for tower in _towers(seed, workers, expected=-(-operations // 3) + workers):
        towers += 1
        tried += len(tower)
        succeeded += sum(op["kept"] for op in tower)
        full_towers += int(len(tower) == 3 and all(op["kept"] for op in tower))
        for op in tower:
            if op["kept"] and len(kept) < operations:
                kept.append(op)
                bar.update(1)
        if len(kept) >= operations:
            break
    bar.close()
    seconds = time.perf_counter() - began
    lengths = np.array([len(op["states"]) for op in kept])
    observations = np.concatenate([op["states"] for op in kept])
    timeouts = np.zeros(len(observations), dtype=bool)
    timeouts[np.cumsum(lengths) - 1] = True
    per_row = {
        key: np.repeat([op[key] for op in kept], lengths).astype(np.int32) for key in ("block", "target", "tower")
    }
    stats = {
        "operations": len(kept),
        "rows": len(observations),
        "towers": towers,
        "full_towers": full_towers,
        "operations_tried": tried,
        "expert_success_rate": succeeded / tried,
        "mean_length": float(lengths.mean()),
        "max_length": int(lengths.max()),
        "placement_error_mean_mm": 1000 * float(np.mean([op["placement_error"] for op in kept])),
        "others_moved_max_mm": 1000 * float(np.max([op["others_moved"] for op in kept])),
        "seconds": seconds,
        "workers": workers,
        "seconds_per_operation_per_worker": seconds * workers / max(tried, 1),
    }
    data = OfflineDataset(
        observations=observations,
        actions=np.zeros((len(observations), 0), dtype=np.float32),
        rewards=np.concatenate([op["rewards"] for op in kept]),
        terminals=np.zeros(len(observations), dtype=bool),
        timeouts=timeouts,
        infos=per_row,
        attrs={
            "env_name": DATASET_NAME,
            "generator": "rediffuser.data.kuka_generator",
            "generator_version": GENERATOR_VERSION,
            "rediffuser_version": rediffuser.__version__,
            "seed": seed,
            "size": len(observations),
            "operations": len(kept),
            **{key: value for key, value in stats.items() if key not in ("operations", "workers", "seconds")},
            COMPLETE_ATTR: True,
        },
    )
    return data, stats


def write_kuka(
    path: str | os.PathLike[str], operations: int = DEFAULT_OPERATIONS, seed: int = 0, workers: int | None = None,
    progress: bool = True,
) -> tuple[Path, dict[str, Any]]:  # fmt: skip
    """Generate the demonstrations and write them atomically (gzip HDF5, D4RL layout) to ``path``."""
    data, stats = generate_kuka(operations, seed, workers, progress)
    return save_d4rl(path, data), stats
