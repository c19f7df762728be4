"""Training-step speed: the Trainer's step against the reference numerics, and what each part of the difference is.

One optimizer step (batch 32, forward, backward, Adam) of the same U-Net as ``diffuser_speed.py`` builds for each
setting, timed round-robin (every path once per round, best of ``--repeats`` rounds) in one process:

* ``reference``: PyTorch's Mish and out-of-place sums (``use_reference_kernels``), Adam's per-tensor loop (the
  reference implementation's numerics and optimizer);
* ``fast-kernels``: this project's Mish (one-exponential forward, ATen's fused backward) and in-place sums, the
  per-tensor Adam;
* ``fused-adam``: the reference kernels with the Trainer's fused Adam (:func:`rediffuser.training.trainer.make_adam`);
* ``trainer``: both, what ``rediffuser train`` runs;
* ``trainer-short<=L`` (with ``--short-lengths L ...``): the Trainer's step with every convolution on at most ``L``
  steps as one matrix product (:func:`rediffuser.diffusion.networks.set_short_sequence_lengths`; the models take
  it on at most 2 steps), a candidate for the small inner levels of the H 32 U-Nets.

Every path is also rated in GFLOP/s (forward and backward FLOPs counted by ``torch.utils.flop_counter``; Adam's
element-wise work is not counted) and as a fraction of a 2048 x 2048 fp32 matrix product and of a large kernel-5
convolution (``diffuser_speed.conv_gflops``), both timed in the same run: the share of the hardware the step uses,
and so how far any kernel-level change can still take it.

    python benchmarks/training_speed.py --threads 1 --out benchmarks/results/training_speed.json
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from _common import write_result
from diffuser_speed import SETTINGS, build, conv_gflops, count_flops, gemm_gflops, generator, round_robin
from rediffuser.diffusion.networks import SHORT_CONV_MAX_LENGTH, set_short_sequence_lengths, use_reference_kernels
from rediffuser.hardware import machine
from rediffuser.training.trainer import make_adam


def measure(name: str, repeats: int, peaks: dict[str, float], short_lengths: tuple[int, ...] = ()) -> dict:
    s = SETTINGS[name]
    diffusion, _, _ = build(name)
    diffusion.train()
    loop_adam = torch.optim.Adam(diffusion.parameters(), lr=2e-4, foreach=False)
    fused_adam = make_adam(diffusion.parameters(), 2e-4, torch.device("cpu"))
    x0 = torch.randn(32, s["horizon"], s["obs"] + s["act"])
    conditions = {0: x0[:, 0, s["act"] :]}
    noise = generator(0)

    def step(reference_kernels: bool, optimizer: torch.optim.Optimizer, short: int = SHORT_CONV_MAX_LENGTH):
        def run() -> None:
            use_reference_kernels(diffusion.model, reference_kernels)
            set_short_sequence_lengths(diffusion.model, conv=short)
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
    paths.update({f"trainer-short<={length}": step(False, fused_adam, length) for length in short_lengths})
    seconds = round_robin(paths, repeats)
    use_reference_kernels(diffusion.model, False)
    set_short_sequence_lengths(diffusion.model)
    flops = count_flops(lambda: diffusion.loss(x0, conditions, noise).backward())
    fused_adam.zero_grad()
    return {
        "setting": name,
        "horizon": s["horizon"],
        "dim_mults": list(s["mults"]),
        "ms": {path: 1000 * value for path, value in seconds.items()},
        "speedup_vs_reference": {path: seconds["reference"] / value for path, value in seconds.items()},
        "gflop_per_step": flops / 1e9,
        "gflops_per_s": {path: flops / value / 1e9 for path, value in seconds.items()},
        "fraction_of_gemm_peak": {path: flops / value / 1e9 / peaks["fp32"] for path, value in seconds.items()},
        "fraction_of_conv_peak": {path: flops / value / 1e9 / peaks["conv_fp32"] for path, value in seconds.items()},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/training_speed.json"))
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--settings", nargs="+", default=["maze2d-umaze", "hopper"], choices=list(SETTINGS))
    parser.add_argument("--short-lengths", nargs="*", type=int, default=[], help="also time trainer-short<=L paths")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    peaks = {"fp32": gemm_gflops(torch.float32), "conv_fp32": conv_gflops(torch.float32)}
    print(f"fp32 peaks: GEMM 2048 x 2048 {peaks['fp32']:.1f} GFLOP/s, kernel-5 conv1d {peaks['conv_fp32']:.1f} GFLOP/s")
    results = []
    for name in args.settings:
        result = measure(name, args.repeats, peaks, tuple(args.short_lengths))
        results.append(result)
        cells = ", ".join(
            f"{path} {ms:.1f} ms ({result['speedup_vs_reference'][path]:.2f}x, "
            f"{result['fraction_of_gemm_peak'][path]:.0%} of the GEMM peak, "
            f"{result['fraction_of_conv_peak'][path]:.0%} of the conv peak)"
            for path, ms in result["ms"].items()
        )
        print(f"{name}: {cells}")
    payload = {
        "command": f"python benchmarks/training_speed.py --repeats {args.repeats} --threads {args.threads} "
        f"--settings {' '.join(args.settings)}"
        + (f" --short-lengths {' '.join(map(str, args.short_lengths))}" if args.short_lengths else ""),
        "machine": machine(),
        "gemm_gflops_per_s": peaks,
        "results": results,
    }
    write_result(args.out, payload)


if __name__ == "__main__":
    main()
