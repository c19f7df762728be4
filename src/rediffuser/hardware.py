"""What the hardware can do fast, decided from the machine itself (never assumed): bf16 and compilation.

bf16 autocast pays only where the hardware computes in bf16 (CPUs with AMX or AVX-512-BF16, CUDA GPUs with bf16
support); elsewhere PyTorch emulates it and it is many times *slower* than fp32 (16x on an AVX2-only AMD EPYC).
``auto`` therefore picks bf16 only on such hardware, and only for a task whose bf16 quality was measured against
fp32 and passed (``Task.bf16_checks``: the committed comparison files). Model weights, optimizer state and the
values returned to the caller stay fp32 in every case.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from functools import cache
from pathlib import Path
from typing import Any

import torch

from rediffuser.errors import ConfigError

PRECISIONS = ("auto", "fp32", "bf16")
PRECISION_HELP = (
    "fp32, bf16 (autocast; fp32 weights and results) or auto: bf16 only where the hardware computes it natively "
    "(AMX / AVX-512-BF16 CPUs, bf16-capable GPUs) and the task's bf16 quality check passed, else fp32."
)


@cache
def cpu_flags() -> frozenset[str]:
    """The CPU feature flags of this machine (empty where /proc/cpuinfo cannot be read)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return frozenset()
    for line in text.splitlines():
        if line.startswith("flags"):
            return frozenset(line.split(":", 1)[1].split())
    return frozenset()


def _numpy_openblas(symbols: tuple[str, ...], restype: Any) -> Callable[..., Any] | None:
    """The first of ``symbols`` that NumPy's bundled OpenBLAS exports, returning ``restype``; None where there is
    none (NumPy on another BLAS, or no such function)."""
    import ctypes

    import numpy as np

    libraries = Path(np.__file__).resolve().parent.parent / "numpy.libs"
    for path in sorted(libraries.glob("libscipy_openblas*")):
        try:
            library = ctypes.CDLL(str(path))  # the copy NumPy already loaded: its state, not a fresh one
        except OSError:
            return None
        for symbol in symbols:
            function = getattr(library, symbol, None)
            if function is not None:
                function.restype = restype
                return function
    return None


def numpy_blas_threads() -> int | None:
    """The threads NumPy's bundled OpenBLAS computes with (capped by the CPUs this process may use, and by
    ``OPENBLAS_NUM_THREADS`` / ``OMP_NUM_THREADS`` at start-up); None where NumPy uses another BLAS."""
    import ctypes

    symbols = ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads", "openblas_get_num_threads")
    get = _numpy_openblas(symbols, ctypes.c_int)
    return None if get is None else get()


@contextlib.contextmanager
def numpy_blas_threads_set(threads: int) -> Iterator[bool]:
    """Within the block NumPy's bundled OpenBLAS computes with ``threads`` threads, restored after; yields False
    (and changes nothing) where NumPy uses another BLAS or the library cannot be told."""
    symbols = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads", "openblas_set_num_threads")
    set_threads, before = _numpy_openblas(symbols, None), numpy_blas_threads()
    if set_threads is None or before is None:
        yield False
        return
    set_threads(threads)
    try:
        yield numpy_blas_threads() == threads
    finally:
        set_threads(before)


@cache
def numpy_blas_core() -> str | None:
    """The kernel family that NumPy's bundled OpenBLAS chose for this CPU at load time (``Haswell``, ``SkylakeX``,
    ``Zen``, ...; ``OPENBLAS_CORETYPE`` in the environment at start-up overrides the choice); None where NumPy
    uses another BLAS or the library cannot be asked."""
    import ctypes

    symbols = ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename")
    get = _numpy_openblas(symbols, ctypes.c_char_p)
    return None if get is None else get().decode()


def cpu_model() -> str:
    """The CPU's model name (``lscpu``'s "Model name"); timings are only comparable on the same one."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or platform.machine()


def native_bf16(device: torch.device) -> bool:
    """Whether ``device`` computes bf16 in hardware."""
    if device.type == "cuda":
        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    return bool({"amx_bf16", "avx512_bf16"} & cpu_flags())


def check_precision(precision: str) -> str:
    """``precision`` if it is one of :data:`PRECISIONS`, else a :class:`ConfigError` naming the choices."""
    if precision not in PRECISIONS:
        raise ConfigError(f"unknown --precision '{precision}'; choose one of {', '.join(PRECISIONS)}")
    return precision


def resolve_precision(precision: str, device: torch.device | str, quality_checked: bool) -> str:
    """``fp32`` or ``bf16`` for ``precision``: ``auto`` is bf16 only where :func:`native_bf16` holds and
    ``quality_checked`` (the task's bf16 result matched fp32's; see ``Task.bf16_checks``)."""
    check_precision(precision)
    if precision == "auto":
        return "bf16" if quality_checked and native_bf16(torch.device(device)) else "fp32"
    return precision


@contextlib.contextmanager
def autocast(precision: str, device: torch.device) -> Iterator[None]:
    """bf16 autocast on ``device`` for ``precision == "bf16"``; nothing for fp32."""
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16"):
        yield


def compile_module(module: torch.nn.Module, backend: str = "inductor", dynamic: bool | None = False) -> torch.nn.Module:
    """Compile ``module``'s forward in place with ``torch.compile`` (its parameters and state-dict keys unchanged,
    so checkpoints and EMA copies are unaffected). The first call pays the compilation (about a minute on a CPU).

    ``dynamic=False`` (training: one batch shape) specializes every shape, so a new shape compiles again;
    ``None`` (planning) compiles the first shape statically and, at the first change, once more with only the
    changed sizes symbolic (the batch as episodes end, the horizon in adaptive-horizon planning): one more
    compilation per dimension that changes, and one for a batch of 1 (sizes 0 and 1 are always specialized; a
    locomotion step plans 64 candidates per episode, so its batch never is). (``True`` makes every size symbolic,
    which measured no faster than eager on the hopper step.)"""
    module.forward = torch.compile(module.forward, dynamic=dynamic, backend=backend)  # type: ignore[method-assign]
    return module


def machine() -> dict[str, object]:
    """What a result was measured on (written into every result file)."""
    import platform

    import torch

    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu": cpu_model(),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None,
    }
