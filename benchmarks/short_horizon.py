"""HalfCheetah's short-horizon U-Net: the short-sequence kernels against the reference numerics, in one process.

HalfCheetah plans 4 steps with a (1, 4, 8) U-Net and linear attention, so its inner levels convolve sequences of 1
and 2 steps. Timed round-robin (every path once per round, best of ``--repeats`` rounds), per width (the quick
preset's 16, the paper's 32):

* ``reference``: the reference numerics (``use_reference_kernels``: PyTorch's Mish, oneDNN's convolutions, the
  einsum attention), the baseline;
* ``no-short``: this project's other kernels (one-exponential Mish, in-place sums, Winograd where it applies) with
  the short-sequence kernels off (``set_short_sequence_lengths(model, 0, 0)``): what planned HalfCheetah before;
* ``short``: everything on, what ``rediffuser`` runs now;
* ``short-compiled`` (with ``--compile``, denoiser rows only): ``short`` under ``torch.compile(dynamic=None)``, as
  ``--compile`` plans; its first call, which compiles, is timed apart as ``compile_seconds``.

Rows: one denoiser call on 640 rows (a lockstep locomotion decision: 10 episodes x 64 candidates) and one training
step (forward and backward; Adam, the same for all paths, is left out) at the preset's batch (quick 128, paper 32);
the same two for the value network (``value_*``: its call ranks a decision's candidates). Each row reports ms,
the speed-up over ``reference`` and the largest difference of its output from the reference's.

    OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/short_horizon.py --threads 1 \
        --out benchmarks/results/short_horizon.json
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

from _common import write_result
from diffuser_speed import round_robin
from rediffuser.config import DiffuserConfig
from rediffuser.diffusion.factory import build_diffusion, build_value
from rediffuser.diffusion.networks import set_conv_algorithm, set_short_sequence_lengths, use_reference_kernels
from rediffuser.hardware import machine
from rediffuser.presets import diffuser_preset, task_dims, value_preset

ROWS = 640  # 10 episodes x 64 candidates
BATCH = {"quick": 128, "paper": 32}
PATHS = ("reference", "no-short", "short")


def configure(model: torch.nn.Module, path: str, conv: str) -> None:
    """Put ``model`` on ``path`` (:data:`PATHS`)."""
    use_reference_kernels(model, path == "reference")
    set_conv_algorithm(model, "direct" if path == "reference" else conv)
    set_short_sequence_lengths(model, *((0, 0) if path == "no-short" else ()))


def inference_calls(
    model: torch.nn.Module, conv: str, outputs: dict[str, torch.Tensor], *inputs: torch.Tensor
) -> dict[str, Callable[[], None]]:
    """One timed callable per path of :data:`PATHS`: ``model(*inputs)`` under ``inference_mode`` on that path,
    its output kept in ``outputs[path]`` (to check against the reference's)."""

    def call(path: str) -> Callable[[], None]:
        def run() -> None:
            configure(model, path, conv)
            with torch.inference_mode():
                outputs[path] = model(*inputs)

        return run

    return {path: call(path) for path in PATHS}


def diffusion_of(preset: str) -> tuple[torch.nn.Module, DiffuserConfig]:
    config = diffuser_preset("halfcheetah", preset)
    torch.manual_seed(0)
    return build_diffusion(config, *task_dims("halfcheetah")), config


def denoiser_row(preset: str, repeats: int, compiled: bool) -> dict:
    diffusion, config = diffusion_of(preset)
    model = diffusion.model.eval()
    x = torch.randn(ROWS, config.diffusion.horizon, sum(task_dims("halfcheetah")))
    t = torch.full((ROWS,), config.diffusion.n_diffusion_steps // 2)
    outputs: dict[str, torch.Tensor] = {}
    paths = inference_calls(model, "auto", outputs, x, t)
    compile_seconds = None
    if compiled:
        configure(model, "short", "auto")
        compiled_model = torch.compile(model, dynamic=None)
        start = time.perf_counter()
        with torch.inference_mode():
            compiled_model(x, t)
        compile_seconds = time.perf_counter() - start

        def run_compiled() -> None:
            configure(model, "short", "auto")  # the attributes the graph was compiled for (no recompilation)
            with torch.inference_mode():
                outputs["short-compiled"] = compiled_model(x, t)

        paths["short-compiled"] = run_compiled
    row = rows_of(round_robin(paths, repeats), outputs)
    if compile_seconds is not None:
        row["short-compiled"]["compile_seconds"] = round(compile_seconds, 1)
    return row


def training_row(preset: str, repeats: int) -> dict:
    diffusion, config = diffusion_of(preset)
    diffusion.train()
    batch = BATCH[preset]
    obs_dim, act_dim = task_dims("halfcheetah")
    x0 = torch.randn(batch, config.diffusion.horizon, obs_dim + act_dim)
    conditions = {0: x0[:, 0, act_dim:]}
    outputs: dict[str, torch.Tensor] = {}

    def step(path: str) -> Callable[[], None]:
        def run() -> None:
            configure(diffusion.model, path, "direct")
            loss = diffusion.loss(x0, conditions, torch.Generator().manual_seed(0))
            diffusion.zero_grad()
            loss.backward()
            outputs[path] = loss.detach()
            # no optimizer step: every path must see the same weights (Adam's cost is the same for all)

        return run

    seconds = round_robin({path: step(path) for path in PATHS}, repeats)
    row = rows_of(seconds, outputs)
    row["batch"] = batch
    return row


def value_row(preset: str, repeats: int) -> dict:
    """The value network of the preset: one call on 640 rows (ranking a lockstep decision's candidates) and one
    training step (forward and backward of the squared error) at the preset's batch."""
    config = value_preset("halfcheetah", preset)
    torch.manual_seed(0)
    network = build_value(config, *task_dims("halfcheetah")).model
    dims, horizon, batch = sum(task_dims("halfcheetah")), config.diffusion.horizon, BATCH[preset]
    x, t = torch.randn(ROWS, horizon, dims), torch.full((ROWS,), config.diffusion.n_diffusion_steps // 2)
    xb, tb, target = x[:batch], torch.arange(batch) % config.diffusion.n_diffusion_steps, torch.randn(batch, 1)
    outputs: dict[str, torch.Tensor] = {}

    def step(path: str) -> Callable[[], None]:
        def run() -> None:
            configure(network, path, "direct")
            network.zero_grad()
            loss = (network(xb, tb) - target).square().mean()
            loss.backward()
            outputs[path] = loss.detach()

        return run

    calls = inference_calls(network, "direct", outputs, x, t)
    row = {f"call_{ROWS}_rows": rows_of(round_robin(calls, repeats), outputs)}
    row["training_step"] = rows_of(round_robin({p: step(p) for p in PATHS}, repeats), outputs)
    return row


def rows_of(seconds: dict[str, float], outputs: dict[str, torch.Tensor]) -> dict:
    reference = outputs["reference"]
    return {
        path: {
            "ms": round(1e3 * seconds[path], 2),
            "speedup_over_reference": round(seconds["reference"] / seconds[path], 2),
            "max_abs_difference": float((outputs[path] - reference).abs().max()),
        }
        for path in seconds
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/short_horizon.json"))
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--presets", nargs="+", default=["quick", "paper"], choices=list(BATCH))
    parser.add_argument("--compile", action="store_true", help="also time the compiled short path (minutes)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    results = {}
    for preset in args.presets:
        results[preset] = {
            f"denoiser_{ROWS}_rows": denoiser_row(preset, args.repeats, args.compile),
            "training_step": training_row(preset, args.repeats),
        }
        for what, row in value_row(preset, args.repeats).items():
            results[preset][f"value_{what}"] = row
        for what, row in results[preset].items():
            cells = ", ".join(
                f"{path} {cell['ms']} ms ({cell['speedup_over_reference']}x)"
                for path, cell in row.items()
                if isinstance(cell, dict)
            )
            print(f"{preset:6s} {what:20s} {cells}")
    write_result(
        args.out,
        {
            "command": " ".join(["python", *sys.argv]),
            "machine": machine(),
            "threads": args.threads,
            "results": results,
        },
    )


if __name__ == "__main__":
    main()
