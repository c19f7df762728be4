"""Training-step speed: the Trainer's step against the reference numerics, and what each part of the difference is.

One optimizer step (batch 32, forward, backward, Adam) of the same U-Net as ``diffuser_speed.py`` builds for each
setting, timed round-robin (every path once per round, best of ``--repeats`` rounds) in one process:

* ``reference``: PyTorch's Mish and out-of-place sums (``use_reference_kernels``), Adam's per-tensor loop (the
  reference implementation's numerics and optimizer);
* ``fast-kernels``: this project's Mish (one-exponential forward, ATen's fused backward) and in-place sums, the
  per-tensor Adam;
* ``fused-adam``: the reference kernels with the Trainer's fused Adam (:func:`rediffuser.training.trainer.make_adam`);
* ``trainer``: both, what ``rediffuser train`` runs.

    python benchmarks/training_speed.py --threads 1 --out benchmarks/results/training_speed.json
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from _common import write_result
from diffuser_speed import SETTINGS, build, generator, round_robin
from rediffuser.diffusion.networks import use_reference_kernels
from rediffuser.hardware import machine
from rediffuser.training.trainer import make_adam


def measure(name: str, repeats: int) -> dict:
    s = SETTINGS[name]
    diffusion, _, _ = build(name)
    diffusion.train()
    loop_adam = torch.optim.Adam(diffusion.parameters(), lr=2e-4, foreach=False)
    fused_adam = make_adam(diffusion.parameters(), 2e-4, torch.device("cpu"))
    x0 = torch.randn(32, s["horizon"], s["obs"] + s["act"])
    conditions = {0: x0[:, 0, s["act"] :]}
    noise = generator(0)

    def step(reference_kernels: bool, optimizer: torch.optim.Optimizer):
        def run() -> None:
            use_reference_kernels(diffusion.model, reference_kernels)
            loss = diffusion.loss(x0, conditions, noise)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()

        return run

    paths = {
        "reference": step(True, loop_adam),
        "fast-kernels": step(False, loop_adam),
        "fused-adam": step(True, fused_adam),
        "trainer": step(False, fused_adam),
    }
    seconds = round_robin(paths, repeats)
    return {
        "setting": name,
        "horizon": s["horizon"],
        "dim_mults": list(s["mults"]),
        "ms": {path: 1000 * value for path, value in seconds.items()},
        "speedup_vs_reference": {path: seconds["reference"] / value for path, value in seconds.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/training_speed.json"))
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--settings", nargs="+", default=["maze2d-umaze", "hopper"], choices=list(SETTINGS))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    results = []
    for name in args.settings:
        result = measure(name, args.repeats)
        results.append(result)
        cells = ", ".join(
            f"{path} {ms:.1f} ms ({result['speedup_vs_reference'][path]:.2f}x)" for path, ms in result["ms"].items()
        )
        print(f"{name}: {cells}")
    payload = {
        "command": f"python benchmarks/training_speed.py --repeats {args.repeats} --threads {args.threads} "
        f"--settings {' '.join(args.settings)}",
        "machine": machine(),
        "results": results,
    }
    write_result(args.out, payload)


if __name__ == "__main__":
    main()
