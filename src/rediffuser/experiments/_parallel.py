"""Experiment work spread over worker processes (``--jobs N``), each pinned to its own share of the CPU cores.

Replanning at every step calls the model with small batches, which one BLAS thread runs about as fast as several:
N processes of one thread each get through N seeds in the time one process with N threads needs for one or two.
Each unit of work (e.g. one dataset's seed) runs in a fresh process (``spawn``) pinned to ``cores / N`` cores with
as many PyTorch and OpenMP threads; at most N run at once. What the units share on disk (trained models, dataset
files, summaries) is made under file locks by the code they run.

Stopping: a unit's error stops the other running units (SIGTERM: a training run finishes its step and saves it)
and is raised here; Ctrl-C reaches every worker of the terminal's process group, and the parent waits for them
to stop; SIGTERM to the parent alone is passed on to the workers; a worker whose parent dies gets SIGTERM (Linux).
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing
import os
import signal
import threading
import traceback
from collections.abc import Callable, Iterator, Sequence
from multiprocessing.connection import Connection, wait
from typing import Any, TypeVar

from rediffuser.errors import ConfigError, RediffuserError

Unit = TypeVar("Unit")
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
GRACE_SECONDS = 120.0  # how long stopping workers may take to save their step before they are killed


def available_cores() -> list[int]:
    """The CPU cores this process may run on (all of them where the system cannot say)."""
    if hasattr(os, "sched_getaffinity"):
        return sorted(os.sched_getaffinity(0))
    return list(range(os.cpu_count() or 1))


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


def _die_with_parent() -> None:
    """Ask Linux to send this process SIGTERM when its parent dies (elsewhere: nothing)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def _worker(function: Callable[[Any], str], unit: Any, cores: list[int], report: Connection) -> None:
    """One unit in a fresh process: pinned, threads matched, its line (or its error) sent back."""
    _die_with_parent()
    import torch

    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, cores)
    torch.set_num_threads(len(cores))
    try:
        report.send(("done", function(unit)))
    except KeyboardInterrupt:
        report.send(("interrupted", None))
    except RediffuserError as error:  # the user's problem: one line, as the command line prints it
        report.send(("error", str(error)))
    except BaseException:  # anything else: the worker's traceback, for the bug report
        report.send(("crash", traceback.format_exc()))


def run_in_workers(
    function: Callable[[Unit], str], units: Sequence[Unit], jobs: int, report: Callable[[str], None]
) -> None:
    """Run ``function(unit)`` (a module-level function returning a line to report) for every unit, at most ``jobs``
    at once, each in its own pinned process, in order of ``units``; see the module's docstring for stopping."""
    shares = core_shares(jobs, available_cores())
    context = multiprocessing.get_context("spawn")
    report(f"{len(units)} units of work on {jobs} workers ({len(shares[0])} core(s) each)")
    free, running = list(reversed(shares)), {}  # running: process -> (unit index, share, connection)
    terminated: list[bool] = []  # whether the parent itself was sent SIGTERM

    def on_sigterm(signum: int, frame: Any) -> None:
        terminated.append(True)
        raise KeyboardInterrupt

    previous = _install(signal.SIGTERM, on_sigterm)
    try:
        with thread_variables(len(shares[0])):
            waiting = list(enumerate(units))
            while waiting or running:
                while waiting and free:
                    index, unit = waiting.pop(0)
                    receive, send = context.Pipe(duplex=False)
                    share = free.pop()
                    process = context.Process(target=_worker, args=(function, unit, share, send), daemon=False)
                    process.start()
                    send.close()
                    running[process] = (index, share, receive)
                ready = wait([conn for _, _, conn in running.values()] + [p.sentinel for p in running])
                for process in [p for p, (_, _, conn) in running.items() if conn in ready or p.sentinel in ready]:
                    index, share, conn = running.pop(process)
                    process.join()
                    outcome = _outcome(conn, process.exitcode)
                    free.append(share)
                    _raise_or_report(outcome, index, report)
    except BaseException as error:
        interrupted = isinstance(error, KeyboardInterrupt) and not terminated  # Ctrl-C: the workers have it too
        _stop(list(running), signal_them=not interrupted)
        raise
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _install(signum: int, handler: Callable[[int, Any], None]) -> Any:
    """Install ``handler`` and return the one it replaced; leave an ignored signal, a handler from outside Python
    and every thread but the main one alone (None)."""
    current = signal.getsignal(signum)
    if current in (signal.SIG_IGN, None) or threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signum, handler)


def _outcome(conn: Connection, exitcode: int | None) -> tuple[str, Any]:
    """What a finished worker sent back; ``("died", exit code)`` when it sent nothing."""
    try:
        return conn.recv() if conn.poll() else ("died", exitcode)
    except (EOFError, OSError):
        return ("died", exitcode)
    finally:
        conn.close()


def _raise_or_report(outcome: tuple[str, Any], index: int, report: Callable[[str], None]) -> None:
    """Report a finished unit's line, or raise what stopped it."""
    kind, payload = outcome
    if kind == "done":
        report(payload)
    elif kind == "interrupted":
        raise KeyboardInterrupt
    elif kind == "error":
        raise ConfigError(payload)
    elif kind == "died":
        raise RuntimeError(f"the worker of unit {index} died (exit code {payload}) without a result")
    else:
        raise RuntimeError(f"unit {index} failed in its worker:\n{payload}")


def _stop(processes: list[Any], signal_them: bool) -> None:
    """Stop running workers: SIGTERM first when they were not signalled already (a training run saves its step),
    then wait for them, and kill what is left after :data:`GRACE_SECONDS`."""
    if signal_them:
        for process in processes:
            process.terminate()
    for process in processes:
        process.join(GRACE_SECONDS)
        if process.is_alive():
            process.kill()
            process.join()
