"""Experiment work spread over worker processes (``--jobs N``), each pinned to its own share of the CPU cores.

Replanning at every step calls the model with small batches, which one BLAS thread runs about as fast as several:
N processes of one thread each get through N seeds in the time one process with N threads needs for one or two.
Each worker is started fresh (``spawn``), pinned to ``cores / N`` cores with as many PyTorch and OpenMP threads,
and runs whole units of work (e.g. one dataset's seed); what the units share on disk (trained models, dataset
files, summaries) is made under file locks by the code they run.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, TypeVar

from rediffuser.errors import ConfigError

Unit = TypeVar("Unit")
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def available_cores() -> list[int]:
    """The CPU cores this process may run on."""
    return sorted(os.sched_getaffinity(0))


def core_shares(jobs: int, cores: Sequence[int]) -> list[list[int]]:
    """``jobs`` disjoint, equal shares of ``cores`` (the remainder left idle); refuses more jobs than cores."""
    if jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {jobs}")
    if jobs > len(cores):
        raise ConfigError(f"--jobs {jobs} needs as many CPU cores; this process may use {len(cores)}: lower --jobs")
    size = len(cores) // jobs
    return [list(cores[i * size : (i + 1) * size]) for i in range(jobs)]


@contextlib.contextmanager
def thread_variables(threads: int) -> Iterator[None]:
    """Set the BLAS / OpenMP thread counts that spawned workers read as they import NumPy and PyTorch."""
    saved = {name: os.environ.get(name) for name in THREAD_VARIABLES}
    os.environ.update({name: str(threads) for name in THREAD_VARIABLES})
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _pin_worker(shares: Any) -> None:
    """Worker initializer: take one share of the cores and match PyTorch's threads to it."""
    import torch

    cores = shares.get()
    os.sched_setaffinity(0, cores)
    torch.set_num_threads(len(cores))


def run_in_workers(
    function: Callable[[Unit], str], units: Sequence[Unit], jobs: int, report: Callable[[str], None]
) -> None:
    """Run ``function(unit)`` (a module-level function; it returns a line to report) for every unit in ``jobs``
    pinned worker processes, in order of submission as workers free up. The first error stops the rest (units
    already running finish their current unit) and is raised here."""
    shares = core_shares(jobs, available_cores())
    context = multiprocessing.get_context("spawn")
    queue = context.Queue()
    for share in shares:
        queue.put(share)
    report(f"{len(units)} units of work on {jobs} workers ({len(shares[0])} core(s) each)")
    with (
        thread_variables(len(shares[0])),
        ProcessPoolExecutor(jobs, mp_context=context, initializer=_pin_worker, initargs=(queue,)) as pool,
    ):
        futures = [pool.submit(function, unit) for unit in units]
        pending = set(futures)
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    report(future.result())  # raises the unit's error
        finally:
            for future in pending:
                future.cancel()
