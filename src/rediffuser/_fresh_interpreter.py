"""Run one picklable call in a fresh Python interpreter with extra environment variables.

For settings that a library reads once, when it loads (OpenBLAS's ``OPENBLAS_CORETYPE``), and so cannot change in a
running process. Unlike ``multiprocessing``'s spawn, the child never imports the caller's ``__main__`` script: it
runs ``python -m rediffuser._fresh_interpreter JOB RESULT``, which unpickles the call this process wrote, runs it,
and pickles back its value or its exception. Output (progress bars, notes) goes straight to the same terminal.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TypeVar

Result = TypeVar("Result")


def call_in_fresh_interpreter(
    function: Callable[..., Result], args: tuple = (), kwargs: dict | None = None, env: dict[str, str] | None = None
) -> Result:
    """``function(*args, **kwargs)`` in a new interpreter whose environment adds ``env``; its exception is re-raised
    here. ``function`` must be importable by name (a module-level function)."""
    with tempfile.TemporaryDirectory(prefix="rediffuser-call-") as folder:
        job, result = Path(folder) / "job.pickle", Path(folder) / "result.pickle"
        job.write_bytes(pickle.dumps((function, args, kwargs or {})))
        child_env = {**os.environ, **(env or {}), "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
        done = subprocess.run([sys.executable, "-m", __name__, str(job), str(result)], env=child_env, check=False)
        if not result.exists():
            raise RuntimeError(f"the child interpreter running {function.__qualname__} died (exit {done.returncode})")
        failed, value = pickle.loads(result.read_bytes())  # written by the child below, from this process's job
    if failed:
        raise value
    return value


def _run(job: Path, result: Path) -> None:
    function, args, kwargs = pickle.loads(job.read_bytes())
    try:
        outcome = (False, function(*args, **kwargs))
    except Exception as error:  # handed back to the caller, which raises it
        outcome = (True, error)
    result.write_bytes(pickle.dumps(outcome))


if __name__ == "__main__":
    _run(Path(sys.argv[1]), Path(sys.argv[2]))
