"""Shared bits of the benchmark scripts: provenance of a result file, writing it, and single-core pinning."""

from __future__ import annotations

import os
import platform
import subprocess
import time
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results"


def write_result(out: Path, payload: dict[str, Any]) -> None:
    """Write a benchmark's result JSON (creating its folder; temporary name, then rename) and say where."""
    from rediffuser._io import write_json_atomic

    out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out, payload)
    print(f"wrote {out}")


def pin_to_one_core(core: int | None) -> str:
    """Restrict this process to one CPU core (``core``, or keep the inherited set when None); describe it."""
    if core is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {core})
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    return ",".join(map(str, cores))


def provenance(cores: str) -> dict[str, Any]:
    """Where and when a result was measured: git commit, versions, machine."""
    import mujoco
    import numpy

    from rediffuser.hardware import cpu_model

    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).parent,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = "unknown"
    return {
        "git_commit": commit,
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "python": platform.python_version(),
        "mujoco": mujoco.__version__,
        "numpy": numpy.__version__,
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "cores_used": cores,
    }
