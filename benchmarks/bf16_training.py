"""bf16 training against fp32 eager: the loss curve of the same run (same seed, batches and noise) in both precisions,
and the Trainer's throughput in each, measured in one invocation.

Both runs go through the public command (``rediffuser train diffuser --precision fp32|bf16``), one after the
other on the same core(s). The tolerance: the mean loss over the second half of the run in bf16 lies within
``--tolerance`` (relative, default 5%) of fp32's, and so does every logged point after the first tenth of the run
(the first points are dominated by the initial drop, where both precisions agree anyway).

    python benchmarks/bf16_training.py --dataset maze2d-umaze-v1 --steps 2000 --threads 1 \\
        --out benchmarks/results/bf16_training.json

``--compile`` trains the bf16 run with ``--compile`` too (torch.compile of the denoiser's forward; the fp32 run stays
eager, the baseline), so the comparison is the fastest bf16 path against fp32 eager.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from _common import write_result
from rediffuser.hardware import machine, native_bf16


def train(
    dataset: str, preset: str, steps: int, precision: str, seed: int, threads: int, out: Path, compile_: bool = False
) -> dict:
    """Train one run through the command line; its logged losses and wall time."""
    command = [
        sys.executable, "-m", "rediffuser", "train", "diffuser", "--dataset", dataset, "--preset", preset,
        "--steps", str(steps), "--seed", str(seed), "--precision", precision, "--out", str(out), "--no-progress",
    ] + (["--compile"] if compile_ else [])  # fmt: skip
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    began = time.perf_counter()
    subprocess.run(command, check=True, env=env, stdout=subprocess.DEVNULL)
    seconds = time.perf_counter() - began
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines() if line.strip()]
    return {
        "wall_seconds": seconds,
        "steps": [row["step"] for row in rows],
        "loss": [row["loss"] for row in rows],
        "steps_per_s": [row["steps_per_s"] for row in rows],
    }


def median_interval_rate(run: dict) -> float:
    """Steps per second of the median logging interval. The Trainer logs ``steps_per_s`` since the run began, so
    each point's elapsed time is ``step / steps_per_s`` and an interval's rate is its steps over its seconds: the
    median interval leaves out the first one, which holds a compiled run's compilation."""
    elapsed = [step / rate for step, rate in zip(run["steps"], run["steps_per_s"], strict=True)]
    rates = [
        (run["steps"][i] - run["steps"][i - 1]) / (elapsed[i] - elapsed[i - 1]) for i in range(1, len(elapsed))
    ] or [run["steps_per_s"][0]]
    return sorted(rates)[len(rates) // 2]


def compare(fp32: dict, bf16: dict, tolerance: float) -> dict:
    """Relative differences of bf16's logged losses from fp32's (same steps)."""
    if fp32["steps"] != bf16["steps"]:
        raise SystemExit("the fp32 and bf16 runs logged different steps; run both with the same preset and --steps")
    steps = fp32["steps"]
    last = steps[-1]
    relative = [abs(b - f) / f for f, b in zip(fp32["loss"], bf16["loss"], strict=True)]
    late = [r for s, r in zip(steps, relative, strict=True) if s > last / 10]
    second_half = [i for i, s in enumerate(steps) if s > last / 2]

    def mean(values: list[float]) -> float:
        return sum(values) / len(values)

    fp32_half = mean([fp32["loss"][i] for i in second_half])
    bf16_half = mean([bf16["loss"][i] for i in second_half])
    half_relative = abs(bf16_half - fp32_half) / fp32_half
    rate = {k: median_interval_rate(run) for k, run in (("fp32", fp32), ("bf16", bf16))}
    return {
        "second_half_mean_loss": {"fp32": fp32_half, "bf16": bf16_half, "relative_difference": half_relative},
        "max_relative_difference_after_first_tenth": max(late),
        "tolerance": tolerance,
        "within_tolerance": half_relative <= tolerance and max(late) <= tolerance,
        "median_steps_per_s": rate,
        "bf16_speedup": rate["bf16"] / rate["fp32"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dataset", default="maze2d-umaze-v1")
    parser.add_argument("--preset", default="quick")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--tolerance", type=float, default=0.05)
    parser.add_argument("--compile", action="store_true", help="compile the bf16 run (the fp32 run stays eager)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/bf16_training.json"))
    args = parser.parse_args()
    runs = {}
    with tempfile.TemporaryDirectory() as scratch:
        for precision in ("fp32", "bf16"):
            compiled = args.compile and precision == "bf16"
            runs[precision] = train(
                args.dataset, args.preset, args.steps, precision, args.seed, args.threads, Path(scratch) / precision,
                compiled,
            )  # fmt: skip
            print(f"{precision}: {runs[precision]['wall_seconds']:.0f} s, final loss {runs[precision]['loss'][-1]:.4f}")
    comparison = compare(runs["fp32"], runs["bf16"], args.tolerance)
    half = comparison["second_half_mean_loss"]
    print(
        f"second-half mean loss fp32 {half['fp32']:.4f}, bf16 {half['bf16']:.4f} ({half['relative_difference']:.1%}); "
        f"max point difference {comparison['max_relative_difference_after_first_tenth']:.1%}; "
        f"within {args.tolerance:.0%}: {comparison['within_tolerance']}; bf16 {comparison['bf16_speedup']:.2f}x"
    )
    payload = {
        "command": f"python benchmarks/bf16_training.py --dataset {args.dataset} --preset {args.preset} "
        f"--steps {args.steps} --seed {args.seed} --threads {args.threads} --tolerance {args.tolerance}"
        + (" --compile" if args.compile else ""),
        "bf16_compiled": args.compile,
        "machine": {
            **machine(),
            "capability": torch.backends.cpu.get_cpu_capability(),
            "native_bf16": native_bf16(torch.device("cpu")),
            "threads": args.threads,
        },
        "comparison": comparison,
        "runs": runs,
    }
    write_result(args.out, payload)


if __name__ == "__main__":
    main()
